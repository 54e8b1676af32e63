//! The learned low-level locomotion controller (paper Sec. IV-C): the observation
//! `s_LLC = [q, q_dot, g, omega, a_quad]` (optionally followed by the previous action), the desired projected
//! gravity for a commanded roll/pitch and the orientation-tracking term, the actor network and its checkpoint
//! ([`actor`]), and the 50/200 Hz runtime with its protections ([`controller`]).

pub mod actor;
pub mod controller;
pub mod legs;

use std::path::Path;

use anyhow::ensure;
use falcon_common::config::FalconConfig;
use falcon_common::msg::{BaseCommand, BaseState, LEG_JOINTS};

pub use actor::{Actor, ActorCheckpoint, ActorSpec, TrainedWith};
pub use controller::{LlcController, LocomotionPolicy, Mode};

/// Length of `s_LLC`: 12 joint positions, 12 velocities, gravity (3), angular velocity (3), `a_quad` (5).
pub const OBS_DIM: usize = 2 * LEG_JOINTS + 3 + 3 + 5;

/// Builds `s_LLC` in the paper's order.
pub fn observation(state: &BaseState, command: &BaseCommand) -> [f32; OBS_DIM] {
    let mut s = [0.0; OBS_DIM];
    s[..LEG_JOINTS].copy_from_slice(&state.joint_positions);
    s[LEG_JOINTS..2 * LEG_JOINTS].copy_from_slice(&state.joint_velocities);
    s[24..27].copy_from_slice(&state.projected_gravity);
    s[27..30].copy_from_slice(&state.angular_velocity);
    s[30..35].copy_from_slice(&command.as_array());
    s
}

/// `g_des = R(q_des)^T g0`: world gravity `[0, 0, -1]` seen from a body at the commanded roll and pitch.
pub fn desired_gravity(roll: f32, pitch: f32) -> [f32; 3] {
    // R = Ry(pitch) * Rx(roll); R^T applied to [0, 0, -1] is minus the third row of R.
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    [sp, -sr * cp, -cr * cp]
}

/// The orientation term `|g_xy - g_des_xy|^2` (a penalty: zero when the body tracks the commanded attitude).
pub fn orientation_error(gravity: &[f32; 3], roll: f32, pitch: f32) -> f32 {
    let d = desired_gravity(roll, pitch);
    (gravity[0] - d[0]).powi(2) + (gravity[1] - d[1]).powi(2)
}

/// Leg joint targets from a policy's action: offsets (scaled by `action_scale`, radians per unit) from the
/// robot's standing pose, so a zero action stands — the usual parameterisation of legged RL policies.
pub struct JointTargets {
    standing: [f32; LEG_JOINTS],
    action_scale: f32,
}

impl JointTargets {
    /// The standing pose of the robot model (from its URDF geometry).
    pub fn new(robot: &falcon_robot::RobotModel, action_scale: f32) -> Self {
        Self { standing: robot.standing_legs(), action_scale }
    }

    pub fn standing(&self) -> [f32; LEG_JOINTS] {
        self.standing
    }

    /// `q_target = q_standing + scale * action`, in the order of [`falcon_robot::LEG_JOINT_NAMES`].
    pub fn targets(&self, action: &[f32; LEG_JOINTS]) -> [f32; LEG_JOINTS] {
        std::array::from_fn(|i| self.standing[i] + self.action_scale * action[i])
    }
}

/// The joint offsets a zero action holds: the config's, else the robot model's standing pose.
pub fn joint_offsets(config: &FalconConfig, robot: &falcon_robot::RobotModel) -> [f32; LEG_JOINTS] {
    config.llc.default_joint_offsets.unwrap_or_else(|| robot.standing_legs())
}

/// What the config's `[llc]` section makes of actions, as a checkpoint records it.
pub fn deployed_settings(config: &FalconConfig, robot: &falcon_robot::RobotModel) -> TrainedWith {
    let l = &config.llc;
    TrainedWith {
        policy_hz: l.policy_hz,
        kp: l.kp,
        kd: l.kd,
        action_scale: l.action_scale,
        action_clip: l.action_clip,
        default_joint_offsets: joint_offsets(config, robot),
    }
}

/// Refuses to run a checkpoint under settings other than those it was trained with, naming the field and both
/// values: the same action means another motion under other gains, offsets, scale or rate.
pub fn check_trained_with(trained: &TrainedWith, deployed: &TrainedWith) -> anyhow::Result<()> {
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-6 * a.abs().max(b.abs()).max(1.0);
    for (field, t, d) in [
        ("llc.policy_hz", trained.policy_hz, deployed.policy_hz),
        ("llc.kp", trained.kp as f64, deployed.kp as f64),
        ("llc.kd", trained.kd as f64, deployed.kd as f64),
        ("llc.action_scale", trained.action_scale as f64, deployed.action_scale as f64),
        ("llc.action_clip", trained.action_clip as f64, deployed.action_clip as f64),
    ] {
        ensure!(close(t, d), "`{field}` is {d} here, but the controller checkpoint was trained with {t}");
    }
    for i in 0..LEG_JOINTS {
        let (t, d) = (trained.default_joint_offsets[i], deployed.default_joint_offsets[i]);
        ensure!(
            close(t as f64, d as f64),
            "`llc.default_joint_offsets` joint {} ({}) is {d} here, but the controller checkpoint was trained with {t}",
            i,
            falcon_robot::LEG_JOINT_NAMES[i]
        );
    }
    Ok(())
}

/// The controller for `config` running the checkpoint in `dir`, checked against the config's settings.
pub fn load_controller(
    config: &FalconConfig,
    robot: &falcon_robot::RobotModel,
    dir: &Path,
) -> anyhow::Result<LlcController> {
    let checkpoint = ActorCheckpoint::load(dir)?;
    let deployed = deployed_settings(config, robot);
    check_trained_with(&checkpoint.meta.trained_with, &deployed)
        .map_err(|e| anyhow::anyhow!("controller checkpoint {}: {e}", dir.display()))?;
    Ok(LlcController::new(
        config.llc.clone(),
        deployed.default_joint_offsets,
        robot.leg_joint_limits(),
        config.limits.base.nominal_height,
        Box::new(checkpoint.actor),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_action_stands_in_the_robot_models_pose() {
        let robot = falcon_robot::RobotModel::embedded().unwrap();
        let targets = JointTargets::new(&robot, 0.25);
        assert_eq!(targets.targets(&[0.0; LEG_JOINTS]), robot.standing_legs());
        let bent = targets.targets(&[1.0; LEG_JOINTS]);
        assert!((bent[1] - robot.standing_legs()[1] - 0.25).abs() < 1e-6);
        // Thigh and calf of a standing leg are bent (not a straight leg): the pose comes from the geometry.
        assert!(robot.standing_legs()[2] < -0.5, "{:?}", robot.standing_legs());
    }

    #[test]
    fn level_body_sees_gravity_straight_down() {
        assert_eq!(desired_gravity(0.0, 0.0), [0.0, -0.0, -1.0]);
        let g = desired_gravity(0.0, 0.3);
        assert!((g[0] - 0.3f32.sin()).abs() < 1e-6, "nose-down pitch tilts gravity forward in the body frame");
        assert!(orientation_error(&g, 0.0, 0.3) < 1e-10);
        assert!(orientation_error(&[0.0, 0.0, -1.0], 0.0, 0.3) > 0.05);
    }
}
