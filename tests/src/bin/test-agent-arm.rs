//! `falcon-agent-arm` for the integration tests: the real agent program, whose policy may be a double
//! (`--policy-double SPEC`, see `falcon_tests::doubles::ConstantArmPolicy`). Without the flag it is the shipped
//! program unchanged.

use falcon_agent_arm::ArmSide;
use falcon_tests::doubles::{take_flag, ConstantArmPolicy};

fn main() -> std::process::ExitCode {
    let mut argv: Vec<std::ffi::OsString> = std::env::args_os().collect();
    match take_flag(&mut argv, "--policy-double") {
        Some(spec) => falcon_agent::cli::main_with::<ArmSide, _, _>(argv, move |_, _| {
            Ok(Box::new(ConstantArmPolicy::parse(&spec)?))
        }),
        None => falcon_agent::cli::main_from::<ArmSide, _, _>(argv),
    }
}
