//! The reward: velocity tracking, the paper's orientation term `r_ori = |g_xy - g_des_xy|^2` with
//! `g_des = R(q_des)^T g0` from the commanded pitch (roll 0), base-height tracking and the usual regularisers
//! (torque, joint acceleration, action rate, joint limits, vertical and tilting motion, shin contacts) plus a
//! feet-air-time term that rewards stepping rather than shuffling. Each weighted term is scaled by the policy
//! period, so the weights read per second; the termination penalty is paid once.

use falcon_common::msg::LEG_JOINTS;
use serde::{Deserialize, Serialize};

/// Weights of each term (positive: reward, negative: penalty).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardWeights {
    pub track_lin_vel: f32,
    pub track_ang_vel: f32,
    /// Width of the tracking kernels `exp(-err^2 / sigma)`, (m/s)^2 and (rad/s)^2.
    pub tracking_sigma: f32,
    pub orientation: f32,
    pub height: f32,
    pub lin_vel_z: f32,
    pub ang_vel_xy: f32,
    pub torques: f32,
    pub joint_acc: f32,
    pub action_rate: f32,
    pub joint_limits: f32,
    /// Fraction of each joint's range inside which the limit penalty is zero.
    pub soft_limit: f32,
    pub feet_air_time: f32,
    /// Swing time a step should last at least, seconds.
    pub air_time_target_s: f32,
    pub leg_contact: f32,
    /// Paid once when the episode ends in a fall (not scaled by the period).
    pub termination: f32,
    /// Clip each step's weighted sum at zero before the termination penalty (keeps early policies from
    /// learning that ending the episode is cheaper than living).
    pub only_positive: bool,
}

impl Default for RewardWeights {
    fn default() -> Self {
        Self {
            track_lin_vel: 1.0,
            track_ang_vel: 0.5,
            tracking_sigma: 0.25,
            orientation: -5.0,
            height: -30.0,
            lin_vel_z: -2.0,
            ang_vel_xy: -0.05,
            torques: -2e-4,
            joint_acc: -2.5e-7,
            action_rate: -0.01,
            joint_limits: -10.0,
            soft_limit: 0.9,
            feet_air_time: 1.0,
            air_time_target_s: 0.3,
            leg_contact: -1.0,
            termination: -5.0,
            only_positive: true,
        }
    }
}

/// What one policy step measured, for the reward.
#[derive(Debug, Clone, Copy)]
pub struct StepMeasures {
    /// Commanded `[vx, vy, wz, pitch, height]`.
    pub command: [f32; 5],
    /// Trunk linear and angular velocity, trunk frame.
    pub linear_velocity: [f32; 3],
    pub angular_velocity: [f32; 3],
    pub projected_gravity: [f32; 3],
    pub height: f32,
    pub q: [f32; LEG_JOINTS],
    pub limits: [[f32; 2]; LEG_JOINTS],
    /// Mean squared joint torque terms summed over the joints (over the step's joint cycles).
    pub torque_sq: f32,
    pub joint_acc_sq: f32,
    pub action: [f32; LEG_JOINTS],
    pub last_action: [f32; LEG_JOINTS],
    /// Per foot: swing time that just ended with a touch-down this step (0 when none did).
    pub landed_air_time: [f32; 4],
    pub leg_contacts: u32,
    pub fell: bool,
}

/// Each term's unweighted value, for the curves.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct RewardTerms {
    pub track_lin_vel: f32,
    pub track_ang_vel: f32,
    pub orientation: f32,
    pub height: f32,
    pub lin_vel_z: f32,
    pub ang_vel_xy: f32,
    pub torques: f32,
    pub joint_acc: f32,
    pub action_rate: f32,
    pub joint_limits: f32,
    pub feet_air_time: f32,
    pub leg_contact: f32,
}

impl RewardTerms {
    pub fn measure(m: &StepMeasures, w: &RewardWeights) -> Self {
        let [vx, vy, wz, pitch, height] = m.command;
        let lin_err = (vx - m.linear_velocity[0]).powi(2) + (vy - m.linear_velocity[1]).powi(2);
        let ang_err = (wz - m.angular_velocity[2]).powi(2);
        let limits: f32 =
            m.q.iter()
                .zip(&m.limits)
                .map(|(q, [lo, hi])| {
                    let (mid, half) = ((lo + hi) / 2.0, (hi - lo) / 2.0 * w.soft_limit);
                    ((q - mid).abs() - half).max(0.0)
                })
                .sum();
        let moving = (vx * vx + vy * vy).sqrt() > 0.1 || wz.abs() > 0.2;
        let air: f32 = m.landed_air_time.iter().filter(|t| **t > 0.0).map(|t| t - w.air_time_target_s).sum();
        Self {
            track_lin_vel: (-lin_err / w.tracking_sigma).exp(),
            track_ang_vel: (-ang_err / w.tracking_sigma).exp(),
            orientation: falcon_llc::orientation_error(&m.projected_gravity, 0.0, pitch),
            height: (m.height - height).powi(2),
            lin_vel_z: m.linear_velocity[2].powi(2),
            ang_vel_xy: m.angular_velocity[0].powi(2) + m.angular_velocity[1].powi(2),
            torques: m.torque_sq,
            joint_acc: m.joint_acc_sq,
            action_rate: m.action.iter().zip(&m.last_action).map(|(a, b)| (a - b).powi(2)).sum(),
            joint_limits: limits,
            feet_air_time: if moving { air } else { 0.0 },
            leg_contact: m.leg_contacts as f32,
        }
    }

