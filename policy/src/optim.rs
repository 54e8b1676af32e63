//! AdamW with decoupled weight decay whose state can be saved and restored (candle_nn's keeps its moments
//! private, so a resumed run could not continue exactly where it stopped).

use std::collections::HashMap;

use candle_core::{self as candle, backprop::GradStore, Tensor, Var};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamWParams {
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub weight_decay: f64,
}

impl Default for AdamWParams {
    // Chi et al.'s diffusion-policy settings.
    fn default() -> Self {
        Self { beta1: 0.95, beta2: 0.999, eps: 1e-8, weight_decay: 1e-6 }
    }
}

/// AdamW over named variables.
pub struct AdamW {
    vars: Vec<(String, Var)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    step: usize,
    params: AdamWParams,
}

impl AdamW {
    /// `vars` by name (sorted here so the state files line up run to run).
    pub fn new(mut vars: Vec<(String, Var)>, params: AdamWParams) -> candle::Result<Self> {
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let m = vars.iter().map(|(_, v)| v.zeros_like()).collect::<candle::Result<Vec<_>>>()?;
        let v = vars.iter().map(|(_, v)| v.zeros_like()).collect::<candle::Result<Vec<_>>>()?;
        Ok(Self { vars, m, v, step: 0, params })
    }

    pub fn step_count(&self) -> usize {
        self.step
    }

    /// One update with learning rate `lr` from the gradients of `grads` (variables without one are left alone).
    pub fn step(&mut self, grads: &GradStore, lr: f64) -> candle::Result<()> {
        self.step += 1;
        let p = self.params;
        let t = self.step as i32;
        let bc1 = 1.0 - p.beta1.powi(t);
        let bc2 = 1.0 - p.beta2.powi(t);
        for (i, (_, var)) in self.vars.iter().enumerate() {
            let Some(g) = grads.get(var.as_tensor()) else { continue };
            let m = ((&self.m[i] * p.beta1)? + (g * (1.0 - p.beta1))?)?;
            let v = ((&self.v[i] * p.beta2)? + (g.sqr()? * (1.0 - p.beta2))?)?;
            let update = ((&m / bc1)? / ((&v / bc2)?.sqrt()? + p.eps)?)?;
            let decayed = (var.as_tensor() * (1.0 - lr * p.weight_decay))?;
            var.set(&(decayed - (update * lr)?)?)?;
            self.m[i] = m;
            self.v[i] = v;
        }
        Ok(())
    }

    /// Moments by `m.<name>` / `v.<name>`, for saving.
    pub fn state(&self) -> HashMap<String, Tensor> {
        let mut out = HashMap::new();
        for (i, (name, _)) in self.vars.iter().enumerate() {
            out.insert(format!("m.{name}"), self.m[i].clone());
            out.insert(format!("v.{name}"), self.v[i].clone());
        }
        out
    }

    /// Restore moments saved by [`Self::state`] after `step` updates; every variable must be present.
    pub fn restore(&mut self, state: &HashMap<String, Tensor>, step: usize) -> anyhow::Result<()> {
        for (i, (name, var)) in self.vars.iter().enumerate() {
            for (slot, prefix) in [(&mut self.m[i], "m"), (&mut self.v[i], "v")] {
                let key = format!("{prefix}.{name}");
                let t = state.get(&key).ok_or_else(|| anyhow::anyhow!("optimizer state lacks `{key}`"))?;
                anyhow::ensure!(t.dims() == var.dims(), "optimizer state `{key}` has shape {:?}", t.dims());
                *slot = t.clone();
            }
        }
        self.step = step;
        Ok(())
    }
}

/// Learning rate at `step`: linear warm-up then cosine decay to zero at `total` (Chi et al.'s schedule).
pub fn cosine_lr(base: f64, step: usize, warmup: usize, total: usize) -> f64 {
    if step < warmup {
        return base * (step + 1) as f64 / warmup as f64;
    }
    let span = total.saturating_sub(warmup).max(1) as f64;
    let progress = ((step - warmup) as f64 / span).min(1.0);
    base * 0.5 * (1.0 + (std::f64::consts::PI * progress).cos())
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn adamw_minimises_a_quadratic_and_resumes_exactly() -> anyhow::Result<()> {
        let dev = Device::Cpu;
        let target = Tensor::new(&[1.5f32, -2.0, 0.25], &dev)?;
        let run = |steps: usize, split: Option<usize>| -> anyhow::Result<Vec<f32>> {
            let x = Var::new(&[0f32, 0., 0.], &dev)?;
            let mut opt = AdamW::new(vec![("x".into(), x.clone())], AdamWParams::default())?;
            for s in 0..steps {
                if split == Some(s) {
                    // Save, rebuild, restore: the continuation must be identical.
                    let state = opt.state();
                    let step = opt.step_count();
                    opt = AdamW::new(vec![("x".into(), x.clone())], AdamWParams::default())?;
                    opt.restore(&state, step)?;
                }
                let loss = (x.as_tensor() - &target)?.sqr()?.sum_all()?;
                opt.step(&loss.backward()?, cosine_lr(0.1, s, 10, steps))?;
            }
            Ok(x.as_tensor().to_vec1()?)
        };
        let straight = run(300, None)?;
        let resumed = run(300, Some(137))?;
        assert_eq!(straight, resumed);
        for (a, b) in straight.iter().zip([1.5f32, -2.0, 0.25]) {
            assert!((a - b).abs() < 1e-2, "{a} vs {b}");
        }
        Ok(())
    }

    #[test]
    fn cosine_schedule_warms_up_and_decays() {
        assert!((cosine_lr(1.0, 0, 10, 100) - 0.1).abs() < 1e-12);
        assert!((cosine_lr(1.0, 9, 10, 100) - 1.0).abs() < 1e-12);
        assert!((cosine_lr(1.0, 55, 10, 100) - 0.5).abs() < 1e-9);
        assert!(cosine_lr(1.0, 100, 10, 100).abs() < 1e-12);
    }
}
