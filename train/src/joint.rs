//! `falcon train`: the paper's joint objective `L_tot = L_diff_arm + L_diff_quad + delta * L_coord`, back-
//! propagated through both diffusion policies, the coordinator's adapter and the contrastive projection heads,
//! each policy conditioned on `z_t = [h_t, rho_t, p_t]` computed by the adapter from the same recorded ticks.
//! CLIP stays frozen (its embeddings are computed once, [`crate::joint_data`]), and so does the phase head.
//!
//! Writes three checkpoints, each loadable only by its own program: `coordinator/` (the adapter, the task's
//! prompts and the CLIP it reads), `arm/` and `base/` (policies recording the coordinator's hash, which the
//! agents check against every `z_t`). `--no-contrastive` sets `delta = 0`; `--no-phase` replaces `[rho, p]`
//! with the uninformative uniform belief and zero progress in training and at run time.
//!
//! Deterministic for a seed, and resumable (`train_state/` holds every variable, the optimiser moments and
//! the EMAs); a progress bar, `loss.csv` and `loss.png` with each loss term.

use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{ensure, Context};
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use falcon_coordinator::model::checkpoint::{init_adapter, ClipReference, CoordinatorMeta, TaskPrompts};
use falcon_coordinator::model::config::PhaseHeadConfig;
use falcon_coordinator::model::contrastive::{derangement, ProjectionHeads};
use falcon_coordinator::model::frozen_clip::FrozenClip;
use falcon_coordinator::model::{Adapter, CoordinatorCheckpoint, CoordinatorConfig, PhaseHead};
use falcon_policy::checkpoint::{serialize_tensors_with, write_atomic, Checkpoint, CheckpointMeta, TrainingRecord};
use falcon_policy::dataset::{DatasetConfig, Side};
use falcon_policy::model::{DiffusionPolicy, Ema, PolicyBatch, PolicyConfig};
use falcon_policy::optim::{cosine_lr, AdamW, AdamWParams};
use falcon_policy::plot::{loss_png, Series};
use falcon_policy::train::{policy_config_for, seeded_init, step_progress_bar, to_policy_batch, TrainConfig};
use falcon_tasks::Task;
use rand::{rngs::StdRng, Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::joint_data::JointData;
use crate::scene_aux::{ArmSceneAux, SceneAuxHead};

/// What to train and where.
#[derive(Debug, Clone)]
pub struct JointJob {
    pub task: Task,
    pub data: Vec<PathBuf>,
    /// Datasets that train the arm (and the adapter and contrastive loss) but not the base's diffusion loss.
    pub arm_only_data: Vec<PathBuf>,
    /// Gets `coordinator/`, `arm/`, `base/`, `loss.csv`, `loss.png`, `train_state/`.
    pub out: PathBuf,
    /// The frozen CLIP folder.
    pub clip: PathBuf,
    pub train: TrainConfig,
    pub arm_dataset: DatasetConfig,
    pub base_dataset: DatasetConfig,
    /// Policy sizes (side fields are filled in from the data).
    pub policy: PolicyConfig,
    /// The arm's image-encoder channels (the stem, then one stride-2 block each) in place of `policy`'s:
    /// fewer blocks keep a finer feature map for the spatial-softmax keypoints.
    pub arm_vision_channels: Option<Vec<usize>>,
    /// Chance per training sample that the arm's diffusion loss sees a zeroed `z_t` (never at run time): the
    /// arm then has to find the toy with its own cameras, where with `z_t` always there it learns to steer by
    /// `h_t` and proprioception and its image encoders hardly learn where things lie.
    pub arm_latent_dropout: f32,
    /// With `arm_latent_dropout`: zero only `h_t` and keep `[rho_t, p_t]`, so the phase belief still times
    /// the arm's reach while its cameras have to place it.
    pub arm_latent_dropout_keeps_phase: bool,
    /// An auxiliary read-out of what the episode's start drew (the toy's rest position, the drawer's opening)
    /// from the arm's camera features (training only).
    pub arm_scene_aux: Option<ArmSceneAux>,
    pub coordinator: CoordinatorConfig,
    pub resume: bool,
    pub stop_after: Option<usize>,
    pub progress: bool,
    pub command: String,
}

#[derive(Debug, Clone)]
pub struct JointSummary {
    pub coordinator_hash: String,
    pub arm_hash: String,
    pub base_hash: String,
    pub steps: usize,
    pub last: LossRow,
    pub train_s: f64,
    pub samples: usize,
    pub phase_histogram: Vec<usize>,
}

/// One row of `loss.csv`: the mean of each term over the last logging window, and validation of the total.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossRow {
    pub step: usize,
    pub arm: f32,
    pub base: f32,
    pub coord: f32,
    pub total: f32,
    /// The arm's scene auxiliary loss (0 without `--arm-scene-aux`); its weighted value is in `total`.
    pub scene_aux: f32,
    pub val_total: Option<f32>,
    pub lr: f64,
    pub elapsed_s: f64,
}

