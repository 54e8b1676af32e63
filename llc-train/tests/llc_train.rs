//! The locomotion environment runs through the deployed controller, PPO trains, checkpoints load in the
//! runtime, a run resumes, and the evaluation scores a checkpoint as deployed.

use falcon_common::config::FalconConfig;
use falcon_common::msg::LEG_JOINTS;
use falcon_legged::Randomization;
use falcon_llc_train::env::{EnvConfig, LocomotionEnv};
use falcon_llc_train::trainer::{RunSettings, TrainLlcOptions};

fn quiet_env() -> EnvConfig {
    EnvConfig { randomization: Randomization::none(), start_joint_noise: 0.0, ..Default::default() }
}

#[test]
fn standing_actions_keep_the_robot_up_and_without_gains_it_falls_and_resets() {
    let config = FalconConfig::default();
    let robot = falcon_robot::RobotModel::embedded().unwrap();
    let mut env = LocomotionEnv::new(quiet_env(), config.llc.clone(), &robot, 1).unwrap();
    let mut obs = Vec::new();
    env.observe(&mut obs);
    assert_eq!(obs.len(), 35 + 12, "s_LLC and the previous action");
    let mut critic = Vec::new();
    env.observe_critic(&mut critic);
    assert_eq!(critic.len(), env.critic_dim());
    for step in 0..100 {
        let out = env.step(&[0.0; LEG_JOINTS]).unwrap();
        assert!(!out.fell, "a zero action stands (step {step}, height {})", env.state().position.z);
        assert!(out.reward.is_finite() && out.reward >= 0.0);
    }
    assert!(env.state().position.z > 0.2, "standing at {}", env.state().position.z);

    let mut limp = config.llc.clone();
    limp.kp = 0.0;
    limp.kd = 0.0;
    let mut env = LocomotionEnv::new(quiet_env(), limp, &robot, 1).unwrap();
    let fell = (0..200).map(|_| env.step(&[0.0; LEG_JOINTS]).unwrap()).find(|o| o.fell);
    let out = fell.expect("without stiffness the trunk goes down");
    assert!(out.finished.is_some() && out.reward <= EnvConfig::default().rewards.termination + 1e-6, "{out:?}");
    assert!(env.state().position.z > 0.25, "reset to a standing start: {}", env.state().position.z);
}

#[test]
fn ppo_trains_writes_a_deployable_checkpoint_and_resumes() {
    let config = FalconConfig::default();
    let dir = tempfile::tempdir().unwrap();
    let settings = RunSettings {
        envs: 4,
        steps_per_env: 8,
        hidden: vec![32, 32],
        seed: 3,
        env: EnvConfig { episode_s: 0.3, ..Default::default() },
        ppo: Default::default(),
    };
    let mut options = TrainLlcOptions {
        out: dir.path().to_path_buf(),
        iterations: 2,
        threads: 2,
        settings: settings.clone(),
        resume: false,
        progress: false,
        checkpoint_every: 1,
        command: "test".into(),
    };
    let first = falcon_llc_train::train(&config, &options).unwrap();
    assert_eq!((first.iterations, first.env_steps), (2, 64));
    let last = first.last.unwrap();
    assert!(last.episode_return.is_finite(), "0.3 s episodes end within a rollout: {last:?}");
    for f in ["llc.json", "model.safetensors", "reward.csv", "reward.png", "tracking.png", "train_state/state.json"] {
        assert!(dir.path().join(f).exists(), "{f} written");
    }
    // The runtime loads it (settings checked against the config).
    let robot = falcon_robot::RobotModel::embedded().unwrap();
    falcon_llc::load_controller(&config, &robot, dir.path()).unwrap();

    options.iterations = 3;
    options.resume = true;
    let resumed = falcon_llc_train::train(&config, &options).unwrap();
    assert_eq!(resumed.env_steps, 96, "continues from iteration 2");
    let csv = std::fs::read_to_string(dir.path().join("reward.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 3, "one row per iteration, none repeated: {csv}");

    options.settings.seed = 4;
    let err = falcon_llc_train::train(&config, &options).expect_err("other settings are refused").to_string();
    assert!(err.contains("other settings"), "{err}");

    let report = falcon_llc_train::evaluate::evaluate(&config, dir.path(), 1, 1.5, &Randomization::none(), 0).unwrap();
    assert_eq!(report.segments.len(), falcon_llc_train::evaluate::SCHEDULE.len());
    assert_eq!(report.episodes, 1);
}
