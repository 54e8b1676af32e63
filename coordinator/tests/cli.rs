//! The binary's command line: config printing, refusals with clear messages.

use std::process::Command;

fn run(args: &[&str]) -> (i32, String, String) {
    let out =
        Command::new(env!("CARGO_BIN_EXE_falcon-coordinator")).args(args).env_remove("RUST_LOG").output().unwrap();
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
fn refuses_to_start_without_a_model_and_says_where_one_comes_from() {
    let (code, _, stderr) = run(&[]);
    assert_eq!(code, 2);
    assert!(stderr.contains("no coordinator model") && stderr.contains("--model"), "{stderr}");
    // A folder that is not a coordinator checkpoint is refused by name.
    let dir = std::env::temp_dir().join(format!("falcon-coord-empty-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (code, _, stderr) = run(&["--model", dir.to_str().unwrap()]);
    assert_eq!(code, 2);
    assert!(stderr.contains("coordinator.json") && stderr.contains("coordinator checkpoint"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn unknown_config_field_is_refused_by_name() {
    let dir = std::env::temp_dir().join(format!("falcon-coord-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("bad.toml");
    std::fs::write(&path, "robot = \"r\"\n[safety]\nlatent_timeout = 100\n").unwrap();
    let (code, _, stderr) = run(&["--config", path.to_str().unwrap(), "--print-config"]);
    assert_eq!(code, 2);
    assert!(stderr.contains("latent_timeout"), "{stderr}");
}

#[test]
fn an_unknown_task_is_refused_before_the_model() {
    let (code, _, stderr) = run(&["--task", "t9"]);
    assert_eq!(code, 2);
    assert!(stderr.contains("unknown task `t9`") && !stderr.contains("no coordinator model"), "{stderr}");
}

#[test]
fn a_malformed_task_file_is_refused_naming_the_field_and_the_file() {
    let dir = std::env::temp_dir().join(format!("falcon-coord-task-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("bad-task.toml");
    let (_, _, text) = falcon_tasks::EMBEDDED[1];
    std::fs::write(&path, text.replace("done = \"the drawer is fully closed\"", "done = \"\"")).unwrap();
    let (code, _, stderr) = run(&["--task", path.to_str().unwrap()]);
    assert_eq!(code, 2);
    assert!(stderr.contains("bad-task.toml") && stderr.contains("phases[3].done"), "{stderr}");
    std::fs::remove_dir_all(&dir).unwrap();
}