const CSV_HEADER: &str = "step,arm_diffusion,base_diffusion,coordination,total,val_total,lr,elapsed_s,scene_aux";

/// The trainable parts, each with its own variables.
struct Models {
    arm_vars: VarMap,
    arm: DiffusionPolicy,
    base_vars: VarMap,
    base: DiffusionPolicy,
    adapter_vars: VarMap,
    adapter: Adapter,
    head_vars: VarMap,
    heads: ProjectionHeads,
    scene_aux: Option<SceneAuxHead>,
}

impl Models {
    fn groups(&self) -> Vec<(&'static str, &VarMap)> {
        let mut groups = vec![
            ("arm", &self.arm_vars),
            ("base", &self.base_vars),
            ("adapter", &self.adapter_vars),
            ("heads", &self.head_vars),
        ];
        groups.extend(self.scene_aux.as_ref().map(|a| ("scene_aux", &a.vars)));
        groups
    }
}

/// The loss terms of one batch.
struct Terms {
    arm: Tensor,
    base: Tensor,
    coord: Tensor,
    /// The unweighted scene auxiliary loss, when trained with one.
    scene_aux: Option<Tensor>,
    total: Tensor,
}

fn step_rng(seed: u64, step: usize) -> StdRng {
    StdRng::seed_from_u64(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (step as u64).rotate_left(17) ^ 0x10_1a7)
}

/// The fixed phase head (the task's prompts through CLIP, `phase`'s scale) and the instruction's embedding,
/// as training builds them; replaying a run rebuilds them from its coordinator's `phase` settings.
pub fn phase_head_and_instruction(
    clip: &FrozenClip,
    phase: &PhaseHeadConfig,
    task: &Task,
    device: &Device,
) -> anyhow::Result<(PhaseHead, Tensor)> {
    let prompts = |f: fn(&falcon_tasks::Phase) -> &str| -> Vec<&str> { task.phases.iter().map(f).collect() };
    let head = PhaseHead {
        ongoing: clip.text_embeddings(&prompts(|p| &p.ongoing))?,
        done: clip.text_embeddings(&prompts(|p| &p.done))?,
        logit_scale: phase.logit_scale.unwrap_or(clip.logit_scale()?),
        alpha: phase.alpha,
        enabled: phase.enabled,
    };
    let instruction = Tensor::new(clip.text_embeddings(&[&task.instruction])?.remove(0), device)?;
    Ok((head, instruction))
}

/// `z_t` over each sample's observation window: `h_t` from the adapter, `[rho, p]` from the fixed head.
fn latent_window(
    adapter: &Adapter,
    data: &JointData,
    picks: &[usize],
    instruction: &Tensor,
    obs_horizon: usize,
    device: &Device,
) -> anyhow::Result<Tensor> {
    let (views, proprio, phase) = data.coordinator_batch(picks, device)?;
    let h = adapter.forward(&views, &proprio, instruction)?;
    let z = Tensor::cat(&[&h, &phase], 1)?;
    let width = z.dim(1)?;
    Ok(z.reshape((picks.len(), obs_horizon, width))?)
}

#[allow(clippy::too_many_arguments)]
fn losses(
    arm: &DiffusionPolicy,
    base: &DiffusionPolicy,
    adapter: &Adapter,
    heads: &ProjectionHeads,
    data: &JointData,
    picks: &[usize],
    instruction: &Tensor,
    delta: f32,
    arm_dropout: LatentDropout,
    scene_aux: Option<&SceneAuxHead>,
    rng: &mut StdRng,
    train: bool,
    device: &Device,
) -> anyhow::Result<Terms> {
    let arm_picks: Vec<usize> = picks.iter().map(|&i| data.samples[i].arm).collect();
    let base_picks: Vec<usize> = picks.iter().map(|&i| data.samples[i].base).collect();
    let mut arm_batch: PolicyBatch = to_policy_batch(&data.arm.batch(&arm_picks, rng, train), device)?;
    let mut base_batch: PolicyBatch = to_policy_batch(&data.base.batch(&base_picks, rng, train), device)?;
    let z = latent_window(adapter, data, picks, instruction, data.arm.config.obs_horizon, device)?;
    arm_batch.obs.latent = Some(if train && arm_dropout.share > 0.0 { arm_dropout.apply(&z, rng)? } else { z.clone() });
    base_batch.obs.latent = Some(z.clone());
    // `compute_loss_and_cond` draws as `compute_loss` does, so the aux term leaves the noise stream alone.
    let (arm_loss, aux) = match scene_aux {
        Some(head) => {
            let (loss, cond) = arm.compute_loss_and_cond(&arm_batch, rng)?;
            let episodes: Vec<usize> = arm_picks.iter().map(|&i| data.arm.samples()[i].episode).collect();
            (loss, Some((head.loss(&cond, &episodes)?, head)))
        }
        None => (arm.compute_loss(&arm_batch, rng)?, None),
    };
    let base_loss = base.compute_loss_weighted(&base_batch, data.base_weights(picks).as_deref(), rng)?;
    let perm = derangement(picks.len(), rng);
    let coord = heads.loss(&z, &arm_batch.actions, &base_batch.actions, &perm)?;
    let mut total = ((&arm_loss + &base_loss)? + (&coord * delta as f64)?)?;
    if let Some((aux, head)) = &aux {
        total = (total + (aux * head.weight as f64)?)?;
    }
    Ok(Terms { arm: arm_loss, base: base_loss, coord, scene_aux: aux.map(|(a, _)| a), total })
}

