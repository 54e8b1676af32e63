//! Coordinator checkpoints: a directory with `coordinator.json` (model config, the task it was trained for,
//! the frozen CLIP it reads and that model's weight digest, proprioception statistics, training record, SHA-256
//! of the weights) and `model.safetensors` (the adapter). Loadable only by the coordinator: the file names and
//! the `kind` field differ from a policy checkpoint's, and each loader refuses the other's directory.
//!
//! The content hash is the SHA-256 of `coordinator.json` (which carries the weights' digest); every `z_t`
//! carries it and each agent compares it with the hash its policy was trained with.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, ensure, Context};
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use falcon_policy::checkpoint::{check_tensors, serialize_tensors, sha256_hex, write_atomic, TrainingRecord};
use falcon_policy::dataset::Normalizer;
use falcon_tasks::Task;
use serde::{Deserialize, Serialize};

use super::adapter::Adapter;
use super::config::{CoordinatorConfig, PROPRIO_DIM};

pub const COORDINATOR_FORMAT: u32 = 1;
pub const META_FILE: &str = "coordinator.json";
pub const WEIGHTS_FILE: &str = "model.safetensors";
pub const KIND: &str = "falcon-coordinator";

/// One language-defined phase as trained (a copy of the task file's).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhasePrompts {
    pub name: String,
    pub ongoing: String,
    pub done: String,
}

/// The task the coordinator was trained for: its instruction and phase prompts are model inputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskPrompts {
    pub id: String,
    pub instruction: String,
    pub phases: Vec<PhasePrompts>,
}

impl TaskPrompts {
    pub fn of(task: &Task) -> Self {
        Self {
            id: task.id.clone(),
            instruction: task.instruction.clone(),
            phases: task
                .phases
                .iter()
                .map(|p| PhasePrompts { name: p.name.clone(), ongoing: p.ongoing.clone(), done: p.done.clone() })
                .collect(),
        }
    }

    /// Refuses a task whose instruction or prompts differ from the trained ones, naming the first difference.
    pub fn check_matches(&self, task: &Task) -> anyhow::Result<()> {
        let other = Self::of(task);
        ensure!(other.id == self.id, "the checkpoint was trained for task `{}`, not `{}`", self.id, other.id);
        ensure!(
            other.instruction == self.instruction,
            "task `{}`: the instruction differs from the one the checkpoint was trained with (\"{}\")",
            self.id,
            self.instruction
        );
        ensure!(
            other.phases == self.phases,
            "task `{}`: the phases or their prompts differ from the ones the checkpoint was trained with",
            self.id
        );
        Ok(())
    }
}

/// Which frozen CLIP the adapter was trained on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClipReference {
    /// The CLIP model folder, relative to the checkpoint directory (or absolute, for a model kept elsewhere).
    pub path: PathBuf,
    /// SHA-256 of its `model.safetensors`: a coordinator never runs on another CLIP than it was trained on.
    pub weights_sha256: String,
    /// `exp(logit_scale)` of that model, what the phase head scales cosines by unless `phase.logit_scale` is set.
    pub logit_scale: f32,
}

/// `coordinator.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CoordinatorMeta {
    pub kind: String,
    pub format: u32,
    pub config: CoordinatorConfig,
    pub task: TaskPrompts,
    pub clip: ClipReference,
    /// Min-max statistics of the adapter's proprioception input (arm end effector + gripper, base state).
    pub proprio_stats: Normalizer,
    pub training: TrainingRecord,
    pub weights_sha256: String,
}

impl CoordinatorMeta {
    pub fn validate(&self) -> anyhow::Result<()> {
        ensure!(self.kind == KIND, "`kind` is `{}`, a coordinator checkpoint has `{KIND}`", self.kind);
        ensure!(
            self.format == COORDINATOR_FORMAT,
            "`format`: {} is not supported (this build reads {COORDINATOR_FORMAT})",
            self.format
        );
        self.config.validate()?;
        ensure!(!self.task.phases.is_empty(), "`task.phases` is empty");
        ensure!(
            self.task.phases.len() <= falcon_common::msg::MAX_PHASES,
            "`task.phases` has {} phases, z_t carries at most {}",
            self.task.phases.len(),
            falcon_common::msg::MAX_PHASES
        );
        ensure!(
            self.proprio_stats.dim() == PROPRIO_DIM,
            "`proprio_stats` has {} dimensions, the adapter reads {PROPRIO_DIM}",
            self.proprio_stats.dim()
        );
        ensure!(
            self.clip.logit_scale.is_finite() && self.clip.logit_scale > 0.0,
            "`clip.logit_scale` must be positive"
        );
        for (field, digest) in
            [("weights_sha256", &self.weights_sha256), ("clip.weights_sha256", &self.clip.weights_sha256)]
        {
            ensure!(
                digest.len() == 64 && digest.chars().all(|c| c.is_ascii_hexdigit()),
                "`{field}` is not a SHA-256 hex digest"
            );
        }
        Ok(())
    }