    /// The step's reward for a policy period of `dt` seconds.
    pub fn total(&self, w: &RewardWeights, dt: f32, fell: bool) -> f32 {
        let sum = w.track_lin_vel * self.track_lin_vel
            + w.track_ang_vel * self.track_ang_vel
            + w.orientation * self.orientation
            + w.height * self.height
            + w.lin_vel_z * self.lin_vel_z
            + w.ang_vel_xy * self.ang_vel_xy
            + w.torques * self.torques
            + w.joint_acc * self.joint_acc
            + w.action_rate * self.action_rate
            + w.joint_limits * self.joint_limits
            + w.feet_air_time * self.feet_air_time
            + w.leg_contact * self.leg_contact;
        let mut r = sum * dt;
        if w.only_positive {
            r = r.max(0.0);
        }
        if fell {
            r += w.termination;
        }
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn measures() -> StepMeasures {
        StepMeasures {
            command: [0.5, 0.0, 0.0, 0.0, 0.28],
            linear_velocity: [0.5, 0.0, 0.0],
            angular_velocity: [0.0; 3],
            projected_gravity: [0.0, 0.0, -1.0],
            height: 0.28,
            q: [0.0; LEG_JOINTS],
            limits: [[-1.0, 1.0]; LEG_JOINTS],
            torque_sq: 0.0,
            joint_acc_sq: 0.0,
            action: [0.0; LEG_JOINTS],
            last_action: [0.0; LEG_JOINTS],
            landed_air_time: [0.0; 4],
            leg_contacts: 0,
            fell: false,
        }
    }

    #[test]
    fn perfect_tracking_earns_the_tracking_weights_and_errors_cost() {
        let w = RewardWeights::default();
        let t = RewardTerms::measure(&measures(), &w);
        assert_eq!((t.track_lin_vel, t.track_ang_vel, t.orientation, t.height), (1.0, 1.0, 0.0, 0.0));
        assert!((t.total(&w, 0.02, false) - 1.5 * 0.02).abs() < 1e-6);
        // Half a metre per second slow: exp(-0.25 / 0.25).
        let slow = RewardTerms::measure(&StepMeasures { linear_velocity: [0.0; 3], ..measures() }, &w);
        assert!((slow.track_lin_vel - (-1.0f32).exp()).abs() < 1e-6);
        // A body pitched 0.2 rad while level is commanded pays the orientation term sin(0.2)^2.
        let g = falcon_llc::desired_gravity(0.0, 0.2);
        let tilted = RewardTerms::measure(&StepMeasures { projected_gravity: g, ..measures() }, &w);
        assert!((tilted.orientation - 0.2f32.sin().powi(2)).abs() < 1e-6);
        // ... and nothing when that pitch is what was commanded.
        let asked = StepMeasures { projected_gravity: g, command: [0.5, 0.0, 0.0, 0.2, 0.28], ..measures() };
        assert!(RewardTerms::measure(&asked, &w).orientation < 1e-10);
    }

    #[test]
    fn limits_air_time_and_termination() {
        let w = RewardWeights::default();
        let mut m = measures();
        m.q[0] = 0.95; // soft limit at 0.9 of the half range
        m.landed_air_time = [0.5, 0.0, 0.1, 0.0];
        let t = RewardTerms::measure(&m, &w);
        assert!((t.joint_limits - 0.05).abs() < 1e-6, "{}", t.joint_limits);
        assert!((t.feet_air_time - (0.2 - 0.2)).abs() < 1e-6, "(0.5 - 0.3) + (0.1 - 0.3)");
        let standing = StepMeasures { command: [0.0, 0.0, 0.0, 0.0, 0.28], ..m };
        assert_eq!(RewardTerms::measure(&standing, &w).feet_air_time, 0.0, "no stepping reward when standing");
        // Clipped at zero, then the fall penalty.
        let bad = RewardTerms { joint_limits: 100.0, ..t };
        assert_eq!(bad.total(&w, 0.02, true), w.termination);
    }
}
