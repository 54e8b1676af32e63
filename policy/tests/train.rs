//! Training, checkpoints and the runtime on episodes recorded by the simulator (tiny model, seconds).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use falcon_common::config::FalconConfig;
use falcon_policy::checkpoint::{Checkpoint, META_FILE, WEIGHTS_FILE};
use falcon_policy::dataset::{DatasetConfig, Side};
use falcon_policy::model::PolicyConfig;
use falcon_policy::runtime::{Image, StepObs};
use falcon_policy::train::{train, TrainConfig, TrainJob};
use falcon_policy::PolicyRuntime;
use falcon_sim::collect::collect;
use falcon_sim::task::TaskDef;

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("falcon-policy-train-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Three short Task 2 episodes at 32 px, recorded once per test binary.
fn episodes() -> &'static Path {
    static ONCE: OnceLock<PathBuf> = OnceLock::new();
    ONCE.get_or_init(|| {
        let dir = temp_dir("episodes");
        let mut task = TaskDef::load("t2").unwrap();
        task.time_limit_s = 5.0;
        collect(&task, "center", 3, 11, &dir, 32, &FalconConfig::default()).unwrap();
        dir
    })
}

fn tiny_model() -> PolicyConfig {
    falcon_policy::model::tiny_config()
}

fn job(side: Side, out: &Path, steps: usize) -> TrainJob {
    TrainJob {
        side,
        data: vec![episodes().to_path_buf()],
        out: out.to_path_buf(),
        train: TrainConfig {
            steps,
            batch_size: 4,
            lr: 1e-3,
            warmup_steps: 5,
            seed: 7,
            val_every: 10,
            val_batches: 1,
            checkpoint_every: 10,
            ..TrainConfig::default()
        },
        dataset: DatasetConfig { crop: Some(28), val_fraction: 0.34, ..DatasetConfig::default() },
        model: tiny_model(),
        resume: false,
        stop_after: None,
        progress: false,
        command: "test".into(),
    }
}

fn weights_digest(dir: &Path) -> String {
    Checkpoint::load(dir, &candle_core::Device::Cpu).unwrap().meta.weights_sha256
}

