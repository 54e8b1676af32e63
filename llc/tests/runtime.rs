//! The 50/200 Hz runtime around a policy double: interpolation, clipping and clamps, the stale-command
//! watchdog, fall detection and damping, and a failing policy.

use std::sync::{Arc, Mutex};

use falcon_common::config::FalconConfig;
use falcon_common::msg::{BaseCommand, BaseState, CommandSource, LEG_JOINTS};
use falcon_llc::{LlcController, LocomotionPolicy, Mode, OBS_DIM};

/// Returns a fixed action and records every observation it was given.
struct Scripted {
    action: Arc<Mutex<[f32; LEG_JOINTS]>>,
    seen: Arc<Mutex<Vec<Vec<f32>>>>,
    last_action: bool,
    fail: Arc<Mutex<bool>>,
}

impl LocomotionPolicy for Scripted {
    fn name(&self) -> String {
        "scripted".into()
    }
    fn uses_last_action(&self) -> bool {
        self.last_action
    }
    fn act(&mut self, obs: &[f32]) -> anyhow::Result<[f32; LEG_JOINTS]> {
        self.seen.lock().unwrap().push(obs.to_vec());
        anyhow::ensure!(!*self.fail.lock().unwrap(), "scripted failure");
        Ok(*self.action.lock().unwrap())
    }
}

struct Rig {
    llc: LlcController,
    action: Arc<Mutex<[f32; LEG_JOINTS]>>,
    seen: Arc<Mutex<Vec<Vec<f32>>>>,
    fail: Arc<Mutex<bool>>,
}

const OFFSETS: [f32; LEG_JOINTS] = [0.0, 0.8, -1.5, 0.0, 0.8, -1.5, 0.0, 0.8, -1.5, 0.0, 0.8, -1.5];
const MS: u64 = 1_000_000;

fn rig(last_action: bool) -> Rig {
    let config = FalconConfig::default();
    let action = Arc::new(Mutex::new([0.0; LEG_JOINTS]));
    let seen = Arc::new(Mutex::new(Vec::new()));
    let fail = Arc::new(Mutex::new(false));
    let policy = Scripted { action: action.clone(), seen: seen.clone(), last_action, fail: fail.clone() };
    let limits = [[-1.0, 1.0], [-1.5, 3.4], [-2.7, -0.84]];
    let limits = std::array::from_fn(|i| limits[i % 3]);
    let llc = LlcController::new(config.llc.clone(), OFFSETS, limits, 0.30, Box::new(policy));
    Rig { llc, action, seen, fail }
}

fn state(q: [f32; LEG_JOINTS]) -> BaseState {
    BaseState {
        seq: 0,
        stamp_ns: 0,
        velocity: [0.0; 3],
        pitch: 0.0,
        height: 0.3,
        projected_gravity: [0.0, 0.0, -1.0],
        angular_velocity: [0.0; 3],
        joint_positions: q,
        joint_velocities: [0.0; LEG_JOINTS],
    }
}

fn command(vx: f32) -> BaseCommand {
    BaseCommand { seq: 1, stamp_ns: 0, source: CommandSource::Policy, vx, vy: 0.0, wz: 0.1, pitch: 0.05, height: 0.32 }
}

#[test]
fn each_policy_output_is_interpolated_over_four_joint_cycles_from_the_measured_pose() {
    let mut r = rig(false);
    *r.action.lock().unwrap() = [0.4; LEG_JOINTS];
    let measured = [0.1; LEG_JOINTS];
    let target: Vec<f32> = OFFSETS.iter().map(|o| o + 0.25 * 0.4).collect();
    let mut t = 0;
    for cycle in 1..=8u64 {
        let cmd = r.llc.tick(&state(measured), t);
        t += 5 * MS;
        let f = (((cycle - 1) % 4) + 1) as f32 / 4.0;
        for i in 0..LEG_JOINTS {
            // The first step starts at the measured pose, the second at the first's target (the same here).
            let from = if cycle <= 4 { measured[i] } else { target[i] };
            let expected = from + (target[i] - from) * f;
            assert!(
                (cmd.positions[i] - expected).abs() < 1e-6,
                "cycle {cycle} joint {i}: {} vs {expected}",
                cmd.positions[i]
            );
        }
        assert_eq!((cmd.kp, cmd.kd), (80.0, 2.0));
    }
    assert_eq!(r.llc.counters().policy_steps, 2, "50 Hz policy under 200 Hz joint cycles");
    assert_eq!(r.llc.counters().joint_cycles, 8);
}

#[test]
fn actions_are_clipped_and_targets_clamped_to_the_joint_limits() {
    let mut r = rig(false);
    let mut a = [0.0; LEG_JOINTS];
    a[0] = 100.0; // clipped to 4 -> 1 rad: at the hip's limit
    a[2] = 3.0; // calf -1.5 + 0.75 = -0.75: above its -0.84 upper limit
    *r.action.lock().unwrap() = a;
    let mut last = None;
    for k in 0..4 {
        last = Some(r.llc.tick(&state(OFFSETS), k * 5 * MS));
    }
    let q = last.unwrap().positions;
    assert!((q[0] - 1.0).abs() < 1e-6, "hip {}", q[0]);
    assert!((q[2] + 0.84).abs() < 1e-6, "calf {}", q[2]);
    let c = r.llc.counters();
    assert_eq!((c.clipped_actions, c.clamped_targets), (1, 1));
}

