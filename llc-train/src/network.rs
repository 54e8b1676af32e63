//! PPO's networks in candle: the actor (the same layers, names and ELU activations as
//! [`falcon_llc::Actor`], so its variables are the deployable checkpoint), a state-independent log standard
//! deviation per joint, and a critic over the actor's observation plus privileged values.

use candle_core::{DType, Device, Tensor, Var, D};
use candle_nn::{Linear, Module, VarBuilder, VarMap};
use falcon_common::msg::LEG_JOINTS;
use falcon_llc::actor::{NORM_EPS, OBS_CLIP};
use falcon_llc::ActorSpec;

use crate::normalizer::RunningNorm;

pub struct ActorCritic {
    /// `layers.{i}.weight` / `.bias` (the actor) and `log_std`.
    pub actor_vars: VarMap,
    /// `critic.{i}.weight` / `.bias`.
    pub critic_vars: VarMap,
    actor: Vec<Linear>,
    critic: Vec<Linear>,
    pub log_std: Tensor,
    pub spec: ActorSpec,
}

fn mlp(vb: VarBuilder, prefix: &str, dims: &[(usize, usize)]) -> candle_core::Result<Vec<Linear>> {
    dims.iter()
        .enumerate()
        .map(|(i, &(input, output))| candle_nn::linear(input, output, vb.pp(format!("{prefix}.{i}"))))
        .collect()
}

fn forward(layers: &[Linear], x: &Tensor) -> candle_core::Result<Tensor> {
    let mut x = x.clone();
    let last = layers.len() - 1;
    for (i, layer) in layers.iter().enumerate() {
        x = layer.forward(&x)?;
        if i < last {
            x = x.elu(1.0)?;
        }
    }
    Ok(x)
}

impl ActorCritic {
    pub fn new(spec: &ActorSpec, critic_dim: usize, init_std: f32) -> anyhow::Result<Self> {
        let device = Device::Cpu;
        let actor_vars = VarMap::new();
        let critic_vars = VarMap::new();
        let avb = VarBuilder::from_varmap(&actor_vars, DType::F32, &device);
        let cvb = VarBuilder::from_varmap(&critic_vars, DType::F32, &device);
        let actor = mlp(avb.clone(), "layers", &spec.layer_dims())?;
        let mut critic_dims = Vec::new();
        let mut input = critic_dim;
        for &h in &spec.hidden {
            critic_dims.push((input, h));
            input = h;
        }
        critic_dims.push((input, 1));
        let critic = mlp(cvb, "critic", &critic_dims)?;
        let log_std = avb.get_with_hints(LEG_JOINTS, "log_std", candle_nn::Init::Const(init_std.ln() as f64))?;
        // A small last layer: the first policy acts near the standing pose rather than flailing.
        let last = format!("layers.{}.weight", spec.layer_dims().len() - 1);
        if let Some(w) = actor_vars.data().lock().map_err(|_| anyhow::anyhow!("varmap poisoned"))?.get(&last) {
            w.set(&(w.as_tensor() * 0.01)?)?;
        }
        Ok(Self { actor_vars, critic_vars, actor, critic, log_std, spec: spec.clone() })
    }

    /// Mean actions for normalised observations `[n, obs_dim]`.
    pub fn mean(&self, obs: &Tensor) -> candle_core::Result<Tensor> {
        forward(&self.actor, obs)
    }

    /// Values for normalised critic observations `[n, critic_dim]` -> `[n]`.
    pub fn value(&self, obs: &Tensor) -> candle_core::Result<Tensor> {
        forward(&self.critic, obs)?.squeeze(D::Minus1)
    }

    /// Log-density of `actions` under N(mean, exp(log_std)^2) per row -> `[n]`.
    pub fn log_prob(&self, mean: &Tensor, actions: &Tensor) -> candle_core::Result<Tensor> {
        let std = self.log_std.exp()?;
        let z = actions.sub(mean)?.broadcast_div(&std)?;
        let per = (z.sqr()? * -0.5)?.broadcast_sub(&self.log_std)?;
        let half_log_2pi = 0.5 * (2.0 * std::f64::consts::PI).ln();
        per.sum(D::Minus1)? - half_log_2pi * LEG_JOINTS as f64
    }

