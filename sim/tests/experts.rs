//! The scripted experts in-process: success rate and determinism.

use falcon_common::config::FalconConfig;
use falcon_sim::episode::run_experts;
use falcon_sim::sim::EpisodeSpec;
use falcon_sim::task::TaskDef;

fn spec(task: &str, seed: u64) -> EpisodeSpec {
    EpisodeSpec { task: TaskDef::load(task).unwrap(), region: "center".into(), seed }
}

#[test]
fn task2_experts_succeed_from_the_center_region() {
    let config = FalconConfig::default();
    let n = 20;
    let ok = (0..n).filter(|&seed| run_experts(&spec("t2", seed), &config).unwrap().success).count();
    assert!(ok * 100 >= n as usize * 95, "Task 2 experts: {ok}/{n}");
}

#[test]
fn task1_experts_succeed_from_the_center_region() {
    let config = FalconConfig::default();
    let n = 20;
    let ok = (0..n).filter(|&seed| run_experts(&spec("t1", seed), &config).unwrap().success).count();
    assert!(ok * 100 >= n as usize * 95, "Task 1 experts: {ok}/{n}");
}

#[test]
fn the_same_seed_gives_the_same_episode() {
    let config = FalconConfig::default();
    let a = run_experts(&spec("t2", 7), &config).unwrap();
    let b = run_experts(&spec("t2", 7), &config).unwrap();
    assert_eq!(format!("{a:?}"), format!("{b:?}"));
    let c = run_experts(&spec("t2", 8), &config).unwrap();
    assert_ne!(a.tcp_at_end, c.tcp_at_end, "different seeds start differently");
}

#[test]
fn simulated_operators_change_the_outcome_by_profile() {
    use falcon_sim::episode::{run_with_operators, Operators};
    use falcon_sim::experts::OperatorProfile;
    let config = FalconConfig::default();
    let skilled = Operators { base: Some(OperatorProfile::SKILLED), ..Operators::default() };
    for seed in 0..3 {
        let r = run_with_operators(&spec("t2", seed), &config, skilled, None).unwrap();
        assert!(r.success, "a skilled tele-base operator completes Task 2: {r:?}");
    }
    let expert = run_experts(&spec("t2", 0), &config).unwrap();
    let operated = run_with_operators(&spec("t2", 0), &config, skilled, None).unwrap();
    assert!(operated.duration_s > expert.duration_s, "reaction latency slows the episode down");
}

#[test]
fn walking_into_the_cabinet_ends_the_trial_with_a_collision() {
    use falcon_sim::sim::SimWorld;
    let config = FalconConfig::default();
    let mut world = SimWorld::new(&spec("t1", 0), config.limits.base.clone()).unwrap();
    // Straight ahead at full speed, steering onto the cabinet's centre line.
    while !world.done() && world.time_s < 20.0 {
        let p = world.base_pose();
        let heading = (-p.y).atan2(2.2 - p.x);
        let wz = (2.0 * (heading - p.yaw)).clamp(-1.0, 1.0);
        world.step([0.6, 0.0, wz, 0.0, 0.30]);
    }
    let outcome = world.outcome.clone().unwrap_or_else(|| panic!("the trial did not end: {:?}", world.base_pose()));
    assert!(!outcome.success);
    assert!(outcome.reason.contains("collision"), "{}", outcome.reason);
    assert!(world.base_pose().x < 2.0, "stopped at the cabinet front, not through it");
}

#[test]
fn a_hesitating_arm_expert_still_succeeds_later_and_the_base_waits_for_it() {
    use falcon_sim::episode::{run_with_operators, Operators};
    use falcon_sim::experts::arm::Hesitation;
    use falcon_sim::stages::Stage;
    let config = FalconConfig::default();
    let hesitating = Operators { arm_hesitation_s: 2.5, ..Operators::default() };
    for seed in 0..3 {
        let s = spec("t1", seed);
        let plain = run_experts(&s, &config).unwrap();
        let r = run_with_operators(&s, &config, hesitating, None).unwrap();
        assert!(r.success, "Task 1 with a hesitating arm: {r:?}");
        // The episode is longer by about the drawn pauses (the base's moves wait for the arm's stages).
        let pauses: f32 = [Stage::OpenDrawer, Stage::PickToy, Stage::PlaceToy]
            .iter()
            .map(|&st| Hesitation { max_s: 2.5, seed }.delay_s(st))
            .sum();
        let longer = r.duration_s - plain.duration_s;
        assert!(longer > 0.5 * pauses && longer < pauses + 3.0, "seed {seed}: {longer} s longer, pauses {pauses} s");
    }
}

