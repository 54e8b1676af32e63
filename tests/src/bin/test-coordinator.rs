//! `falcon-coordinator` for the integration tests: the real coordinator loop, whose encoder may be a double
//! (`--encoder-double phases=K`, see `falcon_tests::doubles::StateEncoder`). Without the flag it is the
//! shipped program unchanged.

use falcon_tests::doubles::{take_flag, StateEncoder};

fn main() -> std::process::ExitCode {
    let mut argv: Vec<std::ffi::OsString> = std::env::args_os().collect();
    match take_flag(&mut argv, "--encoder-double") {
        Some(spec) => {
            falcon_coordinator::cli::main_with(argv, move |_, _, task| Ok(Box::new(StateEncoder::parse(&spec, task)?)))
        }
        None => falcon_coordinator::cli::main_from(argv),
    }
}
