fn main() -> std::process::ExitCode {
    falcon_sim::cli::main()
}
