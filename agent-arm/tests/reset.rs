//! An episode reset leaves nothing of the last episode in the arm side: the first set-point of the new episode
//! starts where the arm now is, not where the last episode left the driver's set-point (the bug this guards:
//! a new episode began with the old gripper opening and dropped the toy at once).

use falcon_agent::{Control, Inference, Perception, Policy, Received, SideControl};
use falcon_agent_arm::{ArmAction, ArmObservation, ArmSide};
use falcon_common::config::FalconConfig;
use falcon_common::msg::{ArmState, Camera, CameraFrame, Pose};

/// Asks for the same far pose with the gripper wide open, whatever it sees.
struct OpenFar;

const FAR: [f32; 3] = [0.55, 0.15, 0.35];

impl Policy<ArmObservation, ArmAction> for OpenFar {
    fn name(&self) -> String {
        "open-far".into()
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
    fn infer(&mut self, _window: &[ArmObservation]) -> anyhow::Result<Vec<ArmAction>> {
        let pose = Pose { position: FAR, orientation: [0.0, 0.0, 0.0, 1.0] };
        Ok(vec![ArmAction { pose, gripper: 0.08 }; 16])
    }
}

fn perception(now: u64, x: f32, gripper: f32) -> Perception<ArmState> {
    let state = ArmState {
        seq: 0,
        stamp_ns: now,
        ee_pose: Pose { position: [x, 0.0, 0.25], orientation: [0.0, 0.0, 0.0, 1.0] },
        joint_positions: [0.0; 6],
        gripper,
    };
    let frame = |camera| CameraFrame { camera, seq: 0, stamp_ns: now, width: 4, height: 4, rgb8: vec![0; 48] };
    Perception {
        state: Some(Received::now(state, now)),
        cameras: [Camera::Wrist, Camera::Body].iter().map(|&c| (c, Some(Received::now(frame(c), now)))).collect(),
        latent: None,
        estop: false,
    }
}

#[test]
fn after_a_reset_the_arm_starts_from_its_new_state_not_the_old_set_point() {
    let mut config = FalconConfig::default();
    config.safety.require_latent = false;
    let mut side = SideControl::<ArmSide>::new(&config, Control::Policy(Box::new(OpenFar)), Inference::InTick).unwrap();
    let tick_ns = 10_000_000; // 100 Hz
    let mut now = 0;
    let mut last = None;
    for _ in 0..200 {
        now += tick_ns;
        last = side.tick(now, &perception(now, 0.30, 0.04), &[]).command;
    }
    let (target, _) = last.expect("commanding");
    assert!(target.gripper > 0.07, "the first episode opened the gripper: {}", target.gripper);

    side.reset();
    let no_state = Perception { state: None, ..perception(now, 0.0, 0.0) };
    now += tick_ns;
    assert!(side.tick(now, &no_state, &[]).command.is_none(), "nothing commanded before the new state");
    now += tick_ns;
    let (target, _) = side.tick(now, &perception(now, 0.20, 0.04), &[]).command.expect("seeded by the new state");
    let speed = config.limits.arm.max_linear_speed * 0.01;
    assert!((target.pose.position[0] - 0.20).abs() <= speed + 1e-5, "starts at the new x: {:?}", target.pose);
    assert!((target.gripper - 0.04).abs() <= 0.2 * 0.01 + 1e-5, "starts at the new opening: {}", target.gripper);
}
