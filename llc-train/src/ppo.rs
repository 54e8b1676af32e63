//! The PPO update (Schulman et al. 2017, with the rsl_rl conventions legged robots are trained with): the
//! clipped surrogate objective, a clipped value loss, an entropy bonus, advantage normalisation, minibatch
//! epochs, global gradient-norm clipping and a learning rate adapted to the measured KL divergence.

use candle_core::{Device, Tensor, Var};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use falcon_common::msg::LEG_JOINTS;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};

use crate::network::ActorCritic;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    pub gamma: f32,
    pub lambda: f32,
    pub clip: f32,
    pub value_coef: f32,
    pub entropy_coef: f32,
    pub epochs: usize,
    pub minibatches: usize,
    pub learning_rate: f64,
    /// How the learning rate moves: `adaptive` (rsl_rl's KL schedule) or `fixed`.
    pub schedule: LrSchedule,
    /// Target KL per minibatch under `adaptive`: the learning rate is divided by 1.5 above twice it and
    /// multiplied below half.
    pub desired_kl: f64,
    pub max_grad_norm: f32,
    pub init_std: f32,
}

/// The learning-rate schedule. Adaptive keeps each minibatch's KL near `desired_kl`; with this actor (Adam
/// moves every weight by about the learning rate, so the output moves with the fan-in) it settled at its
/// 1e-5 floor in the first runs, so `fixed` is there to train at a chosen rate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LrSchedule {
    Adaptive,
    Fixed,
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            gamma: 0.99,
            lambda: 0.95,
            clip: 0.2,
            value_coef: 1.0,
            entropy_coef: 0.01,
            epochs: 5,
            minibatches: 4,
            learning_rate: 1e-3,
            schedule: LrSchedule::Adaptive,
            desired_kl: 0.01,
            max_grad_norm: 1.0,
            init_std: 1.0,
        }
    }
}

impl PpoConfig {
    pub fn validate(&self) -> anyhow::Result<()> {
        anyhow::ensure!(
            (0.0..=1.0).contains(&self.gamma) && (0.0..=1.0).contains(&self.lambda),
            "`gamma` and `lambda` must be in [0, 1]"
        );
        anyhow::ensure!(self.clip > 0.0, "`clip` must be positive");
        anyhow::ensure!(self.epochs > 0 && self.minibatches > 0, "`epochs` and `minibatches` must be positive");
        anyhow::ensure!(
            self.learning_rate > 0.0 && self.init_std > 0.0,
            "`learning_rate` and `init_std` must be positive"
        );
        Ok(())
    }
}

/// One rollout, flattened over time and environments; observations already normalised.
pub struct Batch {
    pub obs: Vec<f32>,
    pub critic_obs: Vec<f32>,
    pub actions: Vec<f32>,
    pub old_log_prob: Vec<f32>,
    pub old_mean: Vec<f32>,
    /// The log standard deviation the actions were drawn with.
    pub old_log_std: Vec<f32>,
    pub old_values: Vec<f32>,
    pub advantages: Vec<f32>,
    pub returns: Vec<f32>,
    pub obs_dim: usize,
    pub critic_dim: usize,
}

impl Batch {
    pub fn len(&self) -> usize {
        self.returns.len()
    }

    pub fn is_empty(&self) -> bool {
        self.returns.is_empty()
    }
}

/// Means over the update.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct UpdateStats {
    pub surrogate: f32,
    pub value_loss: f32,
    pub entropy: f32,
    pub kl: f32,
    pub learning_rate: f64,
}

pub struct Ppo {
    pub config: PpoConfig,
    optimizer: AdamW,
    vars: Vec<Var>,
    pub learning_rate: f64,
}

fn rows(data: &[f32], idx: &[usize], dim: usize) -> anyhow::Result<Tensor> {
    let mut out = Vec::with_capacity(idx.len() * dim);
    for &i in idx {
        out.extend_from_slice(&data[i * dim..(i + 1) * dim]);
    }
    Ok(Tensor::from_vec(out, (idx.len(), dim), &Device::Cpu)?)
}

fn pick(data: &[f32], idx: &[usize]) -> anyhow::Result<Tensor> {
    Ok(Tensor::from_vec(idx.iter().map(|&i| data[i]).collect::<Vec<_>>(), idx.len(), &Device::Cpu)?)
}

impl Ppo {
    pub fn new(config: PpoConfig, net: &ActorCritic) -> anyhow::Result<Self> {
        config.validate()?;
        let vars = net.all_vars();
        let params = ParamsAdamW { lr: config.learning_rate, weight_decay: 0.0, ..Default::default() };
        let optimizer = AdamW::new(vars.clone(), params)?;
        let learning_rate = config.learning_rate;
        Ok(Self { config, optimizer, vars, learning_rate })
    }