/// Which share of the arm's training samples see `z_t` zeroed, and how much of it.
#[derive(Debug, Clone, Copy, PartialEq)]
struct LatentDropout {
    share: f32,
    /// The trailing values left as they are (`[rho, p]` when the phase belief is kept; 0 zeroes all of `z`).
    kept_tail: usize,
}

impl LatentDropout {
    const NONE: LatentDropout = LatentDropout { share: 0.0, kept_tail: 0 };

    /// `z` (`[B, T, D]`) with each sample's whole window zeroed (but its last `kept_tail` values) with
    /// probability `share`, drawn from `rng` only when called so that runs without dropout keep their stream.
    fn apply(self, z: &Tensor, rng: &mut StdRng) -> anyhow::Result<Tensor> {
        let (b, _, d) = z.dims3()?;
        let kept = self.kept_tail.min(d);
        let mut mask: Vec<f32> = Vec::with_capacity(b * d);
        for _ in 0..b {
            let keep = if rng.random::<f32>() < self.share { 0.0 } else { 1.0 };
            mask.extend((0..d).map(|k| if k >= d - kept { 1.0 } else { keep }));
        }
        Ok(z.broadcast_mul(&Tensor::from_vec(mask, (b, 1, d), z.device())?)?)
    }
}

fn scalar(t: &Tensor) -> anyhow::Result<f32> {
    Ok(t.to_scalar::<f32>()?)
}

