//! Writing a model folder the loader ([`crate::ClipModel::load`]) and Hugging Face read: `config.json` (HF
//! `CLIPModel` keys) and `model.safetensors` with HF variable names, stored as f16 (half the size; the loader
//! reads any float dtype as f32).

use std::collections::HashMap;
use std::path::Path;

use anyhow::{bail, Context, Result};
use candle_core::{DType, Tensor};
use candle_nn::{VarBuilder, VarMap};

use crate::config::ClipConfig;
use crate::model::ClipModel;

/// Writes `dir/config.json` and `dir/model.safetensors` (f16) from a `VarMap` holding a [`ClipModel`]'s
/// variables (as [`ClipModel::new`] names them). The variables are checked first by building the model from
/// them, so a folder that would not load is never written.
pub fn save_model_folder(dir: &Path, cfg: &ClipConfig, varmap: &VarMap) -> Result<()> {
    let device = {
        let data = varmap.data().lock().expect("VarMap lock");
        match data.values().next() {
            Some(v) => v.device().clone(),
            None => bail!("save_model_folder: the VarMap is empty"),
        }
    };
    ClipModel::new(VarBuilder::from_varmap(varmap, DType::F32, &device), cfg)
        .context("save_model_folder: the VarMap does not hold this config's CLIP")?;
    let tensors: HashMap<String, Tensor> = {
        let data = varmap.data().lock().expect("VarMap lock");
        data.iter()
            .map(|(name, var)| Ok((name.clone(), var.as_tensor().detach().to_dtype(DType::F16)?)))
            .collect::<candle_core::Result<_>>()?
    };
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let config = serde_json::to_string_pretty(&cfg.to_hf_json())?;
    std::fs::write(dir.join("config.json"), config + "\n")
        .with_context(|| format!("writing {}", dir.join("config.json").display()))?;
    let weights = dir.join("model.safetensors");
    candle_core::safetensors::save(&tensors, &weights).with_context(|| format!("writing {}", weights.display()))?;
    Ok(())
}