    /// Sets the learning rate (a resumed run continues with the adapted one).
    pub fn set_learning_rate(&mut self, lr: f64) {
        self.learning_rate = lr;
        self.optimizer.set_learning_rate(lr);
    }

    /// Epochs of minibatch steps over `batch`.
    pub fn update(&mut self, net: &ActorCritic, batch: &Batch, rng: &mut StdRng) -> anyhow::Result<UpdateStats> {
        let n = batch.len();
        anyhow::ensure!(
            n >= self.config.minibatches,
            "a rollout of {n} samples for {} minibatches",
            self.config.minibatches
        );
        // Advantages normalised over the whole rollout.
        let mean = batch.advantages.iter().sum::<f32>() / n as f32;
        let std = (batch.advantages.iter().map(|a| (a - mean).powi(2)).sum::<f32>() / n as f32).sqrt() + 1e-8;
        let adv: Vec<f32> = batch.advantages.iter().map(|a| (a - mean) / std).collect();
        let mut stats = UpdateStats::default();
        let mut count = 0.0f32;
        let size = n / self.config.minibatches;
        let mut order: Vec<usize> = (0..n).collect();
        for _ in 0..self.config.epochs {
            order.shuffle(rng);
            for mb in order.chunks(size).filter(|c| c.len() == size) {
                let obs = rows(&batch.obs, mb, batch.obs_dim)?;
                let critic_obs = rows(&batch.critic_obs, mb, batch.critic_dim)?;
                let actions = rows(&batch.actions, mb, LEG_JOINTS)?;
                let old_mean = rows(&batch.old_mean, mb, LEG_JOINTS)?;
                let old_lp = pick(&batch.old_log_prob, mb)?;
                let old_v = pick(&batch.old_values, mb)?;
                let ret = pick(&batch.returns, mb)?;
                let a = pick(&adv, mb)?;

                let mean_t = net.mean(&obs)?;
                let lp = net.log_prob(&mean_t, &actions)?;
                let ratio = (lp - &old_lp)?.exp()?;
                let clip = self.config.clip as f64;
                let s1 = (&ratio * &a)?;
                let s2 = (ratio.clamp(1.0 - clip, 1.0 + clip)? * &a)?;
                let surrogate = s1.minimum(&s2)?.mean_all()?.neg()?;
                let v = net.value(&critic_obs)?;
                let v_clipped = (&old_v + (&v - &old_v)?.clamp(-clip, clip)?)?;
                let vl = (&v - &ret)?.sqr()?.maximum(&(v_clipped - &ret)?.sqr()?)?.mean_all()?;
                let entropy = net.entropy()?;
                let loss = ((&surrogate + (&vl * self.config.value_coef as f64)?)?
                    - (&entropy * self.config.entropy_coef as f64)?)?;

                // KL(old || new) of the diagonal Gaussians, per sample summed over the joints.
                let kl = {
                    let ln = net.log_std.detach();
                    let lo = Tensor::from_slice(&batch.old_log_std, LEG_JOINTS, &Device::Cpu)?;
                    let var_n = (&ln * 2.0)?.exp()?;
                    let var_o = (&lo * 2.0)?.exp()?;
                    let d2 = (old_mean - mean_t.detach())?.sqr()?;
                    let per = ((d2.broadcast_add(&var_o)?.broadcast_div(&(var_n * 2.0)?)? - 0.5)?
                        .broadcast_add(&(&ln - &lo)?))?;
                    per.sum(1)?.mean_all()?.to_scalar::<f32>()?
                };
                let mut grads = loss.backward()?;
                clip_grad_norm(&mut grads, &self.vars, self.config.max_grad_norm)?;
                self.optimizer.step(&grads)?;
                if self.config.schedule == LrSchedule::Adaptive {
                    if kl as f64 > 2.0 * self.config.desired_kl {
                        self.set_learning_rate((self.learning_rate / 1.5).max(1e-5));
                    } else if (kl as f64) < self.config.desired_kl / 2.0 && kl > 0.0 {
                        self.set_learning_rate((self.learning_rate * 1.5).min(1e-2));
                    }
                }
                stats.surrogate += surrogate.to_scalar::<f32>()?;
                stats.value_loss += vl.to_scalar::<f32>()?;
                stats.entropy += entropy.to_scalar::<f32>()?;
                stats.kl += kl;
                count += 1.0;
            }
        }
        let c = count.max(1.0);
        Ok(UpdateStats {
            surrogate: stats.surrogate / c,
            value_loss: stats.value_loss / c,
            entropy: stats.entropy / c,
            kl: stats.kl / c,
            learning_rate: self.learning_rate,
        })
    }
}