/// Trains; see the module docs.
pub fn train(job: &JointJob) -> anyhow::Result<JointSummary> {
    job.train.validate()?;
    job.coordinator.validate()?;
    ensure!(
        (0.0..1.0).contains(&job.arm_latent_dropout),
        "`arm_latent_dropout` is {}; it must lie in [0, 1)",
        job.arm_latent_dropout
    );
    ensure!(
        !job.arm_latent_dropout_keeps_phase || job.arm_latent_dropout > 0.0,
        "`arm_latent_dropout_keeps_phase` is set but `arm_latent_dropout` is 0: nothing is dropped"
    );
    ensure!(job.train.batch_size >= 2, "`batch_size` must be at least 2 (the contrastive loss needs negatives)");
    let device = Device::Cpu;
    let clip =
        FrozenClip::load(&job.clip, &device).with_context(|| format!("loading CLIP from {}", job.clip.display()))?;
    ensure!(
        clip.dim() == job.coordinator.adapter.clip_dim,
        "`adapter.clip_dim` is {} but the CLIP model in {} embeds in {}",
        job.coordinator.adapter.clip_dim,
        job.clip.display(),
        clip.dim()
    );
    let clip_scale = clip.logit_scale()?;
    let task = &job.task;
    let (head, instruction) = phase_head_and_instruction(&clip, &job.coordinator.phase, task, &device)?;
    let (data, report) = JointData::load(
        &job.data,
        &job.arm_only_data,
        &job.arm_dataset,
        &job.base_dataset,
        &clip,
        &head,
        job.progress,
    )?;
    tracing::info!("{report}");
    let histogram = data.phase_histogram();
    tracing::info!(?histogram, "zero-shot phase (argmax rho) over the training ticks");
    let train_idx = data.train_indices();
    let val_idx = data.val_indices();
    ensure!(train_idx.len() >= job.train.batch_size, "{} joint training samples, fewer than a batch", train_idx.len());

    let latent_dim = job.coordinator.latent_dim(task.phases.len());
    let side_config = |side: Side, dataset: &falcon_policy::dataset::Dataset| {
        let mut cfg = PolicyConfig { latent_dim, ..policy_config_for(side, dataset, &job.policy) };
        if let (Side::Arm, Some(channels)) = (side, &job.arm_vision_channels) {
            cfg.vision.channels = channels.clone();
        }
        cfg
    };
    let (arm_cfg, base_cfg) = (side_config(Side::Arm, &data.arm), side_config(Side::Base, &data.base));
    arm_cfg.validate()?;
    base_cfg.validate()?;
    let (arm_vars, arm) = DiffusionPolicy::init(&arm_cfg, &device)?;
    let (base_vars, base) = DiffusionPolicy::init(&base_cfg, &device)?;
    let (adapter_vars, adapter) = init_adapter(&job.coordinator, &device)?;
    let head_vars = VarMap::new();
    let joint_action_dim = Side::Arm.action_dim() + Side::Base.action_dim();
    let heads = ProjectionHeads::new(
        VarBuilder::from_varmap(&head_vars, DType::F32, &device),
        &job.coordinator.contrastive,
        latent_dim,
        joint_action_dim,
    )?;
    let scene_aux =
        job.arm_scene_aux.as_ref().map(|aux| SceneAuxHead::new(aux, task, &data.arm, &arm_cfg, &device)).transpose()?;
    let models = Models { arm_vars, arm, base_vars, base, adapter_vars, adapter, head_vars, heads, scene_aux };
    for (k, (_, vars)) in models.groups().iter().enumerate() {
        seeded_init(vars, job.train.seed.wrapping_add(k as u64))?;
    }
    let mut named = Vec::new();
    for (prefix, vars) in models.groups() {
        let data = vars.data().lock().map_err(|_| anyhow::anyhow!("VarMap lock poisoned"))?;
        named.extend(data.iter().map(|(n, v)| (format!("{prefix}.{n}"), v.clone())));
    }
    let adam = AdamWParams { weight_decay: job.train.weight_decay, ..AdamWParams::default() };
    let mut opt = AdamW::new(named, adam)?;
    let ema_cfg = arm_cfg.ema.clone();
    let mut emas = [
        Ema::new(&models.arm_vars, ema_cfg.clone())?,
        Ema::new(&models.base_vars, ema_cfg.clone())?,
        Ema::new(&models.adapter_vars, ema_cfg)?,
    ];
    let fingerprint = Fingerprint {
        seed: job.train.seed,
        arm: arm_cfg.clone(),
        base: base_cfg.clone(),
        coordinator: job.coordinator.clone(),
        task: task.id.clone(),
        arm_latent_dropout: job.arm_latent_dropout,
        arm_latent_dropout_keeps_phase: job.arm_latent_dropout_keeps_phase,
        arm_scene_aux: job.arm_scene_aux.map_or(0.0, |a| a.weight),
    };
    let arm_dropout = LatentDropout {
        share: job.arm_latent_dropout,
        kept_tail: if job.arm_latent_dropout_keeps_phase { task.phases.len() + 1 } else { 0 },
    };
    let mut rows: Vec<LossRow> = Vec::new();
    let mut start_step = 0;
    if job.resume {
        if let Some(step) = state::load(&job.out, &fingerprint, &models, &mut opt, &mut emas)? {
            start_step = step;
            rows = read_csv(&job.out.join("loss.csv"), step);
            tracing::info!(step, "resuming");
        }
    }
    std::fs::create_dir_all(&job.out).with_context(|| format!("cannot create {}", job.out.display()))?;
    let bar = progress_bar(job, start_step);
    let delta = job.coordinator.contrastive.weight;
    let t0 = Instant::now();
    let elapsed_before = rows.last().map_or(0.0, |r| r.elapsed_s);
    let mut window: Vec<[f32; 5]> = Vec::new();
    let mut last_val = rows.iter().rev().find_map(|r| r.val_total);
    let end = job.stop_after.map_or(job.train.steps, |s| s.min(job.train.steps));
    let save_all =
        |done: usize, rows: &[LossRow], last_val: Option<f32>, elapsed: f64, opt: &AdamW, emas: &[Ema; 3]| {
            write_csv(&job.out.join("loss.csv"), rows)?;
            state::save(&job.out, done, &fingerprint, &models, opt, emas)?;
            let ctx = SaveContext { job, data: &data, clip: &clip, clip_scale, arm_cfg: &arm_cfg, base_cfg: &base_cfg };
            ctx.checkpoints(emas, rows, done, last_val, elapsed)
        };
    let mut hashes = None;
    for step in start_step..end {
        let mut rng = step_rng(job.train.seed, step);
        let picks: Vec<usize> =
            (0..job.train.batch_size).map(|_| train_idx[rng.random_range(0..train_idx.len())]).collect();
        let terms = losses(
            &models.arm,
            &models.base,
            &models.adapter,
            &models.heads,
            &data,
            &picks,
            &instruction,
            delta,
            arm_dropout,
            models.scene_aux.as_ref(),
            &mut rng,
            true,
            &device,
        )?;
        let aux = terms.scene_aux.as_ref().map(scalar).transpose()?.unwrap_or(0.0);
        let values = [scalar(&terms.arm)?, scalar(&terms.base)?, scalar(&terms.coord)?, scalar(&terms.total)?, aux];
        ensure!(values.iter().all(|v| v.is_finite()), "a loss became {values:?} at step {step}");
        let lr = cosine_lr(job.train.lr, step, job.train.warmup_steps, job.train.steps);
        opt.step(&terms.total.backward()?, lr)?;
        emas[0].update(&models.arm_vars)?;
        emas[1].update(&models.base_vars)?;
        emas[2].update(&models.adapter_vars)?;
        window.push(values);
        let done = step + 1;
        let validate = (done % job.train.val_every == 0 || done == job.train.steps) && !val_idx.is_empty();
        if validate {
            last_val =
                Some(val_loss(&emas, &models, &arm_cfg, &base_cfg, job, &data, &val_idx, &instruction, &device)?);
        }
        if done % 10 == 0 || done == end {
            let mean = |k: usize| window.iter().map(|w| w[k]).sum::<f32>() / window.len().max(1) as f32;
            let row = LossRow {
                step: done,
                arm: mean(0),
                base: mean(1),
                coord: mean(2),
                total: mean(3),
                scene_aux: mean(4),
                val_total: if validate { last_val } else { None },
                lr,
                elapsed_s: elapsed_before + t0.elapsed().as_secs_f64(),
            };
            window.clear();
            if let Some(b) = &bar {
                b.set_message(format!(
                    "arm {:.4} base {:.4} coord {:.3}{}",
                    row.arm,
                    row.base,
                    row.coord,
                    last_val.map_or(String::new(), |v| format!(" val {v:.4}"))
                ));
            }
            if done % 100 == 0 {
                tracing::info!(step = done, of = job.train.steps, arm = row.arm, base = row.base, coord = row.coord, scene_aux = row.scene_aux, val = ?last_val, "training");
            }
            rows.push(row);
        }
        if let Some(b) = &bar {
            b.inc(1);
        }
        if done % job.train.checkpoint_every == 0 && done != end {
            save_all(done, &rows, last_val, elapsed_before + t0.elapsed().as_secs_f64(), &opt, &emas)?;
        }
    }
    if let Some(b) = &bar {
        b.finish();
    }
    let train_s = elapsed_before + t0.elapsed().as_secs_f64();
    if end > start_step || hashes.is_none() {
        hashes = Some(save_all(end, &rows, last_val, train_s, &opt, &emas)?);
    }
    if !rows.is_empty() {
        plot_losses(&job.out.join("loss.png"), &task.id, &rows)?;
    }
    let (coordinator_hash, arm_hash, base_hash) = hashes.expect("saved above");
    Ok(JointSummary {
        coordinator_hash,
        arm_hash,
        base_hash,
        steps: end,
        last: *rows.last().context("no training step ran")?,
        train_s,
        samples: train_idx.len(),
        phase_histogram: histogram,
    })
}

