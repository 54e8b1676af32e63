//! Perturbed execution for demonstrations with recoveries (DART, Laskey et al. 2017): the robot executes the
//! expert's base command plus temporally correlated noise, while the recording keeps the expert's own command
//! as the label. A policy trained on such data has seen — and learned to correct — the off-nominal poses its
//! own small errors lead to; clean demonstrations only ever show the nominal path. The base's noise is on its
//! velocity command, the arm's on its end-effector target's position.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

/// Ornstein-Uhlenbeck noise on `vx, vy, wz` of the executed `a_quad`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BasePerturbation {
    /// Stationary standard deviation of the noise on vx, vy (m/s) and wz (rad/s).
    pub sigma: [f32; 3],
    /// Correlation time, seconds.
    pub tau_s: f32,
    /// Noise scale once the Navigation stage is done (station keeping during manipulation).
    pub after_navigation: f32,
}

impl Default for BasePerturbation {
    fn default() -> Self {
        Self { sigma: [0.08, 0.06, 0.25], tau_s: 0.6, after_navigation: 0.4 }
    }
}

/// Ornstein-Uhlenbeck noise on the position of the executed end-effector target (arm base frame). Small
/// against the arm expert's waypoint tolerance (1.2 cm) so its plan still completes, large against the
/// centimetre a grasp has: the recordings show the expert steering back onto the handle and the toy.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ArmPerturbation {
    /// Stationary standard deviation of the noise on x, y, z, metres.
    pub sigma: [f32; 3],
    /// Correlation time, seconds.
    pub tau_s: f32,
}

impl Default for ArmPerturbation {
    fn default() -> Self {
        Self { sigma: [0.006, 0.006, 0.004], tau_s: 0.5 }
    }
}

/// Three-axis OU noise with its own seeded generator.
struct OuNoise {
    sigma: [f32; 3],
    tau_s: f32,
    rng: StdRng,
    state: [f32; 3],
}

impl OuNoise {
    fn new(sigma: [f32; 3], tau_s: f32, seed: u64) -> Self {
        Self { sigma, tau_s, rng: StdRng::seed_from_u64(seed), state: [0.0; 3] }
    }

    fn advance(&mut self, dt: f32) -> [f32; 3] {
        let a = (-dt / self.tau_s.max(1e-3)).exp();
        let b = (1.0 - a * a).sqrt();
        for (i, s) in self.state.iter_mut().enumerate() {
            // Exact OU step with unit-variance Gaussian increments (Box-Muller).
            let u1: f32 = 1.0 - self.rng.random::<f32>();
            let u2: f32 = self.rng.random::<f32>();
            let n = (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos();
            *s = a * *s + b * self.sigma[i] * n;
        }
        self.state
    }
}

/// The base's noise process of one episode.
pub struct Perturber {
    after_navigation: f32,
    noise: OuNoise,
}

impl Perturber {
    pub fn new(cfg: BasePerturbation, seed: u64) -> Self {
        Self { after_navigation: cfg.after_navigation, noise: OuNoise::new(cfg.sigma, cfg.tau_s, seed ^ 0xDA27) }
    }

    /// The command to execute for the expert's `a_quad`, advancing the noise by `dt`.
    pub fn perturb(&mut self, a_quad: [f32; 5], dt: f32, navigating: bool) -> [f32; 5] {
        let state = self.noise.advance(dt);
        let scale = if navigating { 1.0 } else { self.after_navigation };
        let mut out = a_quad;
        for (o, s) in out.iter_mut().zip(&state) {
            *o += scale * s;
        }
        out
    }
}

/// The arm's noise process of one episode.
pub struct ArmPerturber {
    noise: OuNoise,
}

impl ArmPerturber {
    pub fn new(cfg: ArmPerturbation, seed: u64) -> Self {
        Self { noise: OuNoise::new(cfg.sigma, cfg.tau_s, seed ^ 0xA2D7) }
    }

    /// The target position to execute for the expert's `position`, advancing the noise by `dt`.
    pub fn perturb(&mut self, position: [f32; 3], dt: f32) -> [f32; 3] {
        let state = self.noise.advance(dt);
        std::array::from_fn(|i| position[i] + state[i])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_has_the_configured_spread_and_is_reproducible() {
        let cfg = BasePerturbation::default();
        let run = |seed| {
            let mut p = Perturber::new(cfg, seed);
            (0..20_000).map(|_| p.perturb([0.0; 5], 0.02, true)).collect::<Vec<_>>()
        };
        let a = run(1);
        assert_eq!(a, run(1));
        assert_ne!(a, run(2));
        for i in 0..3 {
            let var = a.iter().map(|q| q[i] * q[i]).sum::<f32>() / a.len() as f32;
            let sd = var.sqrt();
            assert!((sd / cfg.sigma[i] - 1.0).abs() < 0.25, "axis {i}: sd {sd} vs {}", cfg.sigma[i]);
        }
        // Pitch and height are never perturbed.
        assert!(a.iter().all(|q| q[3] == 0.0 && q[4] == 0.0));
    }

    #[test]
    fn arm_noise_has_the_configured_spread_is_correlated_and_reproducible() {
        let cfg = ArmPerturbation::default();
        let run = |seed| {
            let mut p = ArmPerturber::new(cfg, seed);
            (0..20_000).map(|_| p.perturb([0.5, 0.0, 0.2], 0.1)).collect::<Vec<_>>()
        };
        let a = run(3);
        assert_eq!(a, run(3));
        assert_ne!(a, run(4));
        let centre = [0.5, 0.0, 0.2];
        for i in 0..3 {
            let d: Vec<f32> = a.iter().map(|p| p[i] - centre[i]).collect();
            let sd = (d.iter().map(|x| x * x).sum::<f32>() / d.len() as f32).sqrt();
            assert!((sd / cfg.sigma[i] - 1.0).abs() < 0.25, "axis {i}: sd {sd} vs {}", cfg.sigma[i]);
            // One 0.1 s step apart the noise is correlated by exp(-0.1 / 0.5) = 0.82, not white.
            let lag1 = d.windows(2).map(|w| w[0] * w[1]).sum::<f32>() / (d.len() - 1) as f32 / (sd * sd);
            assert!((lag1 - 0.82).abs() < 0.1, "axis {i}: lag-1 correlation {lag1}");
        }
    }
}
