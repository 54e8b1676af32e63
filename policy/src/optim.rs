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
            let fused = falcon_kernels::use_fused(var.as_tensor()) && falcon_kernels::use_fused(g);
            let update = if fused { fused_update } else { composed_update };
            let (param, m, v) = update(var.as_tensor(), g, &self.m[i], &self.v[i], p, lr, bc1, bc2)?;
            var.set(&param)?;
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

type Moments = (Tensor, Tensor, Tensor);

/// The AdamW update of one variable from candle ops: `(param, m, v)` after the step.
#[allow(clippy::too_many_arguments)]
fn composed_update(
    param: &Tensor,
    g: &Tensor,
    m: &Tensor,
    v: &Tensor,
    p: AdamWParams,
    lr: f64,
    bc1: f64,
    bc2: f64,
) -> candle::Result<Moments> {
    let m = ((m * p.beta1)? + (g * (1.0 - p.beta1))?)?;
    let v = ((v * p.beta2)? + (g.sqr()? * (1.0 - p.beta2))?)?;
    let update = ((&m / bc1)? / ((&v / bc2)?.sqrt()? + p.eps)?)?;
    let decayed = (param * (1.0 - lr * p.weight_decay))?;
    Ok(((decayed - (update * lr)?)?, m, v))
}

/// The AdamW update of one f32 CPU variable in a single pass (the composed version is about a dozen
/// element-wise passes and allocations per variable): `(param, m, v)` after the step.
#[allow(clippy::too_many_arguments)]
fn fused_update(
    param: &Tensor,
    grad: &Tensor,
    m: &Tensor,
    v: &Tensor,
    p: AdamWParams,
    lr: f64,
    bc1: f64,
    bc2: f64,
) -> candle::Result<Moments> {
    let flat = |t: &Tensor| t.flatten_all()?.to_vec1::<f32>();
    let (mut x, g, mut m1, mut v1) = (flat(param)?, flat(grad)?, flat(m)?, flat(v)?);
    if g.len() != x.len() || m1.len() != x.len() || v1.len() != x.len() {
        candle::bail!("adamw: gradient or moments do not match the variable's {} values", x.len());
    }
    let (b1, b2, eps) = (p.beta1 as f32, p.beta2 as f32, p.eps as f32);
    let decay = (1.0 - lr * p.weight_decay) as f32;
    let (lr, bc1, bc2) = (lr as f32, bc1 as f32, bc2 as f32);
    for (((x, &g), m), v) in x.iter_mut().zip(&g).zip(&mut m1).zip(&mut v1) {
        *m = b1 * *m + (1.0 - b1) * g;
        *v = b2 * *v + (1.0 - b2) * g * g;
        *x = *x * decay - lr * (*m / bc1) / ((*v / bc2).sqrt() + eps);
    }
    let shape = param.shape();
    let dev = param.device();
    Ok((Tensor::from_vec(x, shape, dev)?, Tensor::from_vec(m1, shape, dev)?, Tensor::from_vec(v1, shape, dev)?))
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

    /// The one-pass update against the composed one, chained over a few steps with the same gradients.
    #[test]
    fn fused_update_matches_composed() -> anyhow::Result<()> {
        let dev = Device::Cpu;
        let p = AdamWParams { weight_decay: 0.1, ..Default::default() };
        let start = Tensor::new(&[0.3f32, -1.0, 2.0, 0.0, 5.0], &dev)?;
        let zeros = start.zeros_like()?;
        let (mut a, mut b) = ((start.clone(), zeros.clone(), zeros.clone()), (start.clone(), zeros.clone(), zeros));
        for s in 1..=20 {
            let (bc1, bc2) = (1.0 - p.beta1.powi(s), 1.0 - p.beta2.powi(s));
            let lr = cosine_lr(0.05, s as usize, 3, 20);
            let grad = (&a.0 * 1.5)?; // d/dx of 0.75 x^2, taken at the fused trajectory for both
            a = fused_update(&a.0, &grad, &a.1, &a.2, p, lr, bc1, bc2)?;
            b = composed_update(&b.0, &grad, &b.1, &b.2, p, lr, bc1, bc2)?;
        }
        let (fused, composed) = (a.0.to_vec1::<f32>()?, b.0.to_vec1::<f32>()?);
        assert_ne!(fused, start.to_vec1::<f32>()?, "the variable moved");
        for (x, y) in fused.iter().zip(&composed) {
            assert!((x - y).abs() <= 1e-5 * (1.0 + y.abs()), "fused {x} vs composed {y}");
        }
        Ok(())
    }

    /// `AdamW::step` itself in each kernel mode (the caller's choice, not a process-wide one) moves the same
    /// variable the same way.
    #[test]
    fn step_agrees_in_both_kernel_modes() -> anyhow::Result<()> {
        use falcon_kernels::{with_mode, Mode};
        let dev = Device::Cpu;
        let target = Tensor::new(&[1.5f32, -2.0, 0.25, 4.0], &dev)?;
        let run = |mode: Mode| -> anyhow::Result<Vec<f32>> {
            with_mode(mode, || {
                let x = Var::new(&[0.5f32, 0., -1., 3.], &dev)?;
                let p = AdamWParams { weight_decay: 0.1, ..Default::default() };
                let mut opt = AdamW::new(vec![("x".into(), x.clone())], p)?;
                for s in 0..30 {
                    let loss = (x.as_tensor() - &target)?.sqr()?.sum_all()?;
                    opt.step(&loss.backward()?, cosine_lr(0.05, s, 5, 30))?;
                }
                Ok(x.as_tensor().to_vec1()?)
            })
        };
        let (composed, fused) = (run(Mode::Composed)?, run(Mode::Fused)?);
        assert_ne!(fused, vec![0.5f32, 0., -1., 3.], "the variable moved");
        for (x, y) in fused.iter().zip(&composed) {
            assert!((x - y).abs() <= 1e-5 * (1.0 + y.abs()), "fused {x} vs composed {y}");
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
