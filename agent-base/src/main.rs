fn main() -> std::process::ExitCode {
    falcon_agent_base::cli::main()
}