    /// Entropy of the action distribution (the same for every state).
    pub fn entropy(&self) -> candle_core::Result<Tensor> {
        let c = 0.5 * (2.0 * std::f64::consts::PI * std::f64::consts::E).ln();
        self.log_std.sum_all()? + c * LEG_JOINTS as f64
    }

    pub fn all_vars(&self) -> Vec<Var> {
        let mut v = self.actor_vars.all_vars();
        v.extend(self.critic_vars.all_vars());
        v
    }

    /// The deployable actor's variables: its layers and `obs_norm` from `norm` (for `ActorCheckpoint::save`).
    pub fn checkpoint_vars(&self, norm: &RunningNorm) -> anyhow::Result<VarMap> {
        let out = VarMap::new();
        {
            let src = self.actor_vars.data().lock().map_err(|_| anyhow::anyhow!("varmap poisoned"))?;
            let mut dst = out.data().lock().map_err(|_| anyhow::anyhow!("varmap poisoned"))?;
            for (name, var) in src.iter().filter(|(n, _)| n.starts_with("layers.")) {
                dst.insert(name.clone(), Var::from_tensor(&var.as_tensor().copy()?)?);
            }
            let d = norm.dim();
            dst.insert("obs_norm.mean".into(), Var::from_tensor(&Tensor::from_vec(norm.mean_f32(), d, &Device::Cpu)?)?);
            dst.insert("obs_norm.var".into(), Var::from_tensor(&Tensor::from_vec(norm.var_f32(), d, &Device::Cpu)?)?);
        }
        Ok(out)
    }
}

/// `clamp((x - mean) / sqrt(var + eps), +-OBS_CLIP)` over rows, as [`falcon_llc::Actor`] normalises.
pub fn normalize(rows: &[f32], norm: &RunningNorm) -> anyhow::Result<Tensor> {
    let d = norm.dim();
    anyhow::ensure!(rows.len().is_multiple_of(d), "rows of {d}");
    let out: Vec<f32> = rows
        .chunks(d)
        .flat_map(|row| {
            row.iter().enumerate().map(|(i, &x)| {
                let z = (x as f64 - norm.mean[i]) / (norm.var[i] + NORM_EPS).sqrt();
                (z as f32).clamp(-OBS_CLIP, OBS_CLIP)
            })
        })
        .collect();
    Ok(Tensor::from_vec(out, (rows.len() / d, d), &Device::Cpu)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_prob_and_entropy_match_the_gaussian_formulas() {
        let spec = ActorSpec { last_action: true, hidden: vec![8] };
        let net = ActorCritic::new(&spec, spec.obs_dim() + 3, 0.5).unwrap();
        let mean = Tensor::zeros((1, LEG_JOINTS), DType::F32, &Device::Cpu).unwrap();
        let a = Tensor::full(0.5f32, (1, LEG_JOINTS), &Device::Cpu).unwrap();
        let lp: Vec<f32> = net.log_prob(&mean, &a).unwrap().to_vec1().unwrap();
        // Each joint: -0.5 (0.5 / 0.5)^2 - ln 0.5 - 0.5 ln 2 pi.
        let per = -0.5 - 0.5f32.ln() - 0.5 * (2.0 * std::f32::consts::PI).ln();
        assert!((lp[0] - 12.0 * per).abs() < 1e-4, "{} vs {}", lp[0], 12.0 * per);
        let h: f32 = net.entropy().unwrap().to_scalar().unwrap();
        let per_h = 0.5f32.ln() + 0.5 * (2.0 * std::f32::consts::PI * std::f32::consts::E).ln();
        assert!((h - 12.0 * per_h).abs() < 1e-4);
    }
}
