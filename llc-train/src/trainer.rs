//! `falcon train-llc`: rollouts of the vectorised environments, PPO updates, the curves, checkpoints of the
//! deployable actor (`llc.json` + `model.safetensors` in the output directory) and of the whole training state
//! (`train_state/`), and resume.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use candle_core::{Device, Tensor};
use falcon_common::config::FalconConfig;
use falcon_common::msg::LEG_JOINTS;
use falcon_llc::{ActorCheckpoint, ActorSpec};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::curves::{CurveLog, IterationLog};
use crate::env::EnvConfig;
use crate::gae::gae;
use crate::network::{normalize, ActorCritic};
use crate::normalizer::RunningNorm;
use crate::ppo::{Batch, Ppo, PpoConfig};
use crate::vec_env::VecEnv;

/// Everything a run is made of; what must match for `--resume`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSettings {
    pub envs: usize,
    pub steps_per_env: usize,
    pub hidden: Vec<usize>,
    pub seed: u64,
    pub env: EnvConfig,
    pub ppo: PpoConfig,
}

pub struct TrainLlcOptions {
    pub out: PathBuf,
    pub iterations: usize,
    pub threads: usize,
    pub settings: RunSettings,
    pub resume: bool,
    pub progress: bool,
    pub checkpoint_every: usize,
    /// The command line, recorded in the checkpoint.
    pub command: String,
}