/// Scales all gradients down together so their global norm is at most `max_norm`.
fn clip_grad_norm(grads: &mut candle_core::backprop::GradStore, vars: &[Var], max_norm: f32) -> anyhow::Result<()> {
    let mut total = 0.0f32;
    for v in vars {
        if let Some(g) = grads.get(v.as_tensor()) {
            total += g.sqr()?.sum_all()?.to_scalar::<f32>()?;
        }
    }
    let norm = total.sqrt();
    if norm > max_norm && norm.is_finite() {
        let scale = (max_norm / (norm + 1e-6)) as f64;
        for v in vars {
            if let Some(g) = grads.get(v.as_tensor()) {
                let scaled = (g * scale)?;
                grads.insert(v.as_tensor(), scaled);
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use falcon_llc::ActorSpec;
    use rand::SeedableRng;

    /// Two actions from the same state, one with a positive advantage and one with a negative one: the update
    /// moves the mean towards the good one.
    #[test]
    fn an_update_moves_the_policy_towards_positive_advantages() {
        let spec = ActorSpec { last_action: true, hidden: vec![16] };
        let d = spec.obs_dim();
        let net = ActorCritic::new(&spec, d, 0.5).unwrap();
        let obs = vec![0.1f32; d];
        let mean_at = |obs: &[f32]| -> Vec<f32> {
            let x = Tensor::from_slice(obs, (1, d), &Device::Cpu).unwrap();
            net.mean(&x).unwrap().flatten_all().unwrap().to_vec1().unwrap()
        };
        let mean0 = mean_at(&obs);
        let good: Vec<f32> = mean0.iter().map(|m| m + 0.5).collect();
        let bad: Vec<f32> = mean0.iter().map(|m| m - 0.5).collect();
        let n = 64;
        let mut batch = Batch {
            obs: obs.repeat(n),
            critic_obs: obs.repeat(n),
            actions: Vec::new(),
            old_log_prob: Vec::new(),
            old_mean: mean0.repeat(n),
            old_log_std: net.log_std.to_vec1().unwrap(),
            old_values: vec![0.0; n],
            advantages: Vec::new(),
            returns: vec![0.0; n],
            obs_dim: d,
            critic_dim: d,
        };
        let mean_t = Tensor::from_slice(&mean0, (1, LEG_JOINTS), &Device::Cpu).unwrap();
        for i in 0..n {
            let a = if i % 2 == 0 { &good } else { &bad };
            batch.actions.extend_from_slice(a);
            let at = Tensor::from_slice(a, (1, LEG_JOINTS), &Device::Cpu).unwrap();
            batch.old_log_prob.push(net.log_prob(&mean_t, &at).unwrap().to_vec1::<f32>().unwrap()[0]);
            batch.advantages.push(if i % 2 == 0 { 1.0 } else { -1.0 });
        }
        let config = PpoConfig { learning_rate: 1e-3, entropy_coef: 0.0, ..Default::default() };
        let mut ppo = Ppo::new(config.clone(), &net).unwrap();
        let stats = ppo.update(&net, &batch, &mut StdRng::seed_from_u64(0)).unwrap();
        let mean1 = mean_at(&obs);
        let moved: f32 = mean1.iter().zip(&mean0).map(|(a, b)| a - b).sum::<f32>() / LEG_JOINTS as f32;
        assert!(moved > 0.01, "the mean moved {moved} towards the good action");
        assert!(stats.kl > 0.0 && stats.kl.is_finite(), "{stats:?}");
        assert_ne!(stats.learning_rate, 1e-3, "the adaptive schedule moved the rate by the KL");
        // The fixed schedule trains at the configured rate, whatever the KL.
        let fixed = PpoConfig { schedule: LrSchedule::Fixed, ..config };
        let stats = Ppo::new(fixed, &net).unwrap().update(&net, &batch, &mut StdRng::seed_from_u64(0)).unwrap();
        assert_eq!(stats.learning_rate, 1e-3, "{stats:?}");
    }

    #[test]
    fn gradient_clipping_bounds_the_global_norm() {
        let spec = ActorSpec { last_action: false, hidden: vec![4] };
        let net = ActorCritic::new(&spec, spec.obs_dim(), 1.0).unwrap();
        let vars = net.all_vars();
        let x = Tensor::full(100.0f32, (2, spec.obs_dim()), &Device::Cpu).unwrap();
        let loss = net.mean(&x).unwrap().sqr().unwrap().sum_all().unwrap();
        let mut grads = loss.backward().unwrap();
        clip_grad_norm(&mut grads, &vars, 1.0).unwrap();
        let total: f32 = vars
            .iter()
            .filter_map(|v| grads.get(v.as_tensor()))
            .map(|g| g.sqr().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap())
            .sum();
        assert!((total.sqrt() - 1.0).abs() < 1e-3, "{}", total.sqrt());
    }
}
