//! DDPM noise schedule (diffusers' `squaredcos_cap_v2`), forward noising and the deterministic DDIM step.

use candle_core::{self as candle, Tensor};

/// Squared-cosine betas: `beta_i = min(1 - abar((i+1)/N) / abar(i/N), 0.999)`,
/// `abar(t) = cos((t + 0.008) / 1.008 * pi / 2)^2`.
pub fn squaredcos_cap_v2_betas(num_train_timesteps: usize) -> Vec<f64> {
    let abar = |t: f64| ((t + 0.008) / 1.008 * std::f64::consts::FRAC_PI_2).cos().powi(2);
    let n = num_train_timesteps as f64;
    (0..num_train_timesteps).map(|i| (1.0 - abar((i + 1) as f64 / n) / abar(i as f64 / n)).min(0.999)).collect()
}

/// Training schedule plus the DDIM inference timesteps (`leading` spacing, `set_alpha_to_one`, eta = 0).
#[derive(Debug, Clone)]
pub struct DdpmScheduler {
    pub betas: Vec<f64>,
    pub alphas_cumprod: Vec<f64>,
    pub num_train_timesteps: usize,
    num_inference_steps: usize,
    clip_sample: Option<f64>,
}

impl DdpmScheduler {
    /// `clip_sample`: clamp the predicted clean sample to `[-r, r]` in [`Self::ddim_step`].
    pub fn new(num_train_timesteps: usize, num_inference_steps: usize, clip_sample: Option<f64>) -> Self {
        let betas = squaredcos_cap_v2_betas(num_train_timesteps);
        let mut acc = 1.0;
        let alphas_cumprod = betas
            .iter()
            .map(|b| {
                acc *= 1.0 - b;
                acc
            })
            .collect();
        let mut s = Self { betas, alphas_cumprod, num_train_timesteps, num_inference_steps: 1, clip_sample };
        s.set_inference_steps(num_inference_steps);
        s
    }

    pub fn set_inference_steps(&mut self, n: usize) {
        self.num_inference_steps = n.clamp(1, self.num_train_timesteps);
    }

    pub fn num_inference_steps(&self) -> usize {
        self.num_inference_steps
    }

    fn step_ratio(&self) -> usize {
        self.num_train_timesteps / self.num_inference_steps
    }

    /// Descending DDIM timesteps, e.g. `[90, 80, ..., 0]` for 100 training and 10 inference steps.
    pub fn timesteps(&self) -> Vec<usize> {
        let r = self.step_ratio();
        (0..self.num_inference_steps).rev().map(|i| i * r).collect()
    }

    /// `x_t = sqrt(abar_t) x_0 + sqrt(1 - abar_t) eps` with one timestep per batch row (`x0 [B, ...]`).
    pub fn add_noise(&self, x0: &Tensor, noise: &Tensor, timesteps: &[usize]) -> candle::Result<Tensor> {
        let (a, s) = self.coefficients(x0, timesteps)?;
        x0.broadcast_mul(&a)? + noise.broadcast_mul(&s)?
    }

    /// `[B, 1, ..]` tensors of `sqrt(abar_t)` and `sqrt(1 - abar_t)`.
    fn coefficients(&self, x: &Tensor, timesteps: &[usize]) -> candle::Result<(Tensor, Tensor)> {
        let b = x.dim(0)?;
        if timesteps.len() != b {
            candle::bail!("{} timesteps for a batch of {b}", timesteps.len());
        }
        if let Some(&t) = timesteps.iter().find(|&&t| t >= self.num_train_timesteps) {
            candle::bail!("timestep {t} out of range 0..{}", self.num_train_timesteps);
        }
        let mut shape = vec![1usize; x.rank()];
        shape[0] = b;
        let sa: Vec<f32> = timesteps.iter().map(|&t| self.alphas_cumprod[t].sqrt() as f32).collect();
        let sb: Vec<f32> = timesteps.iter().map(|&t| (1.0 - self.alphas_cumprod[t]).sqrt() as f32).collect();
        let dev = x.device();
        Ok((
            Tensor::from_vec(sa, shape.as_slice(), dev)?.to_dtype(x.dtype())?,
            Tensor::from_vec(sb, shape.as_slice(), dev)?.to_dtype(x.dtype())?,
        ))
    }