#[derive(Debug, Clone, Serialize)]
pub struct TrainLlcReport {
    pub iterations: usize,
    pub env_steps: u64,
    pub train_s: f64,
    pub env_steps_per_s: f64,
    pub last: Option<IterationLog>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct TrainState {
    iteration: usize,
    env_steps: u64,
    learning_rate: f64,
    elapsed_s: f64,
    norm: RunningNorm,
    critic_norm: RunningNorm,
    settings: RunSettings,
}

const STATE_DIR: &str = "train_state";

/// Trains (or resumes) and writes the checkpoint into `options.out`.
pub fn train(config: &FalconConfig, options: &TrainLlcOptions) -> anyhow::Result<TrainLlcReport> {
    let s = &options.settings;
    anyhow::ensure!(s.envs > 0 && s.steps_per_env > 0, "`envs` and `steps_per_env` must be positive");
    anyhow::ensure!(!s.hidden.is_empty() && s.hidden.iter().all(|&h| h > 0), "`hidden` needs at least one layer");
    s.env.validate()?;
    s.ppo.validate()?;
    let robot = falcon_robot::RobotModel::embedded()?;
    let trained_with = falcon_llc::deployed_settings(config, &robot);
    let spec = ActorSpec { last_action: true, hidden: s.hidden.clone() };
    std::fs::create_dir_all(&options.out).with_context(|| format!("creating {}", options.out.display()))?;

    let mut net = ActorCritic::new(&spec, spec.obs_dim() + crate::env::CRITIC_EXTRA, s.ppo.init_std)?;
    let mut norm = RunningNorm::new(spec.obs_dim());
    let mut critic_norm = RunningNorm::new(spec.obs_dim() + crate::env::CRITIC_EXTRA);
    let (mut start, mut env_steps, mut elapsed0) = (0usize, 0u64, 0.0f64);
    let mut learning_rate = s.ppo.learning_rate;
    if options.resume {
        let st = load_state(&options.out.join(STATE_DIR), &mut net)?;
        anyhow::ensure!(
            st.settings == *s,
            "cannot resume {}: it was trained with other settings (envs, steps, network, seed, environment or PPO)",
            options.out.display()
        );
        start = st.iteration;
        env_steps = st.env_steps;
        elapsed0 = st.elapsed_s;
        norm = st.norm;
        critic_norm = st.critic_norm;
        learning_rate = st.learning_rate;
    }
    let mut ppo = Ppo::new(s.ppo.clone(), &net)?;
    ppo.set_learning_rate(learning_rate);
    // Environments restart from fresh episodes on resume (seeded by where the run resumes).
    let mut venv =
        VecEnv::new(s.envs, options.threads, &s.env, &config.llc, &robot, s.seed.wrapping_add(start as u64))?;
    let mut log = CurveLog::open(&options.out.join("reward.csv"), start)?;
    let bar = options
        .progress
        .then(|| falcon_policy::train::step_progress_bar("llc (PPO iterations)", options.iterations, start));
    let t0 = Instant::now();
    let mut rng = StdRng::seed_from_u64(s.seed ^ 0x5EED ^ start as u64);
    let (n, t_len) = (s.envs, s.steps_per_env);
    let mut last = None;
    for iteration in start..options.iterations {
        let t_iter = Instant::now();
        let mut batch = Batch {
            obs: Vec::with_capacity(n * t_len * spec.obs_dim()),
            critic_obs: Vec::new(),
            actions: Vec::new(),
            old_log_prob: Vec::new(),
            old_mean: Vec::new(),
            old_log_std: net.log_std.to_vec1()?,
            old_values: Vec::new(),
            advantages: Vec::new(),
            returns: Vec::new(),
            obs_dim: spec.obs_dim(),
            critic_dim: critic_norm.dim(),
        };
        let (mut rewards, mut dones) = (Vec::with_capacity(n * t_len), Vec::with_capacity(n * t_len));
        let (mut finished, mut falls, mut ep_return, mut ep_steps) = (0usize, 0usize, 0.0f32, 0u64);
        let (mut lin_sq, mut ang_sq) = (0.0f64, 0.0f64);
        let std: Vec<f32> = net.log_std.exp()?.to_vec1()?;
        for _ in 0..t_len {
            let (obs, cobs) = venv.observe();
            norm.update(&obs);
            critic_norm.update(&cobs);
            let obs_t = normalize(&obs, &norm)?;
            let cobs_t = normalize(&cobs, &critic_norm)?;
            let mean = net.mean(&obs_t)?;
            let values: Vec<f32> = net.value(&cobs_t)?.to_vec1()?;
            let mean_v: Vec<f32> = mean.flatten_all()?.to_vec1()?;
            let actions: Vec<f32> =
                mean_v.iter().enumerate().map(|(i, m)| m + std[i % LEG_JOINTS] * gaussian(&mut rng)).collect();
            let actions_t = Tensor::from_slice(&actions, (n, LEG_JOINTS), &Device::Cpu)?;
            let lp: Vec<f32> = net.log_prob(&mean, &actions_t)?.to_vec1()?;
            let outs = venv.step(&actions)?;
            for (e, o) in outs.iter().enumerate() {
                // A time-out is not a terminal state: bootstrap it with the value (rsl_rl's convention).
                let bootstrap = if o.truncated { s.ppo.gamma * values[e] } else { 0.0 };
                rewards.push(o.reward + bootstrap);
                dones.push(o.fell || o.truncated);
                lin_sq += o.lin_err_sq as f64;
                ang_sq += o.ang_err_sq as f64;
                if let Some((ret, steps)) = o.finished {
                    finished += 1;
                    falls += o.fell as usize;
                    ep_return += ret;
                    ep_steps += steps as u64;
                }
            }
            batch.obs.extend(obs_t.flatten_all()?.to_vec1::<f32>()?);
            batch.critic_obs.extend(cobs_t.flatten_all()?.to_vec1::<f32>()?);
            batch.actions.extend(actions);
            batch.old_log_prob.extend(lp);
            batch.old_mean.extend(mean_v);
            batch.old_values.extend(values);
        }
        let (_, cobs) = venv.observe();
        let last_values: Vec<f32> = net.value(&normalize(&cobs, &critic_norm)?)?.to_vec1()?;
        let (adv, ret) = gae(&rewards, &batch.old_values, &dones, &last_values, s.ppo.gamma, s.ppo.lambda);
        batch.advantages = adv;
        batch.returns = ret;
        let rollout_s = t_iter.elapsed().as_secs_f32();
        let t_update = Instant::now();
        let stats = ppo.update(&net, &batch, &mut rng)?;
        env_steps += (n * t_len) as u64;
        let samples = (n * t_len) as f64;
        let row = IterationLog {
            iteration,
            env_steps,
            mean_reward: rewards.iter().sum::<f32>() / rewards.len() as f32,
            episode_return: if finished > 0 { ep_return / finished as f32 } else { f32::NAN },
            episode_s: if finished > 0 {
                ep_steps as f32 / finished as f32 / config.llc.policy_hz as f32
            } else {
                f32::NAN
            },
            fall_rate: if finished > 0 { falls as f32 / finished as f32 } else { 0.0 },
            lin_vel_err: (lin_sq / samples).sqrt() as f32,
            yaw_rate_err: (ang_sq / samples).sqrt() as f32,
            surrogate: stats.surrogate,
            value_loss: stats.value_loss,
            entropy: stats.entropy,
            kl: stats.kl,
            learning_rate: stats.learning_rate,
            action_std: net.log_std.exp()?.mean_all()?.to_scalar()?,
            rollout_s,
            update_s: t_update.elapsed().as_secs_f32(),
            elapsed_s: (elapsed0 + t0.elapsed().as_secs_f64()) as f32,
        };
        if let Some(b) = &bar {
            b.set_position(iteration as u64 + 1);
            b.set_message(format!(
                "return {:.2}, lin err {:.3} m/s, falls {:.2}/episode",
                row.episode_return, row.lin_vel_err, row.fall_rate
            ));
        }
        log.push(row.clone())?;
        last = Some(row);
        let done = iteration + 1 == options.iterations;
        if done || (options.checkpoint_every > 0 && (iteration + 1) % options.checkpoint_every == 0) {
            let st = TrainState {
                iteration: iteration + 1,
                env_steps,
                learning_rate: ppo.learning_rate,
                elapsed_s: elapsed0 + t0.elapsed().as_secs_f64(),
                norm: norm.clone(),
                critic_norm: critic_norm.clone(),
                settings: s.clone(),
            };
            save_state(&options.out.join(STATE_DIR), &net, &st)?;
            let training = serde_json::json!({
                "command": options.command,
                "iterations": iteration + 1,
                "env_steps": env_steps,
                "train_s": st.elapsed_s,
                "settings": s,
            });
            ActorCheckpoint::save(&options.out, &net.checkpoint_vars(&norm)?, &spec, &trained_with, training)?;
            if let Err(e) = log.plot(&options.out) {
                tracing::warn!("training curves not drawn: {e}");
            }
        }
    }
    if let Some(b) = bar {
        b.finish();
    }
    let train_s = t0.elapsed().as_secs_f64();
    let run_steps = ((options.iterations.saturating_sub(start)) * n * t_len) as f64;
    Ok(TrainLlcReport {
        iterations: options.iterations,
        env_steps,
        train_s: elapsed0 + train_s,
        env_steps_per_s: run_steps / train_s.max(1e-9),
        last,
    })
}

/// A standard normal draw (Box-Muller).
fn gaussian(rng: &mut StdRng) -> f32 {
    let u1: f32 = rng.random::<f32>().max(1e-12);
    let u2: f32 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f32::consts::PI * u2).cos()
}

fn save_state(dir: &Path, net: &ActorCritic, st: &TrainState) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir)?;
    // Beside and renamed: a crash while saving leaves the previous state whole.
    for (name, vars) in [("actor.safetensors", &net.actor_vars), ("critic.safetensors", &net.critic_vars)] {
        let tmp = dir.join(format!("{name}.partial"));
        vars.save(&tmp)?;
        std::fs::rename(&tmp, dir.join(name))?;
    }
    let tmp = dir.join("state.json.partial");
    std::fs::write(&tmp, serde_json::to_string_pretty(st)?)?;
    std::fs::rename(&tmp, dir.join("state.json"))?;
    Ok(())
}

fn load_state(dir: &Path, net: &mut ActorCritic) -> anyhow::Result<TrainState> {
    let path = dir.join("state.json");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("nothing to resume: cannot read {}", path.display()))?;
    let st: TrainState = serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    net.actor_vars.load(dir.join("actor.safetensors")).context("loading the actor's training state")?;
    net.critic_vars.load(dir.join("critic.safetensors")).context("loading the critic's training state")?;
    Ok(st)
}
