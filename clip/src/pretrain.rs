//! Contrastive pretraining (the CLIP objective) of a [`ClipModel`] on image-caption pairs, apart from the model
//! modules.
//!
//! - **Loss**: symmetric InfoNCE between the image features of a view and its caption's text features, with
//!   the model's learnable `logit_scale` (clamped to `[0, ln 100]` after every step, as CLIP does).
//! - **Identical captions are not negatives**: the captions of a batch are de-duplicated before the text tower,
//!   so each image has exactly one positive column (its caption) and each caption row has every image that
//!   carries it as positives, with a uniform target over them (see [`clip_loss`]). Simulator captions repeat
//!   a lot; treating a copy of one's own caption as a negative would push identical texts apart. It also runs
//!   the text tower only once per distinct caption.
//! - **Training forward**: the model is rebuilt from the `VarMap`'s variables every step. [`ClipModel::new`]
//!   fuses q/k/v into one weight and stores linears transposed (copies), so a model built once would never
//!   see the optimizer's updates; rebuilt from the variables, those copies are tracked ops on them and
//!   gradients flow back to each variable. For the small model the rebuild copies ~4 M encoder weights per
//!   step, little next to the step itself. A model built before a step is a stale mixture (its linears old, its
//!   LayerNorms and embeddings updated in place; tested).
//! - **Optimizer**: AdamW, weight decay on matrices only (not on biases, LayerNorm gains, embeddings or
//!   `logit_scale`), linear warm-up then cosine decay; batches drawn from a seeded permutation.

use std::time::Instant;

use anyhow::{bail, ensure, Result};
use candle_core::{DType, Device, Tensor, Var, D};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};

use crate::config::ClipConfig;
use crate::features::unit;
use crate::model::ClipModel;
use crate::tokenizer::ClipTokenizer;

/// CLIP's cap on the logit scale: `exp(logit_scale) <= 100`.
pub const MAX_LOGIT_SCALE: f64 = 4.605_170_185_988_092;

/// Image-caption pairs: every image has one caption, captions are shared between images.
#[derive(Debug, Clone)]
pub struct PairData {
    /// Preprocessed images `[N, 3, S, S]` (f32, normalised as [`crate::preprocess`]).
    pub images: Tensor,
    /// For each image, its caption's index in `captions`.
    pub caption_of: Vec<usize>,
    /// The distinct captions.
    pub captions: Vec<String>,
}

impl PairData {
    pub fn len(&self) -> usize {
        self.caption_of.len()
    }

    pub fn is_empty(&self) -> bool {
        self.caption_of.is_empty()
    }

    fn check(&self) -> Result<()> {
        let n = self.images.dim(0)?;
        ensure!(n == self.caption_of.len(), "PairData: {n} images but {} caption indices", self.caption_of.len());
        if let Some(bad) = self.caption_of.iter().find(|&&c| c >= self.captions.len()) {
            bail!("PairData: caption index {bad} outside the {} captions", self.captions.len());
        }
        Ok(())
    }
}

#[derive(Debug, Clone)]
pub struct PretrainOptions {
    pub steps: usize,
    pub batch_size: usize,
    /// Peak learning rate (after warm-up).
    pub lr: f64,
    pub weight_decay: f64,
    pub warmup_steps: usize,
    pub seed: u64,
    /// Show a progress bar (off in tests).
    pub progress: bool,
}

impl Default for PretrainOptions {
    fn default() -> Self {
        Self { steps: 1000, batch_size: 128, lr: 5e-4, weight_decay: 0.1, warmup_steps: 50, seed: 0, progress: true }
    }
}

/// What a run did: per step the loss and `exp(logit_scale)`.
#[derive(Debug, Clone)]
pub struct PretrainReport {
    pub losses: Vec<f32>,
    pub logit_scales: Vec<f32>,
    pub wall_s: f64,
}

