//! Exponential moving average of a `VarMap`'s variables (diffusers' / Chi et al.'s `EMAModel` warm-up).

use std::collections::HashMap;

use candle_core::{self as candle, DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};

use super::config::EmaConfig;

/// Shadow copies of every variable, updated with `shadow = d * shadow + (1 - d) * param`.
#[derive(Debug, Clone)]
pub struct Ema {
    shadow: Vec<(String, Tensor)>,
    cfg: EmaConfig,
    optimization_step: usize,
}

impl Ema {
    /// Copy the current variables of `varmap`.
    pub fn new(varmap: &VarMap, cfg: EmaConfig) -> candle::Result<Self> {
        let mut shadow: Vec<(String, Tensor)> = lock(varmap)?
            .iter()
            .map(|(k, v)| Ok((k.clone(), v.as_tensor().detach().copy()?)))
            .collect::<candle::Result<_>>()?;
        shadow.sort_by(|a, b| a.0.cmp(&b.0));
        Ok(Self { shadow, cfg, optimization_step: 0 })
    }

    /// Decay the next [`Self::update`] uses. `0` for the first `update_after_step + 1` updates (plain copy),
    /// then `1 - (1 + step / inv_gamma)^-power` clamped to `[min_decay, max_decay]`; `power == 0` means a
    /// fixed `max_decay` after the copy phase.
    pub fn decay(&self) -> f64 {
        let step = self.optimization_step as i64 - self.cfg.update_after_step as i64 - 1;
        if step <= 0 {
            return 0.0;
        }
        if self.cfg.power == 0.0 {
            return self.cfg.max_decay;
        }
        let v = 1.0 - (1.0 + step as f64 / self.cfg.inv_gamma).powf(-self.cfg.power);
        v.min(self.cfg.max_decay).max(self.cfg.min_decay)
    }

    /// Fold the current parameters into the average (call after each optimiser step); returns the decay used.
    pub fn update(&mut self, varmap: &VarMap) -> candle::Result<f64> {
        let d = self.decay();
        let vars = lock(varmap)?;
        for (name, shadow) in self.shadow.iter_mut() {
            let Some(v) = vars.get(name) else { candle::bail!("EMA: variable `{name}` vanished from the VarMap") };
            let p = v.as_tensor().detach();
            *shadow = if d == 0.0 { p.copy()? } else { ((&*shadow * d)? + (p * (1.0 - d))?)? };
        }
        self.optimization_step += 1;
        Ok(d)
    }

    pub fn optimization_step(&self) -> usize {
        self.optimization_step
    }

    /// Continue from saved averages after `optimization_step` updates (a resumed training run).
    pub fn restore(&mut self, tensors: &HashMap<String, Tensor>, optimization_step: usize) -> anyhow::Result<()> {
        for (name, shadow) in self.shadow.iter_mut() {
            let t = tensors.get(name).ok_or_else(|| anyhow::anyhow!("EMA state lacks `{name}`"))?;
            anyhow::ensure!(t.dims() == shadow.dims(), "EMA state `{name}` has shape {:?}", t.dims());
            *shadow = t.clone();
        }
        self.optimization_step = optimization_step;
        Ok(())
    }

    /// The averaged weights by variable name.
    pub fn tensors(&self) -> HashMap<String, Tensor> {
        self.shadow.iter().cloned().collect()
    }

    /// A `VarBuilder` over the averaged weights, to build an inference model (`DiffusionPolicy::new`).
    pub fn var_builder(&self, dtype: DType, device: &Device) -> VarBuilder<'static> {
        VarBuilder::from_tensors(self.tensors(), dtype, device)
    }

    /// Overwrite the variables of `varmap` with the averaged weights.
    pub fn copy_to(&self, varmap: &VarMap) -> candle::Result<()> {
        let vars = lock(varmap)?;
        for (name, t) in &self.shadow {
            match vars.get(name) {
                Some(v) => v.set(t)?,
                None => candle::bail!("EMA: variable `{name}` missing from the target VarMap"),
            }
        }
        Ok(())
    }

    /// Save the averaged weights as safetensors.
    pub fn save(&self, path: impl AsRef<std::path::Path>) -> candle::Result<()> {
        candle::safetensors::save(&self.tensors(), path)
    }
}

fn lock(varmap: &VarMap) -> candle::Result<std::sync::MutexGuard<'_, HashMap<String, candle::Var>>> {
    varmap.data().lock().map_err(|_| candle::Error::Msg("VarMap lock poisoned".into()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_nn::Init;

    #[test]
    fn ema_warmup_and_average() -> candle::Result<()> {
        let dev = Device::Cpu;
        let vm = VarMap::new();
        vm.get(3, "w", Init::Const(1.0), DType::F32, &dev)?;
        let w = vm.data().lock().unwrap()["w"].clone();
        let cfg = EmaConfig { max_decay: 0.5, ..Default::default() };
        let mut ema = Ema::new(&vm, cfg.clone())?;
        // Warm-up: first update copies.
        w.set(&Tensor::new(&[3f32, 3., 3.], &dev)?)?;
        assert_eq!(ema.update(&vm)?, 0.0);
        assert_eq!(ema.tensors()["w"].to_vec1::<f32>()?, vec![3., 3., 3.]);
        assert_eq!(ema.update(&vm)?, 0.0); // step 1 - 0 - 1 = 0: still a copy
                                           // step 2 -> 1: 1 - 2^-0.75 = 0.405.
        let d = ema.decay();
        assert!((d - (1.0 - 2f64.powf(-0.75))).abs() < 1e-12);
        w.set(&Tensor::new(&[1f32, 1., 1.], &dev)?)?;
        ema.update(&vm)?;
        let want = 3.0 * d + (1.0 - d);
        let got = ema.tensors()["w"].to_vec1::<f32>()?;
        assert!(got.iter().all(|&g| (g as f64 - want).abs() < 1e-6));
        // Later decays are capped by max_decay.
        for _ in 0..20 {
            ema.update(&vm)?;
        }
        assert_eq!(ema.decay(), 0.5);
        ema.copy_to(&vm)?;
        let fixed = Ema { cfg: EmaConfig { power: 0.0, max_decay: 0.9, ..cfg }, ..ema.clone() };
        assert_eq!(fixed.decay(), 0.9);
        Ok(())
    }
}
