//! Simulated operators in the evaluation loop go through the sides' own teleop interfaces: one takes a running
//! policy's base over and hands it back through the take-over arbiter, and operators in place of a side's
//! program (`--control teleop`) complete that side's stages beside the other side's expert.

use falcon_common::config::FalconConfig;
use falcon_common::msg::ControlHolder;
use falcon_eval::{run_episode, EpisodeRun, SideBy, TakeoverPlan, TrajectorySample};
use falcon_sim::experts::OperatorProfile;
use falcon_sim::sim::EpisodeSpec;
use falcon_sim::task::TaskDef;

mod common;
use common::StandStill;

fn spec(task: &str, seed: u64, time_limit_s: Option<f32>) -> EpisodeSpec {
    let mut task = TaskDef::load(task).unwrap();
    if let Some(limit) = time_limit_s {
        task.time_limit_s = limit;
    }
    EpisodeSpec { task, region: "center".into(), seed }
}

/// Planar distance the trunk moved between simulated times `from` and `to`.
fn moved(run: &EpisodeRun, from: f32, to: f32) -> f32 {
    let at = |t: f32| -> &TrajectorySample {
        run.trajectory.iter().min_by(|a, b| (a.time_s - t).abs().total_cmp(&(b.time_s - t).abs())).unwrap()
    };
    let (a, b) = (at(from).base, at(to).base);
    (a[0] - b[0]).hypot(a[1] - b[1])
}

#[test]
fn an_operator_takes_a_standing_policy_base_over_drives_it_and_hands_it_back() {
    let config = FalconConfig::default();
    let plan = TakeoverPlan::parse("skilled@1-4").unwrap();
    let base = SideBy::TakenOver(Box::new(StandStill::default()), plan);
    let run = run_episode(&spec("t2", 3, Some(7.0)), &config, 32, base, SideBy::Expert, None).unwrap();

    let switches: Vec<(ControlHolder, f32)> = run.handovers.iter().map(|h| (h.to, h.time_s)).collect();
    assert_eq!(run.handovers.len(), 3, "{switches:?}");
    assert!(run.handovers.iter().all(|h| h.side == "base"));
    let [take, release, back] = [&run.handovers[0], &run.handovers[1], &run.handovers[2]];
    assert_eq!(
        (take.to, release.to, back.to),
        (ControlHolder::Operator, ControlHolder::HandingBack, ControlHolder::Policy)
    );
    assert!((take.time_s - 1.0).abs() < 0.05, "taken over at {} s, engaged from 1 s", take.time_s);
    assert!((release.time_s - 4.0).abs() < 0.05, "released at {} s, engaged until 4 s", release.time_s);
    let hold = config.safety.handback_hold_ms as f32 / 1000.0;
    assert!((back.time_s - release.time_s - hold).abs() < 0.05, "policy back at {} s", back.time_s);
    assert_eq!(release.reason, "operator released");

    // The policy stands still; the operator drives the expert's approach while it holds the base.
    assert!(moved(&run, 0.0, 1.0) < 0.02, "moved {} m before the take-over", moved(&run, 0.0, 1.0));
    assert!(moved(&run, 1.0, 4.0) > 0.3, "moved only {} m under the operator", moved(&run, 1.0, 4.0));
    assert!(moved(&run, 5.5, 7.0) < 0.05, "moved {} m after the hand-back", moved(&run, 5.5, 7.0));
    // 3 s of the base's 50 Hz driver ticks under the operator.
    let operated = run.operated_ticks.base;
    assert!((148..=152).contains(&operated), "{operated} ticks operated");
    assert_eq!(run.operated_ticks.arm, 0);
}

#[test]
fn operators_in_place_of_a_side_complete_its_stages_through_its_teleop_interface() {
    let config = FalconConfig::default();
    let profile = OperatorProfile::SKILLED;
    let tele_base =
        run_episode(&spec("t2", 3, None), &config, 32, SideBy::Operator(profile), SideBy::Expert, None).unwrap();
    let r = &tele_base.report;
    assert!(r.succeeded("Navigation"), "tele-base: {r:?}");
    assert!(tele_base.operated_ticks.base > 0 && tele_base.handovers.is_empty());

    // The arm operator sends absolute poses (position and orientation), as a 6-DoF device does.
    let tele_arm =
        run_episode(&spec("t2", 3, None), &config, 32, SideBy::Expert, SideBy::Operator(profile), None).unwrap();
    let r = &tele_arm.report;
    assert!(r.succeeded("Place Toy"), "tele-arm: {r:?}");
    assert!(tele_arm.operated_ticks.arm > 0);
}