#[test]
fn training_writes_a_checkpoint_curves_and_resumes_exactly() {
    let straight = temp_dir("straight");
    let summary = train(&job(Side::Base, &straight, 30)).unwrap();
    assert_eq!(summary.steps, 30);
    assert!(summary.train_loss.is_finite() && summary.val_loss.is_some_and(f32::is_finite));
    for file in [META_FILE, WEIGHTS_FILE, "loss.csv", "loss.png", "train_state/state.safetensors"] {
        assert!(straight.join(file).is_file(), "{file} missing");
    }
    let csv = std::fs::read_to_string(straight.join("loss.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 3, "{csv}");
    // Same seed, same result.
    let again = temp_dir("again");
    train(&job(Side::Base, &again, 30)).unwrap();
    assert_eq!(weights_digest(&straight), weights_digest(&again), "training is not deterministic for a seed");
    // Interrupted at 20 (with a checkpoint at 10 and the state at 20), then resumed to 30: identical weights.
    let resumed = temp_dir("resumed");
    let mut first = job(Side::Base, &resumed, 30);
    first.stop_after = Some(20);
    assert_eq!(train(&first).unwrap().steps, 20);
    let mut rest = job(Side::Base, &resumed, 30);
    rest.resume = true;
    train(&rest).unwrap();
    assert_eq!(weights_digest(&straight), weights_digest(&resumed), "resumed run diverged");
    assert_eq!(std::fs::read_to_string(resumed.join("loss.csv")).unwrap().lines().count(), 4);
    // A different seed gives different weights.
    let other = temp_dir("other");
    let mut j = job(Side::Base, &other, 30);
    j.train.seed = 8;
    train(&j).unwrap();
    assert_ne!(weights_digest(&straight), weights_digest(&other));
}

#[test]
fn runtime_turns_observations_into_physical_actions() {
    let dir = temp_dir("runtime");
    train(&job(Side::Arm, &dir, 10)).unwrap();
    let mut rt = PolicyRuntime::load(&dir, Side::Arm).unwrap();
    assert_eq!(rt.obs_horizon(), 2);
    assert_eq!(rt.hash().len(), 64);
    // 32 px frames as recorded, and 48 px frames (resized) both work.
    for side in [32u32, 48] {
        let img = vec![128u8; (side * side * 3) as usize];
        let step = StepObs {
            images: vec![Image { width: side, height: side, rgb8: &img }; 2],
            proprio: vec![0.35, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.04],
            latent: None,
        };
        let actions = rt.infer(&[step.clone(), step]).unwrap();
        assert_eq!(actions.len(), 8);
        let stats = &rt.checkpoint.meta.stats.action;
        for row in &actions {
            assert_eq!(row.len(), 10);
            for (d, v) in row.iter().enumerate() {
                // Un-normalised into the recorded range (DDIM clips the normalised sample to [-1, 1]).
                assert!(*v >= stats.min[d] - 1e-4 && *v <= stats.max[d] + 1e-4, "dim {d}: {v}");
            }
        }
    }
    // The wrong side is refused by name.
    let err = PolicyRuntime::load(&dir, Side::Base).err().unwrap().to_string();
    assert!(err.contains("arm policy"), "{err}");
}

#[test]
fn bad_checkpoints_are_refused_naming_the_problem() {
    let dir = temp_dir("bad");
    train(&job(Side::Base, &dir, 10)).unwrap();
    let dev = candle_core::Device::Cpu;
    let meta_text = std::fs::read_to_string(dir.join(META_FILE)).unwrap();
    let weights = std::fs::read(dir.join(WEIGHTS_FILE)).unwrap();
    let check = |meta: &str, weights: &[u8], expect: &str| {
        let case = temp_dir("bad-case");
        std::fs::write(case.join(META_FILE), meta).unwrap();
        std::fs::write(case.join(WEIGHTS_FILE), weights).unwrap();
        let err = format!("{:#}", Checkpoint::load(&case, &dev).err().expect("must be refused"));
        assert!(err.contains(expect), "expected `{expect}` in: {err}");
    };
    let mut json: serde_json::Value = serde_json::from_str(&meta_text).unwrap();
    json["policy"]["action_dim"] = 7.into();
    check(&json.to_string(), &weights, "policy.action_dim");
    let mut json: serde_json::Value = serde_json::from_str(&meta_text).unwrap();
    json["surprise"] = 1.into();
    check(&json.to_string(), &weights, "surprise");
    let mut json: serde_json::Value = serde_json::from_str(&meta_text).unwrap();
    json["format"] = 99.into();
    check(&json.to_string(), &weights, "format");
    let mut json: serde_json::Value = serde_json::from_str(&meta_text).unwrap();
    json["policy"]["unet"]["down_dims"] = serde_json::json!([16, 64]);
    check(&json.to_string(), &weights, "shape");
    let mut flipped = weights.clone();
    let last = flipped.len() - 1;
    flipped[last] ^= 0x40;
    check(&meta_text, &flipped, "weights_sha256");
    check(&meta_text, &weights[..weights.len() / 2], "weights_sha256");
    let empty = temp_dir("empty");
    let err = format!("{:#}", Checkpoint::load(&empty, &dev).err().unwrap());
    assert!(err.contains("policy.json"), "{err}");
}

#[test]
fn weights_restored_as_f16_halve_the_file_and_keep_the_actions() {
    use falcon_policy::checkpoint::WeightDtype;
    let dir = temp_dir("f16");
    train(&job(Side::Arm, &dir, 10)).unwrap();
    let dev = candle_core::Device::Cpu;
    let f32_bytes = std::fs::metadata(dir.join(WEIGHTS_FILE)).unwrap().len();
    let before = Checkpoint::load(&dir, &dev).unwrap();
    let hash = Checkpoint::restore_weights_as(&dir, WeightDtype::F16).unwrap();
    let after = Checkpoint::load(&dir, &dev).expect("an f16 checkpoint loads");
    assert_eq!(after.hash, hash);
    assert_ne!(after.hash, before.hash, "the weights' digest is part of the hash");
    let f16_bytes = std::fs::metadata(dir.join(WEIGHTS_FILE)).unwrap().len();
    assert!(f16_bytes * 10 < f32_bytes * 6, "f16 file {f16_bytes} B vs f32 {f32_bytes} B");
    let stored = candle_core::safetensors::load(dir.join(WEIGHTS_FILE), &dev).unwrap();
    assert!(stored.values().all(|t| t.dtype() == candle_core::DType::F16));
    // Same observations, same noise: the actions agree to within f16 rounding.
    let side = 32;
    let h = before.meta.policy.obs_horizon;
    let images: Vec<candle_core::Tensor> = before
        .meta
        .policy
        .cameras
        .iter()
        .map(|_| candle_core::Tensor::full(0.5f32, (2, h, 3, side, side), &dev).unwrap())
        .collect();
    let obs = falcon_policy::model::PolicyObs {
        images,
        proprio: candle_core::Tensor::zeros((2, h, before.meta.policy.proprio_dim), candle_core::DType::F32, &dev)
            .unwrap(),
        latent: None,
    };
    let a = before.model.sample_seeded(&obs, 3).unwrap();
    let b = after.model.sample_seeded(&obs, 3).unwrap();
    let drift = (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap();
    assert!(drift < 1e-2, "f16 weights move the actions by {drift}");
    // Back to f32 works too (and is what training writes).
    Checkpoint::restore_weights_as(&dir, WeightDtype::F32).unwrap();
    assert!(Checkpoint::load(&dir, &dev).is_ok());
}

#[test]
fn the_execution_horizon_is_set_after_training_and_bounded_by_the_horizons() {
    let dir = temp_dir("action-steps");
    train(&job(Side::Arm, &dir, 10)).unwrap();
    let dev = candle_core::Device::Cpu;
    let before = Checkpoint::load(&dir, &dev).unwrap();
    let hash = Checkpoint::set_action_steps(&dir, 2).unwrap();
    let after = Checkpoint::load(&dir, &dev).unwrap();
    assert_eq!((after.meta.policy.n_action_steps, after.hash.as_str()), (2, hash.as_str()));
    assert_ne!(after.hash, before.hash, "the execution horizon is part of the hash");
    assert_eq!(after.meta.weights_sha256, before.meta.weights_sha256, "the weights are untouched");
    let cfg = &after.meta.policy;
    let too_many = cfg.pred_horizon - cfg.obs_horizon + 2;
    for bad in [0, too_many] {
        let err = format!("{:#}", Checkpoint::set_action_steps(&dir, bad).unwrap_err());
        assert!(err.contains("n_action_steps"), "{bad}: {err}");
    }
    assert_eq!(Checkpoint::load(&dir, &dev).unwrap().hash, hash, "a refused value leaves the checkpoint as it was");
}
