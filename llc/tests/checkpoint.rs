//! Actor checkpoints: a saved actor loads and acts the same; wrong files are refused by name; a checkpoint
//! runs only under the settings it was trained with.

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use falcon_common::config::FalconConfig;
use falcon_llc::actor::{ActorCheckpoint, WEIGHTS_FILE};
use falcon_llc::{check_trained_with, deployed_settings, load_controller, Actor, ActorSpec, OBS_DIM};

fn spec() -> ActorSpec {
    ActorSpec { last_action: false, hidden: vec![32, 16] }
}

fn saved(dir: &std::path::Path) -> (Actor, falcon_llc::TrainedWith) {
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let actor = Actor::new(vb, &spec()).unwrap();
    let robot = falcon_robot::RobotModel::embedded().unwrap();
    let trained = deployed_settings(&FalconConfig::default(), &robot);
    ActorCheckpoint::save(dir, &varmap, &spec(), &trained, serde_json::json!({"command": "test"})).unwrap();
    (actor, trained)
}

fn obs() -> Vec<f32> {
    (0..OBS_DIM).map(|i| (i as f32 * 0.37).sin()).collect()
}

#[test]
fn a_saved_actor_loads_and_gives_the_same_actions() {
    let dir = tempfile::tempdir().unwrap();
    let (actor, _) = saved(dir.path());
    let loaded = ActorCheckpoint::load(dir.path()).unwrap();
    let (a, b) = (actor.act(&obs()).unwrap(), loaded.actor.act(&obs()).unwrap());
    assert_eq!(a, b);
    assert!(a.iter().any(|v| v.abs() > 1e-4), "a random actor does not output zeros: {a:?}");
    assert_eq!(loaded.hash().len(), 16);
    let err = loaded.actor.act(&obs()[..30]).unwrap_err().to_string();
    assert!(err.contains("30 values"), "{err}");
}

/// Rewrites the checkpoint's weights with `edit` applied to its tensors (and the hash updated to match).
fn rewrite(dir: &std::path::Path, edit: impl FnOnce(&mut std::collections::HashMap<String, Tensor>)) {
    let path = dir.join(WEIGHTS_FILE);
    let mut tensors = candle_core::safetensors::load(&path, &Device::Cpu).unwrap();
    edit(&mut tensors);
    candle_core::safetensors::save(&tensors, &path).unwrap();
    let meta_path = dir.join("llc.json");
    let mut meta: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&meta_path).unwrap()).unwrap();
    use sha2::Digest;
    let digest: String =
        sha2::Sha256::digest(std::fs::read(&path).unwrap()).iter().map(|b| format!("{b:02x}")).collect();
    meta["weights_sha256"] = serde_json::json!(digest);
    std::fs::write(&meta_path, meta.to_string()).unwrap();
}

#[test]
fn missing_misshapen_and_extra_tensors_are_refused_by_name() {
    type Edit = Box<dyn FnOnce(&mut std::collections::HashMap<String, Tensor>)>;
    let cases: [(&str, Edit); 3] = [
        ("`layers.1.bias` is missing", Box::new(|t| drop(t.remove("layers.1.bias")))),
        (
            "`layers.0.weight` has shape [32, 40]",
            Box::new(|t| {
                drop(t.insert("layers.0.weight".into(), Tensor::zeros((32, 40), DType::F32, &Device::Cpu).unwrap()))
            }),
        ),
        (
            "`layers.3.weight` is not part",
            Box::new(|t| {
                drop(t.insert("layers.3.weight".into(), Tensor::zeros((12, 12), DType::F32, &Device::Cpu).unwrap()))
            }),
        ),
    ];
    for (expected, edit) in cases {
        let dir = tempfile::tempdir().unwrap();
        saved(dir.path());
        rewrite(dir.path(), edit);
        let err = format!("{:#}", ActorCheckpoint::load(dir.path()).err().expect("refused"));
        assert!(err.contains(expected), "expected `{expected}` in: {err}");
    }
}

#[test]
fn changed_weights_and_other_formats_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    saved(dir.path());
    let path = dir.path().join(WEIGHTS_FILE);
    let mut bytes = std::fs::read(&path).unwrap();
    let n = bytes.len();
    bytes[n - 1] ^= 0x40;
    std::fs::write(&path, bytes).unwrap();
    let err = format!("{:#}", ActorCheckpoint::load(dir.path()).err().unwrap());
    assert!(err.contains("weights_sha256"), "{err}");

    let dir = tempfile::tempdir().unwrap();
    saved(dir.path());
    let meta_path = dir.path().join("llc.json");
    let text = std::fs::read_to_string(&meta_path).unwrap().replace("falcon-llc-actor", "falcon-policy");
    std::fs::write(&meta_path, text).unwrap();
    let err = format!("{:#}", ActorCheckpoint::load(dir.path()).err().unwrap());
    assert!(err.contains("`format`"), "{err}");
}

#[test]
fn a_checkpoint_runs_only_under_the_gains_offsets_and_scale_it_was_trained_with() {
    let dir = tempfile::tempdir().unwrap();
    let (_, trained) = saved(dir.path());
    let robot = falcon_robot::RobotModel::embedded().unwrap();
    let config = FalconConfig::default();
    assert!(load_controller(&config, &robot, dir.path()).is_ok());
    let mut other = config.clone();
    other.llc.kp = 40.0;
    let err = format!("{:#}", load_controller(&other, &robot, dir.path()).err().unwrap());
    assert!(err.contains("`llc.kp` is 40") && err.contains("trained with 80"), "{err}");
    let mut offsets = trained.default_joint_offsets;
    offsets[4] += 0.1;
    let mut shifted = trained.clone();
    shifted.default_joint_offsets = offsets;
    let err = check_trained_with(&trained, &shifted).unwrap_err().to_string();
    assert!(err.contains("joint 4 (FR_thigh_joint)"), "{err}");
}