/// Validation `L_tot` of the EMA weights on fixed batches with fixed noise.
#[allow(clippy::too_many_arguments)]
fn val_loss(
    emas: &[Ema; 3],
    models: &Models,
    arm_cfg: &PolicyConfig,
    base_cfg: &PolicyConfig,
    job: &JointJob,
    data: &JointData,
    val_idx: &[usize],
    instruction: &Tensor,
    device: &Device,
) -> anyhow::Result<f32> {
    let arm = DiffusionPolicy::new(emas[0].var_builder(DType::F32, device), arm_cfg)?;
    let base = DiffusionPolicy::new(emas[1].var_builder(DType::F32, device), base_cfg)?;
    let adapter = Adapter::new(emas[2].var_builder(DType::F32, device), &job.coordinator.adapter)?;
    let mut total = 0.0;
    for k in 0..job.train.val_batches {
        let mut rng = StdRng::seed_from_u64(0x7a1 + k as u64);
        let picks: Vec<usize> =
            (0..job.train.batch_size).map(|_| val_idx[rng.random_range(0..val_idx.len())]).collect();
        let terms = losses(
            &arm,
            &base,
            &adapter,
            &models.heads,
            data,
            &picks,
            instruction,
            job.coordinator.contrastive.weight,
            LatentDropout::NONE,
            None,
            &mut rng,
            false,
            device,
        )?;
        total += scalar(&terms.total)?;
    }
    Ok(total / job.train.val_batches.max(1) as f32)
}

