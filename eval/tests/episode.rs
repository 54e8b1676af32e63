//! In-process evaluation: the expert pair through this loop succeeds like the scripted episode does, a
//! policy that never moves the base never reaches the Navigation stage, and a run is deterministic down to
//! every command.

use std::sync::atomic::Ordering;

use falcon_agent::Policy;
use falcon_agent_arm::{ArmAction, ArmObservation};
use falcon_common::config::FalconConfig;
use falcon_common::msg::Camera;
use falcon_eval::{run_episode, SideBy, StageTable};
use falcon_sim::sim::EpisodeSpec;
use falcon_sim::task::TaskDef;

mod common;
use common::StandStill;

/// Holds the arm where it starts.
struct HoldArm;

impl Policy<ArmObservation, ArmAction> for HoldArm {
    fn name(&self) -> String {
        "hold".into()
    }
    fn checkpoint_hash(&self) -> String {
        String::new()
    }
    fn obs_horizon(&self) -> usize {
        2
    }
    fn n_execute(&self) -> usize {
        8
    }
    fn infer(&mut self, window: &[ArmObservation]) -> anyhow::Result<Vec<ArmAction>> {
        let now = window.last().unwrap();
        assert!(now.camera(Camera::Wrist).is_some() && now.camera(Camera::Body).is_some(), "the arm sees its cameras");
        Ok(vec![ArmAction { pose: now.state.ee_pose, gripper: now.state.gripper }; 8])
    }
}

#[test]
fn experts_succeed_and_a_standing_base_never_navigates() {
    let config = FalconConfig::default();
    let task = TaskDef::load("t2").unwrap();
    let spec = EpisodeSpec { task: task.clone(), region: "center".into(), seed: 3 };
    let expert = run_episode(&spec, &config, 32, SideBy::Expert, SideBy::Expert, None).unwrap().report;
    assert!(expert.success, "{expert:?}");

    let mut short = task.clone();
    short.time_limit_s = 3.0;
    let spec = EpisodeSpec { task: short, region: "center".into(), seed: 3 };
    let base = StandStill::default();
    let run = |base: &StandStill| {
        run_episode(&spec, &config, 32, SideBy::Policy(Box::new(base.clone())), SideBy::Policy(Box::new(HoldArm)), None)
            .unwrap()
    };
    let first = run(&base);
    let report = first.report.clone();
    assert!(!report.success && !report.succeeded("Navigation"), "{report:?}");
    assert!(report.reason.contains("time limit"), "{}", report.reason);
    // 3 s at 10 Hz, re-planning every 8 ticks: 4 inferences, every window with both cameras.
    let calls = base.calls.load(Ordering::SeqCst);
    assert_eq!(calls, 4);
    assert_eq!(base.frames_seen.load(Ordering::SeqCst), 2 * calls);
    // Every driver tick commanded: 3 s (steps 0 to 300) of base commands at 50 Hz, arm set-points and joint
    // targets at 100 Hz.
    assert_eq!((first.commands.base.count, first.commands.arm_joints.count), (151, 301), "{}", first.commands);
    let again = run(&StandStill::default());
    assert_eq!(again.commands, first.commands, "the same seed commands the robot identically");

    let mut table = StageTable::new("t2", task.stages().iter().map(|s| s.name().to_string()).collect());
    table.push(expert);
    table.push(report);
    let text = table.to_string();
    assert!(text.contains("Navigation") && text.contains("1/2") && text.contains("failed 1x: time limit"), "{text}");
}
