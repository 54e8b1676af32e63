//! Base motion. The paper's base is a velocity- and pose-controllable platform behind an RL low-level
//! controller, driven open loop; here [`TrackingBase`] models that controller's tracking: first-order lag,
//! per-episode velocity scale and bias errors, noise, heading drift and command limits (`sim.base =
//! "tracking"`, the default). [`crate::legged_base::LeggedBase`] is the physics-based one.

use rand::rngs::StdRng;
use rand::Rng;

use falcon_common::config::BaseLimits;

/// Planar pose plus the body attitude and height the arm base rides on.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BasePose {
    pub x: f32,
    pub y: f32,
    pub yaw: f32,
    /// Body pitch, positive nose down (rad).
    pub pitch: f32,
    /// Trunk centre height above the floor (m).
    pub height: f32,
}

/// Measured body-frame velocity.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BaseTwist {
    pub vx: f32,
    pub vy: f32,
    pub wz: f32,
}

/// A base that follows `a_quad` commands.
pub trait BaseDynamics: Send {
    fn reset(&mut self, pose: BasePose, rng: &mut StdRng);
    /// Advances by `dt` seconds under the command `[vx, vy, wz, pitch, height]`.
    fn step(&mut self, command: [f32; 5], dt: f32, rng: &mut StdRng);
    fn pose(&self) -> BasePose;
    fn twist(&self) -> BaseTwist;
    fn angular_velocity(&self) -> [f32; 3];
    /// Leg joint positions and velocities (for the state message and rendering).
    fn legs(&self) -> ([f32; 12], [f32; 12]);
    /// Why the base can no longer go on (a fall), if it cannot: the episode ends with it.
    fn fault(&self) -> Option<String> {
        None
    }
}

/// Tracking errors of one episode, drawn at reset.
#[derive(Debug, Clone, Copy)]
pub struct TrackingErrors {
    pub scale: [f32; 3],
    pub bias: [f32; 3],
    /// Constant yaw drift (rad/s) while moving.
    pub drift: f32,
}

/// Open-loop velocity tracking of an LLC.
pub struct TrackingBase {
    limits: BaseLimits,
    /// Time constants of the lag: planar velocity, yaw rate, attitude/height (s).
    tau_v: f32,
    tau_w: f32,
    tau_pose: f32,
    noise: f32,
    errors: TrackingErrors,
    pose: BasePose,
    twist: BaseTwist,
    pitch_rate: f32,
    gait_phase: f32,
    legs: ([f32; 12], [f32; 12]),
    standing: [f32; 12],
}

impl TrackingBase {
    pub fn new(limits: BaseLimits, standing_legs: [f32; 12]) -> Self {
        Self {
            limits,
            tau_v: 0.25,
            tau_w: 0.2,
            tau_pose: 0.3,
            noise: 0.02,
            errors: TrackingErrors { scale: [1.0; 3], bias: [0.0; 3], drift: 0.0 },
            pose: BasePose::default(),
            twist: BaseTwist::default(),
            pitch_rate: 0.0,
            gait_phase: 0.0,
            legs: (standing_legs, [0.0; 12]),
            standing: standing_legs,
        }
    }

    pub fn errors(&self) -> TrackingErrors {
        self.errors
    }

    /// Leg angles for a trot at the current speed and a crouch for the commanded height (for the state and the
    /// picture; the tracking model does not simulate contacts).
    fn animate_legs(&mut self, dt: f32) {
        let speed = (self.twist.vx.powi(2) + self.twist.vy.powi(2)).sqrt() + 0.2 * self.twist.wz.abs();
        self.gait_phase = (self.gait_phase + dt * 2.0 * std::f32::consts::PI * 2.0 * (speed > 0.02) as u8 as f32)
            % (2.0 * std::f32::consts::PI);
        let crouch = (0.30 - self.pose.height) * 3.0;
        let swing = (speed * 0.6).min(0.35);
        let mut q = self.standing;
        let prev = self.legs.0;
        for leg in 0..4 {
            // Diagonal pairs (FL+RR, FR+RL) move together.
            let phase = self.gait_phase + if leg == 0 || leg == 3 { 0.0 } else { std::f32::consts::PI };
            q[leg * 3 + 1] += crouch + swing * phase.sin();
            q[leg * 3 + 2] -= 2.0 * crouch - swing * 0.8 * phase.cos().max(0.0);
        }
        let mut v = [0.0; 12];
        for i in 0..12 {
            v[i] = (q[i] - prev[i]) / dt.max(1e-6);
        }
        self.legs = (q, v);
    }
}

fn lag(current: f32, target: f32, dt: f32, tau: f32) -> f32 {
    current + (target - current) * (dt / (tau + dt))
}

