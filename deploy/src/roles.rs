//! `falcon <program> ARGS`: the one `falcon` binary also runs each FALCON program (the same code as the
//! `falcon-sim`, `falcon-agent-arm`, `falcon-agent-base` and `falcon-coordinator` binaries), so a single
//! `cargo run --bin falcon` build can launch the whole system as separate processes (`falcon demo`).

use std::ffi::OsString;
use std::process::ExitCode;

/// Program names `falcon` accepts as its first argument.
pub const PROGRAMS: [&str; 6] = ["sim", "agent-arm", "agent-base", "agent-centralized", "coordinator", "teleop"];

pub fn main() -> ExitCode {
    // Every role may run tensor work (policies, CLIP, training): keep freed tensor memory in the heap.
    falcon_kernels::allocator::tune_for_tensors();
    let argv: Vec<OsString> = std::env::args_os().collect();
    let program = argv.get(1).and_then(|a| a.to_str()).unwrap_or_default().to_string();
    // The program sees itself as argv[0] so its --help names it.
    let rest = || std::iter::once(OsString::from(format!("falcon {program}"))).chain(argv[2..].iter().cloned());
    match program.as_str() {
        "sim" => falcon_sim::cli::main_from(rest()),
        "agent-arm" => falcon_agent::cli::main_from::<falcon_agent_arm::ArmSide, _, _>(rest()),
        "agent-base" => falcon_agent::cli::main_from::<falcon_agent_base::BaseSide, _, _>(rest()),
        // A centralized baseline (CDP, ACT): one program, both sides' agent roles.
        "agent-centralized" => {
            use falcon_agent::centralized_cli::main_from;
            main_from::<falcon_agent_arm::ArmSide, falcon_agent_base::BaseSide, _, _>(rest())
        }
        "coordinator" => falcon_coordinator::cli::main_from(rest()),
        // The operator beside a running policy; `--side` picks which side's mapping and keys it uses.
        "teleop" => {
            use falcon_agent::teleop::operator::main_from;
            let side = argv.windows(2).find(|w| w[0] == "--side").and_then(|w| w[1].to_str().map(str::to_string));
            match side.as_deref() {
                Some("base") => main_from::<falcon_agent_base::BaseSide, _, _>(rest()),
                Some("arm") => main_from::<falcon_agent_arm::ArmSide, _, _>(rest()),
                _ => {
                    eprintln!("falcon teleop: pass --side arm or --side base (see `falcon teleop --side arm --help`)");
                    ExitCode::from(2)
                }
            }
        }
        _ => crate::cli::main(),
    }
}