    /// One deterministic DDIM step (eta = 0) from `t` to `t - step_ratio` given the predicted noise.
    pub fn ddim_step(&self, eps: &Tensor, t: usize, sample: &Tensor) -> candle::Result<Tensor> {
        if t >= self.num_train_timesteps {
            candle::bail!("timestep {t} out of range 0..{}", self.num_train_timesteps);
        }
        let a_t = self.alphas_cumprod[t];
        let a_prev = t.checked_sub(self.step_ratio()).map(|p| self.alphas_cumprod[p]).unwrap_or(1.0);
        let x0 = ((sample - (eps * (1.0 - a_t).sqrt())?)? / a_t.sqrt())?;
        let x0 = match self.clip_sample {
            Some(r) => x0.clamp(-r, r)?,
            None => x0,
        };
        (x0 * a_prev.sqrt())? + (eps * (1.0 - a_prev).sqrt())?
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn squaredcos_schedule_matches_hand_values() {
        let s = DdpmScheduler::new(100, 10, None);
        let abar = |t: f64| ((t + 0.008) / 1.008 * std::f64::consts::FRAC_PI_2).cos().powi(2);
        // beta_0 = 1 - abar(0.01) / abar(0): about 6.31e-4 for N = 100.
        let b0 = 1.0 - abar(0.01) / abar(0.0);
        assert!((s.betas[0] - b0).abs() < 1e-12);
        assert!((s.betas[0] - 6.3128e-4).abs() < 1e-7, "beta_0 = {}", s.betas[0]);
        assert!((s.betas[98] - 0.749939).abs() < 1e-6, "beta_98 = {}", s.betas[98]);
        // The last beta hits the 0.999 cap (abar(1) is ~0).
        assert_eq!(s.betas[99], 0.999);
        assert!((s.alphas_cumprod[0] - (1.0 - b0)).abs() < 1e-12);
        assert!((s.alphas_cumprod[99] - 2.42857e-7).abs() < 1e-11, "abar_99 = {}", s.alphas_cumprod[99]);
        assert!(s.alphas_cumprod.windows(2).all(|w| w[1] < w[0]), "alphas_cumprod must decrease");
        assert!(s.betas.iter().all(|&b| b > 0.0 && b <= 0.999));
        // Telescoping product: abar_t (cumulative) = abar((t+1)/N) / abar(0) as long as no cap applied.
        for t in [0usize, 10, 50, 90] {
            let want = abar((t + 1) as f64 / 100.0) / abar(0.0);
            assert!((s.alphas_cumprod[t] - want).abs() < 1e-9, "t = {t}");
        }
        assert_eq!(s.timesteps(), vec![90, 80, 70, 60, 50, 40, 30, 20, 10, 0]);
        let mut s3 = s.clone();
        s3.set_inference_steps(3);
        assert_eq!(s3.timesteps(), vec![66, 33, 0]);
    }

    #[test]
    fn add_noise_then_exact_epsilon_recovers_sample() -> candle::Result<()> {
        let dev = Device::Cpu;
        let s = DdpmScheduler::new(100, 10, None);
        let x0 = Tensor::from_vec((0..24).map(|i| (i as f32 / 12.0) - 1.0).collect::<Vec<_>>(), (3, 4, 2), &dev)?;
        let eps = Tensor::from_vec((0..24).map(|i| ((i * 7) % 5) as f32 - 2.0).collect::<Vec<_>>(), (3, 4, 2), &dev)?;
        let ts = [0usize, 37, 99];
        let xt = s.add_noise(&x0, &eps, &ts)?;
        // Hand check of one element: row 1 (t = 37), first entry.
        let a = s.alphas_cumprod[37];
        let want = a.sqrt() * (8.0 / 12.0 - 1.0) + (1.0 - a).sqrt() * (((8 * 7) % 5) as f64 - 2.0);
        let got = xt.get(1)?.flatten_all()?.get(0)?.to_scalar::<f32>()? as f64;
        assert!((got - want).abs() < 1e-5);
        for (i, &t) in ts.iter().enumerate() {
            let a = s.alphas_cumprod[t];
            let rec = ((xt.get(i)? - (eps.get(i)? * (1.0 - a).sqrt())?)? / a.sqrt())?;
            let err = (rec - x0.get(i)?)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
            // abar_99 ~ 1e-6 amplifies f32 rounding by 1/sqrt(abar); the bound scales with it.
            assert!(err < 1e-5 / a.sqrt() as f32, "t = {t}: err {err}");
        }
        Ok(())
    }

    #[test]
    fn ddim_with_epsilon_oracle_recovers_x0() -> candle::Result<()> {
        let dev = Device::Cpu;
        for clip in [None, Some(1.0)] {
            let s = DdpmScheduler::new(100, 10, clip);
            let x0 = Tensor::from_vec((0..32).map(|i| ((i as f32) * 0.37).sin()).collect::<Vec<_>>(), (2, 8, 2), &dev)?;
            let mut x =
                Tensor::from_vec((0..32).map(|i| ((i as f32) * 1.3).cos() * 1.5).collect::<Vec<_>>(), (2, 8, 2), &dev)?;
            for t in s.timesteps() {
                let a = s.alphas_cumprod[t];
                let eps = ((&x - (&x0 * a.sqrt())?)? / (1.0 - a).sqrt())?;
                x = s.ddim_step(&eps, t, &x)?;
            }
            let err = (x - &x0)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
            assert!(err < 1e-4, "clip {clip:?}: err {err}");
        }
        Ok(())
    }
}