/// What every checkpoint write needs.
struct SaveContext<'a> {
    job: &'a JointJob,
    data: &'a JointData,
    clip: &'a FrozenClip,
    clip_scale: f32,
    arm_cfg: &'a PolicyConfig,
    base_cfg: &'a PolicyConfig,
}

impl SaveContext<'_> {
    fn record(
        &self,
        rows: &[LossRow],
        steps: usize,
        val: Option<f32>,
        train_s: f64,
        loss: fn(&LossRow) -> f32,
    ) -> TrainingRecord {
        TrainingRecord {
            command: self.job.command.clone(),
            seed: self.job.train.seed,
            steps,
            batch_size: self.job.train.batch_size,
            episodes: self.data.arm.episodes().len(),
            train_samples: self.data.train_indices().len(),
            train_loss: rows.last().map_or(f32::NAN, loss),
            val_loss: val,
            train_s,
            fused_kernels: falcon_kernels::mode().is_fused(),
        }
    }

    /// Writes coordinator, then arm and base (which record the coordinator's hash). Returns the three hashes.
    fn checkpoints(
        &self,
        emas: &[Ema; 3],
        rows: &[LossRow],
        steps: usize,
        val: Option<f32>,
        train_s: f64,
    ) -> anyhow::Result<(String, String, String)> {
        let out = &self.job.out;
        let coordinator_dir = out.join("coordinator");
        let meta = CoordinatorMeta {
            kind: String::new(),
            format: 0,
            config: self.job.coordinator.clone(),
            task: TaskPrompts::of(&self.job.task),
            clip: ClipReference {
                path: relative_path(&coordinator_dir, &self.job.clip),
                weights_sha256: self.clip.weights_sha256.clone(),
                logit_scale: self.clip_scale,
            },
            proprio_stats: self.data.proprio_stats.clone(),
            training: self.record(rows, steps, val, train_s, |r| r.coord),
            weights_sha256: String::new(),
        };
        let coordinator_hash = CoordinatorCheckpoint::save(&coordinator_dir, meta, &emas[2].tensors())?;
        let policy = |side: Side, cfg: &PolicyConfig, ema: &Ema, loss: fn(&LossRow) -> f32| {
            let dataset = if side == Side::Arm { &self.data.arm } else { &self.data.base };
            let meta = CheckpointMeta {
                format: falcon_policy::checkpoint::CHECKPOINT_FORMAT,
                side,
                policy: cfg.clone(),
                dataset: dataset.config.clone(),
                stats: dataset.stats().clone(),
                training: self.record(rows, steps, None, train_s, loss),
                coordinator_hash: Some(coordinator_hash.clone()),
                weights_sha256: String::new(),
            };
            Checkpoint::save(&out.join(side.name()), meta, &ema.tensors())
        };
        let arm_hash = policy(Side::Arm, self.arm_cfg, &emas[0], |r| r.arm)?;
        let base_hash = policy(Side::Base, self.base_cfg, &emas[1], |r| r.base)?;
        Ok((coordinator_hash, arm_hash, base_hash))
    }
}

