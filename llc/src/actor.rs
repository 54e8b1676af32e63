//! The controller's actor: an MLP over the normalised observation, the network PPO trains and the runtime
//! runs. A checkpoint is a directory with `llc.json` (layout, sizes and the settings it was trained with) and
//! `model.safetensors` (`obs_norm.mean`, `obs_norm.var`, `layers.{i}.weight`, `layers.{i}.bias`).

use std::collections::HashMap;
use std::path::Path;

use anyhow::{bail, ensure, Context};
use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{Linear, VarBuilder};
use falcon_common::msg::LEG_JOINTS;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::OBS_DIM;

pub const META_FILE: &str = "llc.json";
pub const WEIGHTS_FILE: &str = "model.safetensors";
const FORMAT: &str = "falcon-llc-actor";
/// Normalised observations are clipped to +-this (a far outlier must not saturate the network).
pub const OBS_CLIP: f32 = 10.0;
/// Added to the variance before its square root (the trainer normalises the same way).
pub const NORM_EPS: f64 = 1e-8;

/// What the actor reads and how big it is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActorSpec {
    /// Whether the observation ends with the previous (clipped) action: `s_LLC` (35) + 12.
    pub last_action: bool,
    /// Hidden layer widths (ELU between layers, linear output).
    pub hidden: Vec<usize>,
}

impl ActorSpec {
    pub fn obs_dim(&self) -> usize {
        OBS_DIM + if self.last_action { LEG_JOINTS } else { 0 }
    }

    /// (in, out) of every linear layer.
    pub fn layer_dims(&self) -> Vec<(usize, usize)> {
        let mut dims = Vec::new();
        let mut input = self.obs_dim();
        for &h in self.hidden.iter().chain([LEG_JOINTS].iter()) {
            dims.push((input, h));
            input = h;
        }
        dims
    }
}

/// The settings the actions mean something under: a checkpoint runs only with these.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainedWith {
    pub policy_hz: f64,
    pub kp: f32,
    pub kd: f32,
    pub action_scale: f32,
    pub action_clip: f32,
    pub default_joint_offsets: [f32; LEG_JOINTS],
}

/// `llc.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActorMeta {
    pub format: String,
    pub spec: ActorSpec,
    pub trained_with: TrainedWith,
    /// SHA-256 of `model.safetensors`.
    pub weights_sha256: String,
    /// How it was made (command line, steps, time); free-form for the record.
    #[serde(default)]
    pub training: serde_json::Value,
}

/// The MLP with its observation normaliser.
pub struct Actor {
    spec: ActorSpec,
    mean: Tensor,
    inv_std: Tensor,
    layers: Vec<Linear>,
}

impl Actor {
    /// Builds the network from `vb` (a trainer's `VarMap`, or loaded tensors).
    pub fn new(vb: VarBuilder, spec: &ActorSpec) -> anyhow::Result<Self> {
        let d = spec.obs_dim();
        let mean = vb.get_with_hints(d, "obs_norm.mean", candle_nn::Init::Const(0.0))?;
        let var = vb.get_with_hints(d, "obs_norm.var", candle_nn::Init::Const(1.0))?;
        let inv_std = (var + NORM_EPS)?.sqrt()?.recip()?;
        let layers = spec
            .layer_dims()
            .iter()
            .enumerate()
            .map(|(i, &(input, output))| candle_nn::linear(input, output, vb.pp(format!("layers.{i}"))))
            .collect::<candle_core::Result<Vec<_>>>()?;
        Ok(Self { spec: spec.clone(), mean, inv_std, layers })
    }

    pub fn spec(&self) -> &ActorSpec {
        &self.spec
    }

    /// Actions for a batch of raw observations `[n, obs_dim]`.
    pub fn forward(&self, obs: &Tensor) -> candle_core::Result<Tensor> {
        let mut x = obs.broadcast_sub(&self.mean)?.broadcast_mul(&self.inv_std)?.clamp(-OBS_CLIP, OBS_CLIP)?;
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(&x)?;
            if i < last {
                x = x.elu(1.0)?;
            }
        }
        Ok(x)
    }

    /// One observation to one action.
    pub fn act(&self, obs: &[f32]) -> anyhow::Result<[f32; LEG_JOINTS]> {
        ensure!(
            obs.len() == self.spec.obs_dim(),
            "observation has {} values, the actor takes {}",
            obs.len(),
            self.spec.obs_dim()
        );
        let x = Tensor::from_slice(obs, (1, obs.len()), &Device::Cpu)?;
        let y: Vec<f32> = self.forward(&x)?.flatten_all()?.to_vec1()?;
        let mut out = [0.0; LEG_JOINTS];
        out.copy_from_slice(&y);
        Ok(out)
    }
}

