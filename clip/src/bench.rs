//! ViT-B/32 image-feature timing, ours against candle-transformers' CLIP on the same random weights, for
//! `falcon bench kernels` and the `clip_timing` test.

use std::collections::HashMap;

use anyhow::{bail, Result};
use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{VarBuilder, VarMap};
use candle_transformers::models::clip as ct;

use crate::config::{Activation, ClipConfig, EncoderConfig};
use crate::vision::ClipVisionTransformer;
use falcon_kernels::nn::Linear;
use falcon_kernels::timing::{median_ms, median_ms_interleaved};

/// candle-transformers' config for `cfg`. It hard-codes quick GELU and LayerNorm eps 1e-5, so other configs
/// are refused.
pub fn candle_transformers_config(cfg: &ClipConfig) -> Result<ct::ClipConfig> {
    for (name, e) in [("text", &cfg.text.encoder), ("vision", &cfg.vision.encoder)] {
        if e.hidden_act != Activation::QuickGelu || e.layer_norm_eps != 1e-5 {
            bail!("candle-transformers' CLIP only does quick_gelu with eps 1e-5 ({name} config differs)");
        }
    }
    let act = ct::text_model::Activation::QuickGelu;
    let e = |e: &EncoderConfig| (e.hidden_size, e.intermediate_size, e.num_hidden_layers, e.num_attention_heads);
    let (td, ti, tl, th) = e(&cfg.text.encoder);
    let (vd, vi, vl, vh) = e(&cfg.vision.encoder);
    Ok(ct::ClipConfig {
        text_config: ct::text_model::ClipTextConfig {
            vocab_size: cfg.text.vocab_size,
            embed_dim: td,
            activation: act,
            intermediate_size: ti,
            max_position_embeddings: cfg.text.max_position_embeddings,
            pad_with: None,
            num_hidden_layers: tl,
            num_attention_heads: th,
            projection_dim: cfg.projection_dim,
        },
        vision_config: ct::vision_model::ClipVisionConfig {
            embed_dim: vd,
            activation: act,
            intermediate_size: vi,
            num_hidden_layers: vl,
            num_attention_heads: vh,
            projection_dim: cfg.projection_dim,
            num_channels: cfg.vision.num_channels,
            image_size: cfg.vision.image_size,
            patch_size: cfg.vision.patch_size,
        },
        logit_scale_init_value: cfg.logit_scale_init as f32,
        image_size: cfg.vision.image_size,
    })
}

/// A builder over random weights that are plain tensors, not variables, as when the coordinator loads a frozen
/// model from safetensors: variables would make every op record its backward graph (about 10% slower here).
/// `build` creates the variables (PyTorch's initialisation) under the names it reads.
pub fn frozen_random_weights(
    dev: &Device,
    build: impl FnOnce(VarBuilder) -> candle_core::Result<()>,
) -> Result<VarBuilder<'static>> {
    Ok(frozen_random_weights_named(dev, build)?.0)
}

/// [`frozen_random_weights`], with every weight's name and number of values (parameter counts).
pub fn frozen_random_weights_named(
    dev: &Device,
    build: impl FnOnce(VarBuilder) -> candle_core::Result<()>,
) -> Result<(VarBuilder<'static>, Vec<(String, usize)>)> {
    let varmap = VarMap::new();
    build(VarBuilder::from_varmap(&varmap, DType::F32, dev))?;
    let weights: HashMap<String, Tensor> =
        varmap.data().lock().expect("varmap lock").iter().map(|(k, v)| (k.clone(), v.as_tensor().detach())).collect();
    let sizes = weights.iter().map(|(k, t)| (k.clone(), t.elem_count())).collect();
    Ok((VarBuilder::from_tensors(weights, DType::F32, dev), sizes))
}

/// ViT-B/32 image features of three 224x224 views on the CPU, ours and candle-transformers' on the same random
/// frozen weights; only the vision tower and its projection are built. Built once, timed as often as asked.
pub struct VitB32Bench {
    ours: ClipVisionTransformer,
    ours_proj: Linear,
    theirs: ct::vision_model::ClipVisionTransformer,
    theirs_proj: candle_nn::Linear,
    pixels: Tensor,
}

impl VitB32Bench {
    pub fn new() -> Result<Self> {
        falcon_kernels::allocator::tune_for_tensors();
        let dev = Device::Cpu;
        let cfg = ClipConfig::vit_b_32();
        let (d, p) = (cfg.vision.encoder.hidden_size, cfg.projection_dim);
        let vb = frozen_random_weights(&dev, |vb| {
            ClipVisionTransformer::new(vb.pp("vision_model"), &cfg.vision)?;
            Linear::new(vb.pp("visual_projection"), d, p, false)?;
            Ok(())
        })?;
        let ct_cfg = candle_transformers_config(&cfg)?;
        let s = cfg.vision.image_size;
        Ok(Self {
            ours: ClipVisionTransformer::new(vb.pp("vision_model"), &cfg.vision)?,
            ours_proj: Linear::new(vb.pp("visual_projection"), d, p, false)?,
            theirs: ct::vision_model::ClipVisionTransformer::new(vb.pp("vision_model"), &ct_cfg.vision_config)?,
            theirs_proj: candle_nn::linear_no_bias(d, p, vb.pp("visual_projection"))?,
            pixels: Tensor::randn(0f32, 1f32, (3, 3, s, s), &dev)?,
        })
    }

    fn run_ours(&self) -> Result<()> {
        self.ours_proj.forward(&self.ours.forward(&self.pixels)?.pooled)?;
        Ok(())
    }

    fn run_theirs(&self) -> Result<()> {
        self.theirs_proj.forward(&self.theirs.forward(&self.pixels)?)?;
        Ok(())
    }

    /// Median milliseconds of ours over `runs` runs after a warm-up, in the calling thread's kernel mode.
    pub fn ours_ms(&self, runs: usize) -> Result<f64> {
        median_ms(runs, || self.run_ours())
    }

    /// `(ours, candle_transformers)` median milliseconds, runs alternating, ours in the calling thread's
    /// kernel mode.
    pub fn both_ms(&self, runs: usize) -> Result<(f64, f64)> {
        let [ours, theirs] = median_ms_interleaved(runs, [&mut || self.run_ours(), &mut || self.run_theirs()])?;
        Ok((ours, theirs))
    }
}

/// [`VitB32Bench::both_ms`] on a fresh build.
pub fn vit_b32_three_view_forward_ms(runs: usize) -> Result<(f64, f64)> {
    VitB32Bench::new()?.both_ms(runs)
}