/// `target` relative to `from` (both made absolute from the working directory) so checkpoints carry no
/// absolute paths of the machine that trained them.
pub fn relative_path(from: &Path, target: &Path) -> PathBuf {
    use std::ffi::OsString;
    use std::path::Component;
    let parts = |p: &Path| -> Vec<OsString> {
        let p = if p.is_absolute() { p.to_path_buf() } else { std::env::current_dir().unwrap_or_default().join(p) };
        let mut out: Vec<OsString> = Vec::new();
        for c in p.components() {
            match c {
                Component::ParentDir => {
                    out.pop();
                }
                Component::Normal(s) => out.push(s.to_os_string()),
                _ => {}
            }
        }
        out
    };
    let (a, b) = (parts(from), parts(target));
    let common = a.iter().zip(&b).take_while(|(x, y)| x == y).count();
    let mut rel = PathBuf::new();
    for _ in common..a.len() {
        rel.push("..");
    }
    for c in &b[common..] {
        rel.push(c);
    }
    rel
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latent_dropout_zeroes_whole_windows_of_about_the_asked_share() {
        let z = Tensor::arange(1f32, 1.0 + 400.0 * 2.0 * 3.0, &Device::Cpu).unwrap().reshape((400, 2, 3)).unwrap();
        let windows = |t: &Tensor| -> Vec<Vec<f32>> { t.flatten_from(1).unwrap().to_vec2().unwrap() };
        for kept_tail in [0, 1] {
            let mut rng = StdRng::seed_from_u64(5);
            let dropout = LatentDropout { share: 0.25, kept_tail };
            let (before, after) = (windows(&z), windows(&dropout.apply(&z, &mut rng).unwrap()));
            let mut zeroed = 0;
            for (b, a) in before.iter().zip(&after) {
                if a == b {
                    continue;
                }
                zeroed += 1;
                // Per step of the window: the head zeroed, the kept tail (the phase belief) as it was.
                for (bs, as_) in b.chunks(3).zip(a.chunks(3)) {
                    assert!(as_[..3 - kept_tail].iter().all(|&v| v == 0.0), "{as_:?}");
                    assert_eq!(as_[3 - kept_tail..], bs[3 - kept_tail..]);
                }
            }
            // A seeded draw: 25 % of 400 within a few standard errors (8.7).
            assert!((70..=130).contains(&zeroed), "{zeroed} of 400 zeroed");
        }
    }

    #[test]
    fn relative_paths_climb_to_the_common_folder() {
        assert_eq!(
            relative_path(Path::new("/r/models/t1/coordinator"), Path::new("/r/models/clip")),
            PathBuf::from("../../clip")
        );
        assert_eq!(relative_path(Path::new("/r/a"), Path::new("/r/a/b")), PathBuf::from("b"));
        assert_eq!(relative_path(Path::new("/r/./a/../c"), Path::new("/r/d")), PathBuf::from("../d"));
    }
}

fn progress_bar(job: &JointJob, start: usize) -> Option<indicatif::ProgressBar> {
    job.progress.then(|| step_progress_bar(&job.task.id, job.train.steps, start))
}

/// What a resumed run must share with the interrupted one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Fingerprint {
    seed: u64,
    arm: PolicyConfig,
    base: PolicyConfig,
    coordinator: CoordinatorConfig,
    task: String,
    /// Absent when 0, so states written before the option still resume.
    #[serde(default, skip_serializing_if = "is_zero")]
    arm_latent_dropout: f32,
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    arm_latent_dropout_keeps_phase: bool,
    #[serde(default, skip_serializing_if = "is_zero")]
    arm_scene_aux: f32,
}

fn is_zero(x: &f32) -> bool {
    *x == 0.0
}

mod state {
    //! `train_state/state.safetensors`: every variable, the optimiser moments and the EMAs, with the step in
    //! its header (one file: a crash leaves the old state or the new one, whole).
    use super::*;

    #[derive(Serialize, Deserialize)]
    struct Header {
        step: usize,
        ema_steps: [usize; 3],
        fingerprint: Fingerprint,
    }

    const KEY: &str = "falcon.joint_train_state";

    fn path(out: &Path) -> PathBuf {
        out.join("train_state").join("state.safetensors")
    }

    pub(super) fn save(
        out: &Path,
        step: usize,
        fp: &Fingerprint,
        models: &Models,
        opt: &AdamW,
        emas: &[Ema; 3],
    ) -> anyhow::Result<()> {
        let mut tensors = opt.state();
        for (prefix, vars) in models.groups() {
            for (name, var) in vars.data().lock().map_err(|_| anyhow::anyhow!("VarMap lock poisoned"))?.iter() {
                tensors.insert(format!("param.{prefix}.{name}"), var.as_tensor().clone());
            }
        }
        for (prefix, ema) in ["arm", "base", "adapter"].iter().zip(emas) {
            for (name, t) in ema.tensors() {
                tensors.insert(format!("ema.{prefix}.{name}"), t);
            }
        }
        let header = Header {
            step,
            ema_steps: [emas[0].optimization_step(), emas[1].optimization_step(), emas[2].optimization_step()],
            fingerprint: fp.clone(),
        };
        let meta = HashMap::from([(KEY.to_string(), serde_json::to_string(&header)?)]);
        let file = path(out);
        std::fs::create_dir_all(file.parent().expect("has a parent"))?;
        write_atomic(&file, &serialize_tensors_with(&tensors, Some(meta))?)
    }

