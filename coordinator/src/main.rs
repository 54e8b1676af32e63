fn main() -> std::process::ExitCode {
    falcon_coordinator::cli::main()
}
