//! `falcon demo` end to end on 127.0.0.1: router, simulator, coordinator and both agents as five processes over
//! Zenoh with z_t required, driven by checkpoints of `falcon train` (tiny ones, jointly trained here from freshly
//! collected episodes on a random small CLIP, so the test checks the plumbing, not the policies' skill), with
//! the stage-wise result, the stream rates and the phase plot.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use falcon_common::config::FalconConfig;
use falcon_policy::dataset::DatasetConfig;
use falcon_policy::train::TrainConfig;
use falcon_sim::task::TaskDef;

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("falcon-demo-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A small random CLIP with the OpenAI vocabulary, written as a model folder.
fn random_clip(dir: &Path) {
    let mut cfg = falcon_clip::ClipConfig::tiny();
    cfg.text = falcon_clip::ClipTextConfig { vocab_size: 49408, max_position_embeddings: 32, ..cfg.text };
    let varmap = candle_nn::VarMap::new();
    let vb = candle_nn::VarBuilder::from_varmap(&varmap, candle_core::DType::F32, &candle_core::Device::Cpu);
    falcon_clip::ClipModel::new(vb, &cfg).unwrap();
    falcon_clip::save_model_folder(dir, &cfg, &varmap).unwrap();
}

/// Coordinator, arm and base checkpoints of a few joint steps, in `out/{coordinator,arm,base}`.
fn tiny_checkpoints(task: &falcon_tasks::Task, data: &Path, clip: &Path, out: &Path) {
    let mut coordinator = falcon_coordinator::model::CoordinatorConfig::default();
    coordinator.adapter = falcon_coordinator::model::config::AdapterConfig {
        clip_dim: falcon_clip::ClipConfig::tiny().projection_dim,
        d_model: 16,
        layers: 1,
        heads: 2,
        ff_dim: 16,
        proprio_hidden: 16,
        ..coordinator.adapter
    };
    let dataset = DatasetConfig { val_fraction: 0.0, ..DatasetConfig::default() };
    let job = falcon_train::JointJob {
        task: task.clone(),
        data: vec![data.to_path_buf()],
        arm_only_data: Vec::new(),
        out: out.to_path_buf(),
        clip: clip.to_path_buf(),
        train: TrainConfig {
            steps: 3,
            batch_size: 4,
            warmup_steps: 1,
            val_every: 3,
            val_batches: 1,
            ..TrainConfig::default()
        },
        arm_dataset: dataset.clone(),
        base_dataset: dataset,
        policy: falcon_policy::model::tiny_config(),
        arm_vision_channels: None,
        arm_latent_dropout: 0.0,
        arm_latent_dropout_keeps_phase: false,
        arm_scene_aux: None,
        coordinator,
        resume: false,
        stop_after: None,
        progress: false,
        command: "deploy/tests/demo.rs".into(),
    };
    falcon_train::train(&job).unwrap();
}

#[test]
fn demo_runs_the_simulator_and_both_agents_over_zenoh_with_checkpoints() {
    let dir = temp_dir("run");
    let mut task = TaskDef::load("t2").unwrap();
    task.time_limit_s = 3.0;
    falcon_sim::collect::collect(&task, "center", 1, 0, &dir.join("episodes"), 32, &FalconConfig::default()).unwrap();
    random_clip(&dir.join("clip"));
    tiny_checkpoints(&task, &dir.join("episodes"), &dir.join("clip"), &dir.join("models/t2"));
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
        .arg("--plots")
        .arg(dir.join("plots"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "demo failed\nstdout:\n{stdout}\nstderr:\n{stderr}");
    assert!(
        stdout.contains("t2 from center (simulator, coordinator and two agents over Zenoh): 1 episodes"),
        "{stdout}"
    );
    for stream in ["cam/body", "latent", "arm/joint_cmd", "base/cmd"] {
        assert!(stdout.contains(stream), "no rate of `{stream}`:\n{stdout}");
    }
    assert!(stdout.contains("z_t published"), "no coordinator status:\n{stdout}");
    assert!(dir.join("plots/t2-phases.png").is_file(), "no phase plot:\n{stdout}");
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