#[test]
fn a_missing_or_stale_command_stands_still_and_a_fresh_one_passes_through() {
    let mut r = rig(false);
    let a_quad = |obs: &Vec<f32>| obs[OBS_DIM - 5..OBS_DIM].to_vec();
    let mut t = 0;
    let run_step = |r: &mut Rig, t: &mut u64| {
        for _ in 0..4 {
            r.llc.tick(&state(OFFSETS), *t);
            *t += 5 * MS;
        }
    };
    run_step(&mut r, &mut t);
    assert_eq!(a_quad(&r.seen.lock().unwrap()[0]), vec![0.0, 0.0, 0.0, 0.0, 0.30], "nothing received yet");
    r.llc.set_command(command(0.5), t);
    run_step(&mut r, &mut t);
    assert_eq!(a_quad(&r.seen.lock().unwrap()[1]), vec![0.5, 0.0, 0.1, 0.05, 0.32]);
    // 250 ms later (the default timeout) it still counts; past it, the watchdog stands the robot still.
    t += 230 * MS;
    run_step(&mut r, &mut t);
    assert_eq!(a_quad(&r.seen.lock().unwrap()[2])[0], 0.5);
    t += 100 * MS;
    run_step(&mut r, &mut t);
    assert_eq!(a_quad(&r.seen.lock().unwrap()[3]), vec![0.0, 0.0, 0.0, 0.0, 0.30]);
    assert_eq!(r.llc.counters().stale_command_steps, 2);
}

#[test]
fn a_fall_latches_damping_mode_until_reset() {
    let mut r = rig(false);
    *r.action.lock().unwrap() = [0.2; LEG_JOINTS];
    for k in 0..4 {
        r.llc.tick(&state(OFFSETS), k * 5 * MS);
    }
    let mut fallen = state([0.3; LEG_JOINTS]);
    let tilt = 70f32.to_radians();
    fallen.projected_gravity = [tilt.sin(), 0.0, -tilt.cos()];
    let cmd = r.llc.tick(&fallen, 20 * MS);
    assert!(matches!(r.llc.mode(), Mode::Damping { tilt_deg } if (tilt_deg - 70.0).abs() < 0.1), "{:?}", r.llc.mode());
    assert_eq!((cmd.kp, cmd.kd, cmd.positions), (0.0, 2.0, [0.3; LEG_JOINTS]), "no stiffness, damping only");
    // Upright again, it stays in damping (a fallen robot is stood up by a person or a routine, then reset).
    let steps = r.llc.counters().policy_steps;
    for k in 0..8 {
        let cmd = r.llc.tick(&state([0.3; LEG_JOINTS]), (25 + 5 * k) * MS);
        assert_eq!(cmd.kp, 0.0);
    }
    assert_eq!(r.llc.counters().policy_steps, steps, "no policy step while damping");
    assert_eq!(r.llc.counters().falls, 1);
    r.llc.reset();
    let cmd = r.llc.tick(&state([0.3; LEG_JOINTS]), 100 * MS);
    assert_eq!(r.llc.mode(), Mode::Walking);
    assert_eq!(cmd.kp, 80.0);
    // Restarts from the measured pose, a quarter of the way to the new target.
    let expected = 0.3 + (OFFSETS[1] + 0.05 - 0.3) * 0.25;
    assert!((cmd.positions[1] - expected).abs() < 1e-6, "{} vs {expected}", cmd.positions[1]);
}

#[test]
fn a_failing_or_nan_policy_holds_the_last_target() {
    let mut r = rig(false);
    *r.action.lock().unwrap() = [0.4; LEG_JOINTS];
    let mut last = None;
    for k in 0..4 {
        last = Some(r.llc.tick(&state(OFFSETS), k * 5 * MS));
    }
    let held = last.unwrap().positions;
    *r.fail.lock().unwrap() = true;
    for k in 4..8 {
        assert_eq!(r.llc.tick(&state(OFFSETS), k * 5 * MS).positions, held);
    }
    *r.fail.lock().unwrap() = false;
    *r.action.lock().unwrap() = [f32::NAN; LEG_JOINTS];
    for k in 8..12 {
        assert_eq!(r.llc.tick(&state(OFFSETS), k * 5 * MS).positions, held);
    }
    assert_eq!(r.llc.counters().policy_errors, 2);
}

#[test]
fn the_previous_clipped_action_ends_the_observation_when_the_policy_reads_it() {
    let mut r = rig(true);
    *r.action.lock().unwrap() = [9.0; LEG_JOINTS];
    for k in 0..8 {
        r.llc.tick(&state(OFFSETS), k * 5 * MS);
    }
    let seen = r.seen.lock().unwrap();
    assert_eq!(seen[0].len(), OBS_DIM + LEG_JOINTS);
    assert_eq!(&seen[0][OBS_DIM..], &[0.0; LEG_JOINTS], "nothing acted yet");
    assert_eq!(&seen[1][OBS_DIM..], &[4.0; LEG_JOINTS], "the action as executed: clipped");
}
