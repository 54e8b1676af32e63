//! In-process evaluation: the expert pair through this loop succeeds like the scripted episode does, and a
//! policy that never moves the base never reaches the Navigation stage.

use falcon_agent_arm::{ArmAction, ArmObservation};
use falcon_agent_base::{BaseAction, BaseObservation};
use falcon_common::agent::Policy;
use falcon_common::config::FalconConfig;
use falcon_eval::{run_episode, SideControl, StageTable};
use falcon_sim::sim::EpisodeSpec;
use falcon_sim::task::TaskDef;

/// Stands still, counting what it saw.
#[derive(Default)]
struct StandStill {
    calls: usize,
    frames_seen: usize,
}

impl Policy<BaseObservation, BaseAction> for StandStill {
    fn name(&self) -> String {
        "stand-still".into()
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
    fn infer(&mut self, window: &[BaseObservation]) -> anyhow::Result<Vec<BaseAction>> {
        assert_eq!(window.len(), 2);
        self.calls += 1;
        self.frames_seen += window.iter().filter(|o| o.head.is_some() && o.body.is_some()).count();
        Ok(vec![[0.0, 0.0, 0.0, 0.0, 0.30]; 16])
    }
}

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
        assert!(now.wrist.is_some() && now.body.is_some(), "the arm policy sees its cameras");
        Ok(vec![ArmAction { pose: now.state.ee_pose, gripper: now.state.gripper }; 8])
    }
}

#[test]
fn experts_succeed_and_a_standing_base_never_navigates() {
    let config = FalconConfig::default();
    let task = TaskDef::load("t2").unwrap();
    let spec = EpisodeSpec { task: task.clone(), region: "center".into(), seed: 3 };
    let expert = run_episode(&spec, &config, 32, SideControl::Expert, SideControl::Expert).unwrap();
    assert!(expert.success, "{expert:?}");

    let mut short = task.clone();
    short.time_limit_s = 3.0;
    let spec = EpisodeSpec { task: short, region: "center".into(), seed: 3 };
    let (mut base, mut arm) = (StandStill::default(), HoldArm);
    let report =
        run_episode(&spec, &config, 32, SideControl::Policy(&mut base), SideControl::Policy(&mut arm)).unwrap();
    assert!(!report.success && !report.reached("Navigation"), "{report:?}");
    assert!(report.reason.contains("time limit"), "{}", report.reason);
    // 3 s at 10 Hz, re-planning every 8 ticks: 4 inferences, every window with both cameras.
    assert_eq!(base.calls, 4);
    assert_eq!(base.frames_seen, 2 * base.calls);

    let mut table = StageTable::new("t2", task.stages().iter().map(|s| s.name().to_string()).collect());
    table.push(expert);
    table.push(report);
    let text = table.to_string();
    assert!(text.contains("Navigation") && text.contains("1/2") && text.contains("failed 1x: time limit"), "{text}");
}
