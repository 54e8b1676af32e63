fn main() -> std::process::ExitCode {
    falcon_deploy::cli::main()
}
