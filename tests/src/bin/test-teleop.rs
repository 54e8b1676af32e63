//! `falcon teleop` for the integration tests: the shipped operator program (no doubles), as its own binary so
//! the test harness can start it like the other programs (`falcon` dispatches on its first argument).

fn main() -> std::process::ExitCode {
    let argv: Vec<std::ffi::OsString> = std::env::args_os().collect();
    let side = argv.windows(2).find(|w| w[0] == "--side").and_then(|w| w[1].to_str().map(str::to_string));
    match side.as_deref() {
        Some("arm") => falcon_agent::teleop::operator::main_from::<falcon_agent_arm::ArmSide, _, _>(argv),
        _ => falcon_agent::teleop::operator::main_from::<falcon_agent_base::BaseSide, _, _>(argv),
    }
}
