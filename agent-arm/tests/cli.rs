//! The binary's command line: config printing, refusals with clear messages.

use std::process::Command;

fn run(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_falcon-agent-arm")).args(args).env_remove("RUST_LOG").output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

#[test]
fn print_config_applies_command_line_overrides() {
    let (code, stdout, _) = run(&["--print-config", "--robot", "go2-lab", "--connect", "tcp/10.0.0.2:7447"]);
    assert_eq!(code, 0);
    let config = falcon_common::FalconConfig::parse(&stdout, std::path::Path::new("stdout")).unwrap();
    assert_eq!(config.robot, "go2-lab");
    assert_eq!(config.zenoh.connect, vec!["tcp/10.0.0.2:7447".to_string()]);
}

#[test]
fn refuses_to_start_without_a_policy_and_names_the_command_that_makes_one() {
    let (code, _, stderr) = run(&[]);
    assert_eq!(code, 2);
    assert!(stderr.contains("no arm policy") && stderr.contains("falcon train-policy --side arm"), "{stderr}");
}

#[test]
fn unknown_config_field_is_refused_by_name() {
    let dir = std::env::temp_dir().join(format!("falcon-arm-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("bad.toml");
    std::fs::write(&path, "robot = \"r\"\n[safety]\nlatent_timeout = 100\n").unwrap();
    let (code, _, stderr) = run(&["--config", path.to_str().unwrap(), "--print-config"]);
    assert_eq!(code, 2);
    assert!(stderr.contains("latent_timeout"), "{stderr}");
}

#[test]
fn a_missing_or_foreign_checkpoint_is_refused_by_name() {
    let (code, _, stderr) = run(&["--policy", "/nonexistent/arm-policy"]);
    assert_eq!(code, 2);
    assert!(stderr.contains("policy.json") && stderr.contains("/nonexistent/arm-policy"), "{stderr}");
}