impl PretrainReport {
    /// Mean loss of the last `n` steps (fewer if the run was shorter).
    pub fn tail_loss(&self, n: usize) -> f32 {
        let tail = &self.losses[self.losses.len().saturating_sub(n.max(1))..];
        tail.iter().sum::<f32>() / tail.len().max(1) as f32
    }
}

/// Symmetric InfoNCE for a batch whose captions were de-duplicated.
///
/// `image_features [B, P]`, `text_features [U, P]` (the batch's distinct captions), `caption_of[i] < U` the
/// caption of image `i` (every caption used at least once), `logit_scale` a scalar log scale. With
/// `logits = exp(logit_scale) * cos(image_i, text_u)`: the image->text term is the cross-entropy of each row
/// against its caption; the text->image term is, for each caption, the cross-entropy of its column against
/// the uniform distribution over the images carrying it. The loss is their mean. With all captions distinct
/// this is CLIP's loss. A caption carried by `n` images cannot score below the entropy `ln n` of its target,
/// so a perfect model's loss is `sum_u ln(n_u) / (2U)`, not 0 (the gradients are those of the KL divergence).
pub fn clip_loss(
    image_features: &Tensor,
    text_features: &Tensor,
    caption_of: &[usize],
    logit_scale: &Tensor,
) -> Result<Tensor> {
    let (b, _) = image_features.dims2()?;
    let (u, _) = text_features.dims2()?;
    ensure!(caption_of.len() == b, "clip_loss: {b} images but {} caption indices", caption_of.len());
    let mut counts = vec![0f32; u];
    for &c in caption_of {
        ensure!(c < u, "clip_loss: caption index {c} outside the {u} text rows");
        counts[c] += 1.0;
    }
    if let Some(unused) = counts.iter().position(|&n| n == 0.0) {
        bail!("clip_loss: text row {unused} is the caption of no image (de-duplicate the batch's captions)");
    }
    let device = image_features.device();
    let logits = unit(image_features)?.matmul(&unit(text_features)?.t()?)?.broadcast_mul(&logit_scale.exp()?)?;
    // Targets [B, U]: one-hot rows; the text->image side reads its columns, normalised by their counts.
    let mut onehot = vec![0f32; b * u];
    for (i, &c) in caption_of.iter().enumerate() {
        onehot[i * u + c] = 1.0;
    }
    let onehot = Tensor::from_vec(onehot, (b, u), device)?;
    let i2t =
        (candle_nn::ops::log_softmax(&logits, D::Minus1)? * &onehot)?.sum_all()?.neg()?.affine(1.0 / b as f64, 0.0)?;
    let per_caption = Tensor::from_vec(counts, (u, 1), device)?;
    let t2i_targets = onehot.t()?.broadcast_div(&per_caption)?;
    let t2i = (candle_nn::ops::log_softmax(&logits.t()?, D::Minus1)? * t2i_targets)?
        .sum_all()?
        .neg()?
        .affine(1.0 / u as f64, 0.0)?;
    Ok(((i2t + t2i)? * 0.5)?)
}

/// The batch's distinct captions (in first-seen order) and each image's index among them.
pub fn dedup_captions(captions: &[usize]) -> (Vec<usize>, Vec<usize>) {
    let mut distinct = Vec::new();
    let local = captions
        .iter()
        .map(|c| match distinct.iter().position(|d| d == c) {
            Some(i) => i,
            None => {
                distinct.push(*c);
                distinct.len() - 1
            }
        })
        .collect();
    (distinct, local)
}

/// Variables that get weight decay: the matrices of linear layers and the patch convolution (not biases,
/// LayerNorm parameters, embeddings, the class token or `logit_scale`).
fn decays(name: &str, var: &Var) -> bool {
    (name.ends_with(".weight") && var.rank() >= 2 && !name.contains("embedding.weight"))
        || name.contains("patch_embedding")
}

