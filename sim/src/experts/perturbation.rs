//! Perturbed execution for demonstrations with recoveries (DART, Laskey et al. 2017): the robot executes the
//! expert's base command plus temporally correlated noise, while the recording keeps the expert's own command
//! as the label. A policy trained on such data has seen — and learned to correct — the off-nominal poses its
//! own small errors lead to; clean demonstrations only ever show the nominal path.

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

/// The noise process of one episode.
pub struct Perturber {
    cfg: BasePerturbation,
    rng: StdRng,
    state: [f32; 3],
}

impl Perturber {
    pub fn new(cfg: BasePerturbation, seed: u64) -> Self {
        Self { cfg, rng: StdRng::seed_from_u64(seed ^ 0xDA27), state: [0.0; 3] }
    }

    /// The command to execute for the expert's `a_quad`, advancing the noise by `dt`.
    pub fn perturb(&mut self, a_quad: [f32; 5], dt: f32, navigating: bool) -> [f32; 5] {
        let a = (-dt / self.cfg.tau_s.max(1e-3)).exp();
        let b = (1.0 - a * a).sqrt();
        for (i, s) in self.state.iter_mut().enumerate() {
            // Exact OU step with unit-variance Gaussian increments (Box-Muller).
            let u1: f32 = 1.0 - self.rng.random::<f32>();
            let u2: f32 = self.rng.random::<f32>();
            let n = (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos();
            *s = a * *s + b * self.cfg.sigma[i] * n;
        }
        let scale = if navigating { 1.0 } else { self.cfg.after_navigation };
        let mut out = a_quad;
        for (o, s) in out.iter_mut().zip(&self.state) {
            *o += scale * s;
        }
        out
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
}