    /// Width of the `z_t` this coordinator publishes.
    pub fn latent_dim(&self) -> usize {
        self.config.latent_dim(self.task.phases.len())
    }

    /// The scale the phase head multiplies cosines by.
    pub fn phase_logit_scale(&self) -> f32 {
        self.config.phase.logit_scale.unwrap_or(self.clip.logit_scale)
    }
}

/// A loaded, verified checkpoint.
pub struct CoordinatorCheckpoint {
    pub dir: PathBuf,
    pub meta: CoordinatorMeta,
    /// SHA-256 of `coordinator.json`.
    pub hash: String,
    pub adapter: Adapter,
}

impl CoordinatorCheckpoint {
    pub fn load(dir: &Path, device: &Device) -> anyhow::Result<Self> {
        let meta_path = dir.join(META_FILE);
        if !meta_path.is_file() && dir.join(falcon_policy::checkpoint::META_FILE).is_file() {
            bail!("{} is a policy checkpoint, not a coordinator checkpoint (it has no {META_FILE})", dir.display());
        }
        let bytes = std::fs::read(&meta_path).with_context(|| {
            format!("cannot read {} (is {} a coordinator checkpoint?)", meta_path.display(), dir.display())
        })?;
        let meta: CoordinatorMeta = serde_json::from_slice(&bytes)
            .with_context(|| format!("{} is not a valid coordinator checkpoint", meta_path.display()))?;
        meta.validate().with_context(|| format!("{} refused", meta_path.display()))?;
        let weights_path = dir.join(WEIGHTS_FILE);
        let weights =
            std::fs::read(&weights_path).with_context(|| format!("cannot read {}", weights_path.display()))?;
        let digest = sha256_hex(&weights);
        ensure!(
            digest == meta.weights_sha256,
            "{} does not match `weights_sha256` in {META_FILE} ({} vs {}): the file was changed or is corrupt",
            weights_path.display(),
            &digest[..12],
            &meta.weights_sha256[..12]
        );
        let tensors = candle_core::safetensors::load_buffer(&weights, device)
            .with_context(|| format!("{} is not a safetensors file", weights_path.display()))?;
        let adapter = build_checked(&meta.config, tensors, device)
            .with_context(|| format!("{} does not fit `config` in {META_FILE}", weights_path.display()))?;
        Ok(Self { dir: dir.to_path_buf(), hash: sha256_hex(&bytes), meta, adapter })
    }

    /// The CLIP folder this checkpoint reads (its `clip.path`, relative to the checkpoint directory).
    pub fn clip_dir(&self) -> PathBuf {
        self.dir.join(&self.meta.clip.path)
    }

    /// Writes `weights` (the adapter's variables) and `meta` (its `weights_sha256`, `kind` and `format` are
    /// filled in) atomically per file. Returns the content hash.
    pub fn save(dir: &Path, mut meta: CoordinatorMeta, weights: &HashMap<String, Tensor>) -> anyhow::Result<String> {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let bytes = serialize_tensors(weights)?;
        meta.weights_sha256 = sha256_hex(&bytes);
        meta.kind = KIND.to_string();
        meta.format = COORDINATOR_FORMAT;
        meta.validate()?;
        let json = serde_json::to_vec_pretty(&meta)?;
        write_atomic(&dir.join(WEIGHTS_FILE), &bytes)?;
        write_atomic(&dir.join(META_FILE), &json)?;
        Ok(sha256_hex(&json))
    }
}

/// A fresh adapter and its variables (for training).
pub fn init_adapter(cfg: &CoordinatorConfig, device: &Device) -> anyhow::Result<(VarMap, Adapter)> {
    let varmap = VarMap::new();
    let adapter = Adapter::new(VarBuilder::from_varmap(&varmap, DType::F32, device), &cfg.adapter)?;
    Ok((varmap, adapter))
}

/// Builds the adapter from `tensors`, refusing missing, extra or mis-shaped variables by name.
fn build_checked(
    cfg: &CoordinatorConfig,
    tensors: HashMap<String, Tensor>,
    device: &Device,
) -> anyhow::Result<Adapter> {
    let (expected, _) = init_adapter(cfg, device)?;
    check_tensors(&expected, &tensors)?;
    Ok(Adapter::new(VarBuilder::from_tensors(tensors, DType::F32, device), &cfg.adapter)?)
}
