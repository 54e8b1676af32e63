//! `falcon demo` end to end on 127.0.0.1: the simulator and both agents as separate processes over Zenoh,
//! driven by diffusion-policy checkpoints (tiny ones trained here from freshly collected episodes, so the test
//! checks the plumbing, not the policies' skill), with the stage-wise result printed.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use falcon_common::config::FalconConfig;
use falcon_policy::dataset::{DatasetConfig, Side};
use falcon_policy::train::{train, TrainConfig, TrainJob};
use falcon_sim::task::TaskDef;

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("falcon-demo-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn tiny_checkpoint(side: Side, data: &Path, out: &Path) {
    let model = falcon_policy::model::tiny_config();
    let job = TrainJob {
        side,
        data: vec![data.to_path_buf()],
        out: out.to_path_buf(),
        train: TrainConfig {
            steps: 5,
            batch_size: 4,
            warmup_steps: 1,
            val_every: 5,
            val_batches: 1,
            ..TrainConfig::default()
        },
        dataset: DatasetConfig { val_fraction: 0.0, ..DatasetConfig::default() },
        model,
        resume: false,
        stop_after: None,
        progress: false,
        command: "deploy/tests/demo.rs".into(),
    };
    train(&job).unwrap();
}

#[test]
fn demo_runs_the_simulator_and_both_agents_over_zenoh_with_checkpoints() {
    let dir = temp_dir("run");
    let mut task = TaskDef::load("t2").unwrap();
    task.time_limit_s = 3.0;
    falcon_sim::collect::collect(&task, "center", 1, 0, &dir.join("episodes"), 32, &FalconConfig::default()).unwrap();
    for (side, name) in [(Side::Arm, "arm"), (Side::Base, "base")] {
        tiny_checkpoint(side, &dir.join("episodes"), &dir.join("models/t2").join(name));
    }
    let task_file = dir.join("t2-short.toml");
    std::fs::write(&task_file, toml::to_string(&*task).unwrap()).unwrap();
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let started = Instant::now();
    let out = Command::new(env!("CARGO_BIN_EXE_falcon"))
        .args(["--robot", &format!("demo-test-{}", std::process::id()), "demo", "--tasks"])
        .arg(&task_file)
        .args(["--episodes", "1", "--image-size", "32", "--sim-mode", "lockstep", "--port", &port.to_string()])
        .arg("--models")
        .arg(dir.join("models"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "demo failed\nstdout:\n{stdout}\nstderr:\n{stderr}");
    assert!(stdout.contains("t2 from center (simulator + two agents over Zenoh): 1 episodes"), "{stdout}");
    for stage in ["Navigation", "Place Toy", "Close Drawer", "task success"] {
        assert!(stdout.contains(stage), "no `{stage}` row:\n{stdout}");
    }
    assert!(started.elapsed() < Duration::from_secs(120));
    // Missing checkpoints are refused by name before anything starts.
    let out = Command::new(env!("CARGO_BIN_EXE_falcon"))
        .args(["demo", "--tasks", "t1", "--models"])
        .arg(dir.join("models"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("no arm checkpoint for t1"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}
