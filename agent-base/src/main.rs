fn main() -> std::process::ExitCode {
    falcon_agent::cli::main_from::<falcon_agent_base::BaseSide, _, _>(std::env::args_os())
}
