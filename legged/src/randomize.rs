//! Domain randomisation: per episode, the ground friction, the payload (the arm's mass and where its centre
//! sits), the motors' strength and the actuation latency are drawn from configured ranges, so a controller
//! trained here does not rely on one exact robot.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

/// Ranges, each `[min, max]` (equal ends: no randomisation).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Randomization {
    pub friction: [f32; 2],
    /// Multiplier on the arm's (payload) mass.
    pub payload_scale: [f32; 2],
    /// Largest shift of the payload's centre of mass along each axis, metres.
    pub payload_com_shift: f32,
    /// Multiplier on the PD gains and the torque limits.
    pub motor_strength: [f32; 2],
    /// Actuation latency in control steps of 5 ms.
    pub latency_steps: [u32; 2],
}

impl Default for Randomization {
    fn default() -> Self {
        Self {
            friction: [0.5, 1.25],
            payload_scale: [0.7, 1.3],
            payload_com_shift: 0.05,
            motor_strength: [0.9, 1.1],
            latency_steps: [0, 2],
        }
    }
}

impl Randomization {
    /// No randomisation: the nominal robot.
    pub fn none() -> Self {
        Self {
            friction: [1.0, 1.0],
            payload_scale: [1.0, 1.0],
            payload_com_shift: 0.0,
            motor_strength: [1.0, 1.0],
            latency_steps: [0, 0],
        }
    }

    pub fn validate(&self) -> anyhow::Result<()> {
        for (field, [lo, hi]) in [
            ("friction", self.friction),
            ("payload_scale", self.payload_scale),
            ("motor_strength", self.motor_strength),
        ] {
            anyhow::ensure!(
                lo.is_finite() && hi.is_finite() && 0.0 <= lo && lo <= hi,
                "randomization `{field}`: [{lo}, {hi}] is not an ordered non-negative range"
            );
        }
        anyhow::ensure!(self.latency_steps[0] <= self.latency_steps[1], "randomization `latency_steps`: not ordered");
        anyhow::ensure!(
            self.payload_com_shift.is_finite() && self.payload_com_shift >= 0.0,
            "randomization `payload_com_shift` must be non-negative"
        );
        Ok(())
    }

    /// This episode's draw.
    pub fn sample(&self, seed: u64) -> EpisodeParams {
        let mut rng = StdRng::seed_from_u64(seed ^ 0x001E_66ED);
        let mut within = |[lo, hi]: [f32; 2]| if hi > lo { rng.random_range(lo..=hi) } else { lo };
        let friction = within(self.friction);
        let payload_scale = within(self.payload_scale);
        let motor_strength = within(self.motor_strength);
        let s = self.payload_com_shift;
        let shift = nalgebra::Vector3::new(within([-s, s]), within([-s, s]), within([-s, s]));
        let [l0, l1] = self.latency_steps;
        let latency_steps = if l1 > l0 { rng.random_range(l0..=l1) } else { l0 };
        EpisodeParams { friction, payload_scale, payload_com_shift: shift, motor_strength, latency_steps }
    }
}

/// One episode's robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeParams {
    pub friction: f32,
    pub payload_scale: f32,
    pub payload_com_shift: nalgebra::Vector3<f32>,
    pub motor_strength: f32,
    pub latency_steps: u32,
}

impl EpisodeParams {
    pub fn nominal() -> Self {
        Randomization::none().sample(0)
    }
}