/// A loaded checkpoint: the actor and what it was trained with.
pub struct ActorCheckpoint {
    pub actor: Actor,
    pub meta: ActorMeta,
}

impl ActorCheckpoint {
    /// Loads `dir`, refusing (by name) a missing or extra tensor, a tensor of the wrong shape, weights that do
    /// not match their recorded hash, and metadata of another format.
    pub fn load(dir: &Path) -> anyhow::Result<Self> {
        let meta_path = dir.join(META_FILE);
        let text = std::fs::read_to_string(&meta_path)
            .with_context(|| format!("reading the controller checkpoint {}", meta_path.display()))?;
        let meta: ActorMeta =
            serde_json::from_str(&text).with_context(|| format!("controller checkpoint {}", meta_path.display()))?;
        ensure!(
            meta.format == FORMAT,
            "{}: `format` is `{}`, not a low-level controller checkpoint (`{FORMAT}`)",
            meta_path.display(),
            meta.format
        );
        let weights_path = dir.join(WEIGHTS_FILE);
        let bytes = std::fs::read(&weights_path).with_context(|| format!("reading {}", weights_path.display()))?;
        let digest = hex(&Sha256::digest(&bytes));
        ensure!(
            digest == meta.weights_sha256,
            "{}: weights hash {digest} differs from `weights_sha256` {} in {META_FILE} (changed or mixed-up files)",
            weights_path.display(),
            meta.weights_sha256
        );
        let tensors = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)
            .with_context(|| format!("parsing {}", weights_path.display()))?;
        check_tensors(&tensors, &meta.spec).with_context(|| format!("controller checkpoint {}", dir.display()))?;
        let tensors: HashMap<String, Tensor> =
            tensors.into_iter().map(|(k, t)| Ok((k, t.to_dtype(DType::F32)?))).collect::<candle_core::Result<_>>()?;
        let vb = VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu);
        let actor = Actor::new(vb, &meta.spec)?;
        Ok(Self { actor, meta })
    }

    /// Writes `dir` from a trainer's variables (named as [`Actor::new`] names them).
    pub fn save(
        dir: &Path,
        varmap: &candle_nn::VarMap,
        spec: &ActorSpec,
        trained_with: &TrainedWith,
        training: serde_json::Value,
    ) -> anyhow::Result<ActorMeta> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let weights_path = dir.join(WEIGHTS_FILE);
        // Write beside and rename: a crash mid-save never leaves a half-written checkpoint.
        let tmp = dir.join(format!("{WEIGHTS_FILE}.partial"));
        varmap.save(&tmp).with_context(|| format!("writing {}", tmp.display()))?;
        std::fs::rename(&tmp, &weights_path)?;
        let digest = hex(&Sha256::digest(std::fs::read(&weights_path)?));
        let meta = ActorMeta {
            format: FORMAT.into(),
            spec: spec.clone(),
            trained_with: trained_with.clone(),
            weights_sha256: digest,
            training,
        };
        let meta_tmp = dir.join(format!("{META_FILE}.partial"));
        std::fs::write(&meta_tmp, serde_json::to_string_pretty(&meta)?)?;
        std::fs::rename(&meta_tmp, dir.join(META_FILE))?;
        Ok(meta)
    }

    /// Content hash of the checkpoint (its weights), first 16 hex digits, for status lines.
    pub fn hash(&self) -> &str {
        &self.meta.weights_sha256[..16.min(self.meta.weights_sha256.len())]
    }
}

fn check_tensors(tensors: &HashMap<String, Tensor>, spec: &ActorSpec) -> anyhow::Result<()> {
    let mut expected: Vec<(String, Vec<usize>)> =
        vec![("obs_norm.mean".into(), vec![spec.obs_dim()]), ("obs_norm.var".into(), vec![spec.obs_dim()])];
    for (i, (input, output)) in spec.layer_dims().into_iter().enumerate() {
        expected.push((format!("layers.{i}.weight"), vec![output, input]));
        expected.push((format!("layers.{i}.bias"), vec![output]));
    }
    for (name, shape) in &expected {
        let Some(t) = tensors.get(name) else { bail!("tensor `{name}` is missing (expected shape {shape:?})") };
        if t.dims() != shape.as_slice() {
            bail!("tensor `{name}` has shape {:?}, the spec in {META_FILE} needs {shape:?}", t.dims());
        }
    }
    let mut extra: Vec<&String> = tensors.keys().filter(|k| !expected.iter().any(|(n, _)| n == *k)).collect();
    extra.sort();
    if let Some(name) = extra.first() {
        bail!("tensor `{name}` is not part of the actor {META_FILE} describes ({} unexpected)", extra.len());
    }
    Ok(())
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}