#[test]
fn a_perturbed_arm_expert_records_clean_targets_and_still_succeeds() {
    use falcon_sim::episode::{run_with_operators, Operators};
    use falcon_sim::experts::ArmPerturbation;
    let config = FalconConfig::default();
    let perturbed = Operators { arm_perturbation: Some(ArmPerturbation::default()), ..Operators::default() };
    // On every tick with a recorded label: how far the driver's set-point (which converges on the executed
    // target) is from the label, metres.
    let label_gaps = |ops: Operators, seed: u64| {
        let mut gaps: Vec<f32> = Vec::new();
        let mut observe = |tick: &falcon_sim::episode::Tick| {
            if let (Some(goal), Some(set)) = (tick.arm_goal, tick.arm_setpoint) {
                let d: f32 = (0..3).map(|k| (goal.pose.position[k] - set.pose.position[k]).powi(2)).sum();
                gaps.push(d.sqrt());
            }
            Ok(())
        };
        let report = run_with_operators(&spec("t1", seed), &config, ops, Some(&mut observe)).unwrap();
        gaps.sort_by(f32::total_cmp);
        (report, gaps[gaps.len() / 2])
    };
    for seed in 0..2 {
        let (plain, clean_gap) = label_gaps(Operators::default(), seed);
        let (r, gap) = label_gaps(perturbed, seed);
        assert!(plain.success && r.success, "seed {seed}: plain {plain:?}, perturbed {r:?}");
        // The arm executes noisy targets while the labels stay the expert's: the set-point sits millimetres off
        // the label (were the labels the executed targets, the set-point would settle on them as it does
        // without noise; seeds 0 and 1: 9.0 and 9.3 mm, against 0.0 and 0.1 mm without noise).
        assert!(gap > clean_gap + 0.002, "seed {seed}: median label gap {gap} m perturbed, {clean_gap} m clean");
    }
}

#[test]
fn every_revision_of_the_arm_plans_completes_both_tasks_and_they_differ() {
    use falcon_sim::episode::{run_with_operators, Operators};
    use falcon_sim::experts::arm::ArmPlan;
    let config = FalconConfig::default();
    for task in ["t1", "t2"] {
        let mut ends = Vec::new();
        for arm_plan in ArmPlan::ALL {
            let operators = Operators { arm_plan, ..Operators::default() };
            for seed in 0..2 {
                let r = run_with_operators(&spec(task, seed), &config, operators, None).unwrap();
                assert!(r.success, "{task} with the {} arm plans, seed {seed}: {r:?}", arm_plan.name());
                if seed == 0 {
                    ends.push((arm_plan.name(), format!("{r:?}")));
                }
            }
        }
        // Each revision moves differently, so its episodes end differently (the default is v3), except v2 and
        // v4 in Task 2: they differ only in the pick, and Task 2's toy starts in the gripper.
        for (i, a) in ends.iter().enumerate() {
            for b in &ends[i + 1..] {
                if task == "t2" && (a.0, b.0) == ("v2", "v4") {
                    assert_eq!(a.1, b.1, "t2: v2 and v4 place and close alike");
                } else {
                    assert_ne!(a.1, b.1, "{task}: the {} and {} plans gave the same episode", a.0, b.0);
                }
            }
        }
        let default = run_with_operators(&spec(task, 0), &config, Operators::default(), None).unwrap();
        assert_eq!(format!("{default:?}"), ends[2].1, "{task}: the default is v3");
    }
    assert_eq!("v1".parse::<ArmPlan>().unwrap(), ArmPlan::V1);
    let err = "v9".parse::<ArmPlan>().unwrap_err().to_string();
    assert!(err.contains("v9") && err.contains("v1"), "{err}");
}

/// The largest move of the arm expert's goal from one 10 Hz goal to the next while it picks the toy, from
/// its last goal at the ready pose to the first close of the gripper on the toy, metres (arm base frame).
fn largest_pick_goal_step(arm_plan: falcon_sim::experts::arm::ArmPlan) -> f32 {
    use falcon_sim::episode::{run_with_operators, Operators};
    use falcon_sim::stages::Stage;
    let config = FalconConfig::default();
    let mut ready = None::<[f32; 3]>;
    // (position, gripper, picking) of every goal.
    let mut goals: Vec<([f32; 3], f32, bool)> = Vec::new();
    let mut observe = |tick: &falcon_sim::episode::Tick| -> anyhow::Result<()> {
        ready.get_or_insert_with(|| tick.world.ee_in_arm_base().translation.vector.into());
        if let Some(goal) = tick.arm_goal {
            goals.push((goal.pose.position, goal.gripper, tick.world.stage() == Some(Stage::PickToy)));
        }
        Ok(())
    };
    let operators = Operators { arm_plan, ..Operators::default() };
    let r = run_with_operators(&spec("t1", 0), &config, operators, Some(&mut observe)).unwrap();
    assert!(r.success, "{}: {r:?}", arm_plan.name());
    let distance =
        |a: [f32; 3], b: [f32; 3]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
    let ready = ready.unwrap();
    // The opening's plan may still be running when the drawer counts as open: the pick's goals start with the
    // gripper opened off the handle, and its close on the toy is the next close.
    let open = goals.iter().position(|&(_, g, picking)| picking && g > 0.05).expect("the gripper opens");
    let close = open + goals[open..].iter().position(|&(_, g, _)| g < 0.01).expect("the gripper closes on the toy");
    // The pick starts from the ready pose, the goal nearest it (the base's own motion moves it by centimetres).
    let from = (open..close)
        .min_by(|&a, &b| distance(goals[a].0, ready).total_cmp(&distance(goals[b].0, ready)))
        .expect("goals before the close");
    goals[from..=close].windows(2).map(|w| distance(w[0].0, w[1].0)).fold(0.0, f32::max)
}

#[test]
fn v4_moves_to_the_toy_a_centimetre_per_goal_where_v2_jumps() {
    use falcon_sim::experts::arm::ArmPlan;
    let v2 = largest_pick_goal_step(ArmPlan::V2);
    let v4 = largest_pick_goal_step(ArmPlan::V4);
    // v4: 0.10 m/s at 10 Hz (the base's own motion moves the arm-base frame by millimetres).
    assert!(v4 < 0.012, "v4's largest goal step {v4} m");
    assert!(v2 > 0.10, "v2 jumps from the ready pose to the pre-grasp: largest step {v2} m");
}