impl BaseDynamics for TrackingBase {
    fn reset(&mut self, pose: BasePose, rng: &mut StdRng) {
        self.pose = pose;
        self.twist = BaseTwist::default();
        self.errors = TrackingErrors {
            scale: [rng.random_range(0.9..1.1), rng.random_range(0.85..1.15), rng.random_range(0.9..1.1)],
            bias: [rng.random_range(-0.02..0.02), rng.random_range(-0.02..0.02), rng.random_range(-0.03..0.03)],
            drift: rng.random_range(-0.02..0.02),
        };
        self.legs = (self.standing, [0.0; 12]);
    }

    fn step(&mut self, command: [f32; 5], dt: f32, rng: &mut StdRng) {
        let l = &self.limits;
        let clamp = |v: f32, r: [f32; 2]| v.clamp(r[0], r[1]);
        let [vx, vy, wz, pitch, height] = [
            clamp(command[0], l.vx),
            clamp(command[1], l.vy),
            clamp(command[2], l.wz),
            clamp(command[3], l.pitch),
            clamp(command[4], l.height),
        ];
        let e = self.errors;
        let moving = vx.abs() + vy.abs() + wz.abs() > 1e-3;
        let noise = |rng: &mut StdRng| if moving { rng.random_range(-1.0..1.0) * self.noise } else { 0.0 };
        let bias = |b: f32| if moving { b } else { 0.0 };
        let target = [
            vx * e.scale[0] + bias(e.bias[0]),
            vy * e.scale[1] + bias(e.bias[1]),
            wz * e.scale[2] + bias(e.bias[2]) + bias(e.drift),
        ];
        self.twist.vx = lag(self.twist.vx, target[0], dt, self.tau_v) + noise(rng) * dt.sqrt();
        self.twist.vy = lag(self.twist.vy, target[1], dt, self.tau_v) + noise(rng) * dt.sqrt();
        self.twist.wz = lag(self.twist.wz, target[2], dt, self.tau_w) + noise(rng) * dt.sqrt();
        let p = &mut self.pose;
        let (s, c) = p.yaw.sin_cos();
        p.x += (self.twist.vx * c - self.twist.vy * s) * dt;
        p.y += (self.twist.vx * s + self.twist.vy * c) * dt;
        p.yaw = wrap_angle(p.yaw + self.twist.wz * dt);
        let new_pitch = lag(p.pitch, pitch, dt, self.tau_pose);
        self.pitch_rate = (new_pitch - p.pitch) / dt.max(1e-6);
        p.pitch = new_pitch;
        p.height = lag(p.height, height, dt, self.tau_pose);
        self.animate_legs(dt);
    }

    fn pose(&self) -> BasePose {
        self.pose
    }

    fn twist(&self) -> BaseTwist {
        self.twist
    }

    fn angular_velocity(&self) -> [f32; 3] {
        [0.0, self.pitch_rate, self.twist.wz]
    }

    fn legs(&self) -> ([f32; 12], [f32; 12]) {
        self.legs
    }
}

pub fn wrap_angle(a: f32) -> f32 {
    let two_pi = 2.0 * std::f32::consts::PI;
    let mut a = (a + std::f32::consts::PI) % two_pi;
    if a < 0.0 {
        a += two_pi;
    }
    a - std::f32::consts::PI
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn follows_a_forward_command_with_lag_and_bounded_error() {
        let mut rng = StdRng::seed_from_u64(3);
        let mut b = TrackingBase::new(BaseLimits::default(), [0.0; 12]);
        b.reset(BasePose { height: 0.3, ..Default::default() }, &mut rng);
        b.step([0.5, 0.0, 0.0, 0.0, 0.3], 0.01, &mut rng);
        assert!(b.twist().vx < 0.1, "first-order lag");
        for _ in 0..300 {
            b.step([0.5, 0.0, 0.0, 0.0, 0.3], 0.01, &mut rng);
        }
        let p = b.pose();
        assert!((p.x - 1.4).abs() < 0.3, "about 0.5 m/s for 3 s minus the lag: {}", p.x);
        assert!(p.y.abs() < 0.2);
    }

    #[test]
    fn commands_are_limited_and_pitch_and_height_track() {
        let mut rng = StdRng::seed_from_u64(1);
        let l = BaseLimits::default();
        let mut b = TrackingBase::new(l.clone(), [0.0; 12]);
        b.reset(BasePose { height: 0.3, ..Default::default() }, &mut rng);
        for _ in 0..500 {
            b.step([9.0, 0.0, 0.0, 1.0, 0.1], 0.01, &mut rng);
        }
        assert!(b.twist().vx < l.vx[1] * 1.2);
        assert!((b.pose().pitch - l.pitch[1]).abs() < 0.01);
        assert!((b.pose().height - l.height[0]).abs() < 0.01);
    }

    #[test]
    fn angles_wrap() {
        assert!((wrap_angle(3.5) - (3.5 - 2.0 * std::f32::consts::PI)).abs() < 1e-6);
        assert!((wrap_angle(-3.5) - (-3.5 + 2.0 * std::f32::consts::PI)).abs() < 1e-6);
    }
}
