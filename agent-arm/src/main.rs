fn main() -> std::process::ExitCode {
    falcon_agent::cli::main_from::<falcon_agent_arm::ArmSide, _, _>(std::env::args_os())
}
