//! A policy conditioned on `z_t` never runs without it: the side holds in safe-stop until `z_t` arrives, even
//! when the config does not require `z_t` (it would otherwise see an input it never saw in training).

use falcon_agent::{Control, Inference, Perception, Policy, Received, SideControl};
use falcon_agent_base::{BaseAction, BaseObservation, BaseSide};
use falcon_common::config::FalconConfig;
use falcon_common::msg::{BaseState, Camera, CameraFrame, CommandSource, Latent};
use falcon_common::safety::SafetyState;

struct NeedsLatent;

impl Policy<BaseObservation, BaseAction> for NeedsLatent {
    fn name(&self) -> String {
        "needs-z_t".into()
    }
    fn checkpoint_hash(&self) -> String {
        "none".into()
    }
    fn obs_horizon(&self) -> usize {
        2
    }
    fn n_execute(&self) -> usize {
        8
    }
    fn needs_latent(&self) -> bool {
        true
    }
    fn infer(&mut self, window: &[BaseObservation]) -> anyhow::Result<Vec<BaseAction>> {
        anyhow::ensure!(window.iter().all(|o| o.latent.is_some()), "ran without z_t");
        Ok(vec![[0.3, 0.0, 0.0, 0.0, 0.3]; 16])
    }
}

fn frame(camera: Camera) -> CameraFrame {
    CameraFrame { camera, seq: 0, stamp_ns: 0, width: 4, height: 4, rgb8: vec![0; 48] }
}

fn perception(now: u64, with_latent: bool) -> Perception<BaseState> {
    let state = BaseState {
        seq: 0,
        stamp_ns: now,
        velocity: [0.0; 3],
        pitch: 0.0,
        height: 0.3,
        projected_gravity: [0.0, 0.0, -1.0],
        angular_velocity: [0.0; 3],
        joint_positions: [0.0; 12],
        joint_velocities: [0.0; 12],
    };
    let latent = Latent {
        seq: 1,
        stamp_ns: now,
        task_id: "t1".into(),
        model_hash: "test".into(),
        h: vec![0.0; 512],
        rho: vec![1.0],
        progress: 0.0,
    };
    Perception {
        state: Some(Received::now(state, now)),
        cameras: [Camera::Head, Camera::Body].iter().map(|&c| (c, Some(Received::now(frame(c), now)))).collect(),
        latent: with_latent.then(|| Received::now(latent, now)),
        estop: false,
    }
}

#[test]
fn a_z_t_conditioned_policy_holds_until_z_t_arrives() {
    let mut config = FalconConfig::default();
    config.safety.require_latent = false;
    let mut side =
        SideControl::<BaseSide>::new(&config, Control::Policy(Box::new(NeedsLatent)), Inference::InTick).unwrap();
    let tick_ns = 20_000_000; // 50 Hz
    for i in 0..10 {
        let out = side.tick(i * tick_ns, &perception(i * tick_ns, false), &[]);
        assert_eq!(out.safety, SafetyState::SafeStop, "tick {i}");
        let cmd = out.command.unwrap();
        assert_eq!((cmd.source, cmd.vx), (CommandSource::SafetyHold, 0.0));
    }
    let status = side.status().to_string();
    assert!(status.contains("z_t stale"), "{status}");
    // z_t arrives: the policy runs on the next policy tick.
    let mut moved = false;
    for i in 10..30 {
        let out = side.tick(i * tick_ns, &perception(i * tick_ns, true), &[]);
        let cmd = out.command.unwrap();
        if out.safety == SafetyState::Running && cmd.source == CommandSource::Policy {
            assert!((cmd.vx - 0.3).abs() < 1e-6);
            moved = true;
            break;
        }
    }
    assert!(moved, "the side resumed once z_t was fresh: {}", side.status());
}

mod coordinator_hash {
    //! A policy trained with a coordinator (`falcon train`) acts only on that coordinator's `z_t`.
    use falcon_agent::diffusion::DiffusionPolicy;
    use falcon_agent::{Observation, Policy};
    use falcon_agent_base::BaseSide;
    use falcon_common::msg::{Camera, Latent};
    use falcon_policy::checkpoint::{Checkpoint, CheckpointMeta, TrainingRecord, CHECKPOINT_FORMAT};
    use falcon_policy::dataset::{DatasetConfig, Normalizer, Normalizers, Side};
    use falcon_policy::model::{CameraConfig, DiffusionPolicy as Model};

    use super::{frame, perception};

    const TRAINED_WITH: &str = "c0ffee00c0ffee00c0ffee00c0ffee00c0ffee00c0ffee00c0ffee00c0ffee00";

    fn write_checkpoint(dir: &std::path::Path) {
        let side = Side::Base;
        let mut cfg = falcon_policy::model::tiny_config();
        cfg.action_dim = side.action_dim();
        cfg.proprio_dim = side.proprio_dim();
        cfg.cameras = side.cameras().iter().map(|c| CameraConfig::new(c.name(), 4, 4)).collect();
        cfg.latent_dim = 512 + 1 + 1;
        let (vars, _) = Model::init(&cfg, &candle_core::Device::Cpu).unwrap();
        let weights = vars.data().lock().unwrap().iter().map(|(k, v)| (k.clone(), v.as_tensor().clone())).collect();
        let range = |n: usize| Normalizer { min: vec![-1.0; n], max: vec![1.0; n] };
        let meta = CheckpointMeta {
            format: CHECKPOINT_FORMAT,
            side,
            dataset: DatasetConfig {
                obs_horizon: cfg.obs_horizon,
                pred_horizon: cfg.pred_horizon,
                ..DatasetConfig::default()
            },
            policy: cfg,
            stats: Normalizers { side, proprio: range(side.proprio_dim()), action: range(side.action_dim()) },
            training: TrainingRecord::default(),
            coordinator_hash: Some(TRAINED_WITH.into()),
            weights_sha256: String::new(),
        };
        Checkpoint::save(dir, meta, &weights).unwrap();
    }

    fn window(hash: &str) -> Vec<Observation<falcon_common::msg::BaseState>> {
        let p = perception(1_000, true);
        let latent = Latent { model_hash: hash.into(), ..p.latent.unwrap().value };
        let obs = Observation {
            tick: 1,
            stamp_ns: 1_000,
            cameras: [Camera::Head, Camera::Body].iter().map(|&c| (c, Some(frame(c)))).collect(),
            state: p.state.unwrap().value,
            latent: Some(latent),
        };
        vec![obs.clone(), obs]
    }

    #[test]
    fn z_t_of_another_coordinator_is_refused_naming_both_hashes() {
        let dir = std::env::temp_dir().join(format!("falcon-hash-check-{}", std::process::id()));
        write_checkpoint(&dir);
        let mut policy = DiffusionPolicy::<BaseSide>::load(&dir).unwrap();
        let err = policy.infer(&window("0123456789abcdef")).unwrap_err().to_string();
        assert!(err.contains("0123456789abcdef") && err.contains(TRAINED_WITH), "{err}");
        assert_eq!(policy.infer(&window(TRAINED_WITH)).unwrap().len(), 8, "the matching coordinator drives it");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