    /// The step to continue from, or None when there is no state.
    pub(super) fn load(
        out: &Path,
        fp: &Fingerprint,
        models: &Models,
        opt: &mut AdamW,
        emas: &mut [Ema; 3],
    ) -> anyhow::Result<Option<usize>> {
        let file = path(out);
        if !file.exists() {
            return Ok(None);
        }
        let bytes = std::fs::read(&file)?;
        let (_, st) = safetensors::SafeTensors::read_metadata(&bytes)
            .with_context(|| format!("{} is not a training state", file.display()))?;
        let json = st
            .metadata()
            .as_ref()
            .and_then(|m| m.get(KEY))
            .with_context(|| format!("{} has no `{KEY}` header", file.display()))?;
        let header: Header = serde_json::from_str(json)?;
        ensure!(
            &header.fingerprint == fp,
            "cannot resume {}: it was trained with another seed, task or model config",
            out.display()
        );
        let tensors = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)?;
        for (prefix, vars) in models.groups() {
            for (name, var) in vars.data().lock().map_err(|_| anyhow::anyhow!("VarMap lock poisoned"))?.iter() {
                let key = format!("param.{prefix}.{name}");
                var.set(tensors.get(&key).with_context(|| format!("training state lacks `{key}`"))?)?;
            }
        }
        opt.restore(&tensors, header.step)?;
        for (k, prefix) in ["arm", "base", "adapter"].iter().enumerate() {
            let own: HashMap<String, Tensor> = tensors
                .iter()
                .filter_map(|(n, t)| n.strip_prefix(&format!("ema.{prefix}.")).map(|n| (n.to_string(), t.clone())))
                .collect();
            emas[k].restore(&own, header.ema_steps[k])?;
        }
        Ok(Some(header.step))
    }
}

fn write_csv(path: &Path, rows: &[LossRow]) -> anyhow::Result<()> {
    let mut out = Vec::new();
    writeln!(out, "{CSV_HEADER}")?;
    for r in rows {
        let val = r.val_total.map_or(String::new(), |v| format!("{v:.6}"));
        writeln!(
            out,
            "{},{:.6},{:.6},{:.6},{:.6},{val},{:.3e},{:.1},{:.6}",
            r.step, r.arm, r.base, r.coord, r.total, r.lr, r.elapsed_s, r.scene_aux
        )?;
    }
    write_atomic(path, &out)
}

fn read_csv(path: &Path, step: usize) -> Vec<LossRow> {
    let Ok(text) = std::fs::read_to_string(path) else { return Vec::new() };
    text.lines()
        .skip(1)
        .filter_map(|line| {
            let f: Vec<&str> = line.split(',').collect();
            Some(LossRow {
                step: f.first()?.parse().ok()?,
                arm: f.get(1)?.parse().ok()?,
                base: f.get(2)?.parse().ok()?,
                coord: f.get(3)?.parse().ok()?,
                total: f.get(4)?.parse().ok()?,
                val_total: f.get(5).and_then(|v| v.parse().ok()),
                lr: f.get(6)?.parse().ok()?,
                elapsed_s: f.get(7)?.parse().ok()?,
                // Files written before the column read 0.
                scene_aux: f.get(8).and_then(|v| v.parse().ok()).unwrap_or(0.0),
            })
        })
        .filter(|r| r.step <= step)
        .collect()
}

/// Re-draws `loss.png` of a joint training directory from its `loss.csv` (e.g. of a run stopped between its
/// checkpoints, which writes the plot only at its end).
pub fn replot(dir: &Path, task: &str) -> anyhow::Result<()> {
    let rows = read_csv(&dir.join("loss.csv"), usize::MAX);
    ensure!(!rows.is_empty(), "{} has no loss rows", dir.join("loss.csv").display());
    plot_losses(&dir.join("loss.png"), task, &rows)
}

fn plot_losses(path: &Path, task: &str, rows: &[LossRow]) -> anyhow::Result<()> {
    let series = |f: fn(&LossRow) -> Option<f32>| -> Vec<(f64, f64)> {
        rows.iter().filter_map(|r| f(r).map(|v| (r.step as f64, v as f64))).collect()
    };
    use plotters::style::RGBColor;
    let mut all = vec![
        Series { label: "L_diff arm", points: series(|r| Some(r.arm)), color: RGBColor(30, 90, 200) },
        Series { label: "L_diff quad", points: series(|r| Some(r.base)), color: RGBColor(30, 160, 60) },
        Series { label: "L_coord", points: series(|r| Some(r.coord)), color: RGBColor(200, 120, 0) },
        Series { label: "L_tot", points: series(|r| Some(r.total)), color: RGBColor(0, 0, 0) },
        Series { label: "L_tot validation (EMA)", points: series(|r| r.val_total), color: RGBColor(200, 30, 30) },
    ];
    if rows.iter().any(|r| r.scene_aux != 0.0) {
        all.push(Series {
            label: "L_scene_aux arm",
            points: series(|r| Some(r.scene_aux)),
            color: RGBColor(140, 60, 160),
        });
    }
    loss_png(path, &format!("{task}: joint training losses"), &all)
}
