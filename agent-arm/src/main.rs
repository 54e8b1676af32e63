fn main() -> std::process::ExitCode {
    falcon_agent_arm::cli::main()
}