/// Learning rate at `step` (0-based): linear warm-up to `lr`, then cosine to 0.
pub fn learning_rate(opts: &PretrainOptions, step: usize) -> f64 {
    if step < opts.warmup_steps {
        return opts.lr * (step + 1) as f64 / opts.warmup_steps as f64;
    }
    let span = opts.steps.saturating_sub(opts.warmup_steps).max(1) as f64;
    let t = ((step - opts.warmup_steps) as f64 / span).min(1.0);
    opts.lr * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())
}

/// Trains the CLIP whose variables `varmap` holds (created by [`ClipModel::new`] on a `VarMap` builder, or
/// loaded into one) on `data` for `opts.steps` steps.
pub fn pretrain(
    varmap: &VarMap,
    cfg: &ClipConfig,
    data: &PairData,
    tok: &ClipTokenizer,
    opts: &PretrainOptions,
) -> Result<PretrainReport> {
    data.check()?;
    ensure!(!data.is_empty(), "pretrain: no image-caption pairs");
    ensure!(opts.batch_size >= 2, "pretrain: batch_size {} < 2 has no negatives", opts.batch_size);
    let device = data.images.device().clone();
    let started = Instant::now();
    // Token ids of every caption once; batches select their rows.
    let texts: Vec<&str> = data.captions.iter().map(String::as_str).collect();
    let all_ids = tok.encode_batch(&texts, cfg.text.max_position_embeddings, &device)?;
    // Create the variables (if new) so the optimizers can be built.
    ClipModel::new(VarBuilder::from_varmap(varmap, DType::F32, &device), cfg)?;
    let (mut decayed, mut plain) = (Vec::new(), Vec::new());
    {
        let vars = varmap.data().lock().expect("VarMap lock");
        let mut names: Vec<&String> = vars.keys().collect();
        names.sort();
        for name in names {
            let var = vars[name].clone();
            if decays(name, &var) {
                decayed.push(var)
            } else {
                plain.push(var)
            }
        }
    }
    let logit_scale = varmap.data().lock().expect("VarMap lock").get("logit_scale").cloned();
    let logit_scale = logit_scale.ok_or_else(|| anyhow::anyhow!("pretrain: the VarMap has no logit_scale"))?;
    let params = |wd| ParamsAdamW { lr: opts.lr, weight_decay: wd, ..Default::default() };
    let mut opt_decay = AdamW::new(decayed, params(opts.weight_decay))?;
    let mut opt_plain = AdamW::new(plain, params(0.0))?;

    let n = data.len();
    let batch = opts.batch_size.min(n);
    let mut rng = StdRng::seed_from_u64(opts.seed);
    let mut order: Vec<usize> = (0..n).collect();
    let mut cursor = n; // reshuffle on the first step
    let bar = if opts.progress {
        let bar = indicatif::ProgressBar::new(opts.steps as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template("pretrain-clip [{bar:30}] {pos}/{len} steps, {msg} ({eta} left)")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
        bar
    } else {
        indicatif::ProgressBar::hidden()
    };
    let mut report = PretrainReport { losses: Vec::new(), logit_scales: Vec::new(), wall_s: 0.0 };
    for step in 0..opts.steps {
        if cursor + batch > n {
            order.shuffle(&mut rng);
            cursor = 0;
        }
        let picked = &order[cursor..cursor + batch];
        cursor += batch;
        let captions: Vec<usize> = picked.iter().map(|&i| data.caption_of[i]).collect();
        let (distinct, local) = dedup_captions(&captions);
        let image_idx = Tensor::from_vec(picked.iter().map(|&i| i as u32).collect::<Vec<_>>(), batch, &device)?;
        let text_idx =
            Tensor::from_vec(distinct.iter().map(|&i| i as u32).collect::<Vec<_>>(), distinct.len(), &device)?;
        // Rebuilt from the variables every step (module doc): the fused q/k/v weight follows the updates.
        let model = ClipModel::new(VarBuilder::from_varmap(varmap, DType::F32, &device), cfg)?;
        let img = model.image_features(&data.images.index_select(&image_idx, 0)?)?;
        let txt = model.text_features(&all_ids.index_select(&text_idx, 0)?)?;
        let loss = clip_loss(&img, &txt, &local, model.logit_scale())?;
        let lr = learning_rate(opts, step);
        opt_decay.set_learning_rate(lr);
        opt_plain.set_learning_rate(lr);
        let grads = loss.backward()?;
        opt_decay.step(&grads)?;
        opt_plain.step(&grads)?;
        logit_scale.set(&logit_scale.as_tensor().clamp(0.0, MAX_LOGIT_SCALE)?)?;
        let loss: f32 = loss.to_scalar()?;
        ensure!(loss.is_finite(), "pretrain: loss became {loss} at step {step}");
        let scale: f32 = logit_scale.as_tensor().exp()?.to_scalar()?;
        report.losses.push(loss);
        report.logit_scales.push(scale);
        let message = format!("loss {:.3}, scale {scale:.1}, {} captions/batch", report.tail_loss(20), distinct.len());
        // Without a terminal (a background run's log) the bar is hidden: log a line every 5% instead.
        if opts.progress && bar.is_hidden() && (step + 1) % (opts.steps / 20).max(1) == 0 {
            eprintln!(
                "pretrain-clip step {}/{}: {message} ({:.0} s)",
                step + 1,
                opts.steps,
                started.elapsed().as_secs_f64()
            );
        }
        bar.set_message(message);
        bar.inc(1);
    }
    bar.finish_and_clear();
    report.wall_s = started.elapsed().as_secs_f64();
    Ok(report)
}

/// A fresh `VarMap` holding a randomly initialised CLIP of `cfg`, drawn from `seed` (candle's CPU generator
/// cannot be seeded, so every random variable is re-drawn from a seeded generator in name order, from the
/// distribution [`ClipModel::new`] initialises it with: N(0, 0.02) token / position embeddings, N(0, d^-1/2)
/// class token, PyTorch's uniform +-1/sqrt(fan_in) for linear and patch weights and their biases; constant
/// variables (LayerNorm, `logit_scale`) stay).
pub fn init_varmap(cfg: &ClipConfig, seed: u64, device: &Device) -> Result<VarMap> {
    let varmap = VarMap::new();
    ClipModel::new(VarBuilder::from_varmap(&varmap, DType::F32, device), cfg)?;
    {
        let data = varmap.data().lock().expect("VarMap lock");
        let mut names: Vec<&String> = data.keys().collect();
        names.sort();
        let mut rng = StdRng::seed_from_u64(seed ^ 0xC11F_5EED);
        for name in names {
            let var = &data[name];
            let values: Vec<f32> = var.as_tensor().flatten_all()?.to_vec1()?;
            if values.iter().all(|&v| v == values[0]) {
                continue;
            }
            let fresh = if name.ends_with("class_embedding") {
                (falcon_kernels::random::randn(&mut rng, var.shape(), device)? / (values.len() as f64).sqrt())?
            } else if name.ends_with("token_embedding.weight") || name.ends_with("position_embedding.weight") {
                (falcon_kernels::random::randn(&mut rng, var.shape(), device)? * 0.02)?
            } else {
                // A weight [out, in..] or its bias: the fan-in of the weight.
                let weight = name.strip_suffix("bias").map(|stem| format!("{stem}weight"));
                let dims = weight.as_ref().and_then(|w| data.get(w)).map_or(var.dims().to_vec(), |w| w.dims().to_vec());
                let fan_in: usize = if dims.len() >= 2 { dims[1..].iter().product() } else { dims[0] };
                let bound = 1.0 / (fan_in.max(1) as f32).sqrt();
                let v: Vec<f32> = (0..values.len()).map(|_| rng.random_range(-bound..bound)).collect();
                Tensor::from_vec(v, var.shape(), device)?
            };
            var.set(&fresh)?;
        }
    }
    Ok(varmap)
}
