//! Test doubles: policies and an encoder that stand in for trained models so the integration tests exercise
//! the real agent and coordinator loops. They live in this crate only; the test binaries in `src/bin/` are the
//! only programs that can run them (no binary a user builds has a flag for them).

pub mod arm;
pub mod base;
pub mod encoder;

pub use arm::ConstantArmPolicy;
pub use base::ConstantBasePolicy;
pub use encoder::StateEncoder;

use std::ffi::OsString;

/// Removes `--flag VALUE` (or `--flag=VALUE`) from `argv` and returns the value, so a test binary can take its
/// double's spec and hand the rest to the program's own command line.
pub fn take_flag(argv: &mut Vec<OsString>, flag: &str) -> Option<String> {
    let prefix = format!("{flag}=");
    let i = argv.iter().position(|a| a.to_str().is_some_and(|s| s == flag || s.starts_with(&prefix)))?;
    let arg = argv.remove(i).into_string().ok()?;
    match arg.strip_prefix(&prefix) {
        Some(value) => Some(value.to_string()),
        None if i < argv.len() => argv.remove(i).into_string().ok(),
        None => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn take_flag_removes_the_flag_and_its_value() {
        let mut argv: Vec<OsString> =
            ["prog", "--robot", "r", "--policy-double", "x=1", "--log", "info"].iter().map(OsString::from).collect();
        assert_eq!(take_flag(&mut argv, "--policy-double").as_deref(), Some("x=1"));
        assert_eq!(argv, ["prog", "--robot", "r", "--log", "info"].map(OsString::from).to_vec());
        let mut argv: Vec<OsString> = ["prog", "--policy-double=vx=0.2"].iter().map(OsString::from).collect();
        assert_eq!(take_flag(&mut argv, "--policy-double").as_deref(), Some("vx=0.2"));
        assert_eq!(take_flag(&mut argv, "--policy-double"), None);
    }
}
