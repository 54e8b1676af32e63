//! Conditional 1-D temporal U-Net (the CNN variant of Chi et al.'s Diffusion Policy).
//!
//! Sequence tensors are `[B, C, T]` inside; the public `forward` takes and returns `[B, T, action_dim]`.

use candle_core::{self as candle, DType, Module, Tensor};
use candle_nn::{linear, Linear, VarBuilder};
use falcon_kernels::nn::{Conv1d, GroupNorm};
use falcon_kernels::{film, mish};

use super::config::UnetConfig;

/// `conv1d -> GroupNorm -> Mish`, length preserving.
#[derive(Debug, Clone)]
pub struct Conv1dBlock {
    conv: Conv1d,
    norm: GroupNorm,
}

impl Conv1dBlock {
    pub fn new(vb: VarBuilder, c_in: usize, c_out: usize, kernel: usize, n_groups: usize) -> candle::Result<Self> {
        let conv = Conv1d::new(vb.pp("conv"), c_in, c_out, kernel, kernel / 2, 1)?;
        let norm = GroupNorm::new(vb.pp("norm"), n_groups, c_out, 1e-5)?;
        Ok(Self { conv, norm })
    }

    pub fn forward(&self, x: &Tensor) -> candle::Result<Tensor> {
        mish(&self.norm.forward(&self.conv.forward(x)?)?)
    }
}

/// Two [`Conv1dBlock`]s with FiLM between them: `cond -> Mish -> Linear -> (scale, bias)`,
/// `h = scale * h + bias`; residual through a 1x1 conv when the width changes.
#[derive(Debug, Clone)]
pub struct ConditionalResidualBlock1d {
    block0: Conv1dBlock,
    block1: Conv1dBlock,
    film: Linear,
    residual: Option<Conv1d>,
    c_out: usize,
}

impl ConditionalResidualBlock1d {
    pub fn new(
        vb: VarBuilder,
        c_in: usize,
        c_out: usize,
        cond_dim: usize,
        kernel: usize,
        n_groups: usize,
    ) -> candle::Result<Self> {
        let block0 = Conv1dBlock::new(vb.pp("block0"), c_in, c_out, kernel, n_groups)?;
        let block1 = Conv1dBlock::new(vb.pp("block1"), c_out, c_out, kernel, n_groups)?;
        let film = linear(cond_dim, 2 * c_out, vb.pp("film"))?;
        let residual = if c_in != c_out { Some(Conv1d::new(vb.pp("residual"), c_in, c_out, 1, 0, 1)?) } else { None };
        Ok(Self { block0, block1, film, residual, c_out })
    }

    /// `x [B, c_in, T]`, `cond [B, cond_dim]` (already Mish-activated) -> `[B, c_out, T]`.
    pub fn forward(&self, x: &Tensor, cond_act: &Tensor) -> candle::Result<Tensor> {
        let h = self.block0.forward(x)?;
        let scale_bias = self.film.forward(cond_act)?; // [B, 2 c_out]
        let scale = scale_bias.narrow(1, 0, self.c_out)?;
        let bias = scale_bias.narrow(1, self.c_out, self.c_out)?;
        let h = film(&h, &scale, &bias)?;
        let h = self.block1.forward(&h)?;
        match &self.residual {
            Some(r) => h + r.forward(x)?,
            None => h + x,
        }
    }
}

/// Sinusoidal embedding of the diffusion step: `[B]` -> `[B, dim]` (`sin` half then `cos` half).
pub fn sinusoidal_embedding(timesteps: &Tensor, dim: usize) -> candle::Result<Tensor> {
    let half = dim / 2;
    let scale = (10000f64).ln() / (half as f64 - 1.0);
    let freqs: Vec<f32> = (0..half).map(|i| (-(i as f64) * scale).exp() as f32).collect();
    let freqs = Tensor::from_vec(freqs, (1, half), timesteps.device())?;
    let t = timesteps.to_dtype(DType::F32)?.unsqueeze(1)?;
    let args = t.broadcast_mul(&freqs)?;
    Tensor::cat(&[args.sin()?, args.cos()?], 1)
}

#[derive(Debug, Clone)]
struct DownLevel {
    res0: ConditionalResidualBlock1d,
    res1: ConditionalResidualBlock1d,
    down: Option<Conv1d>,
}

#[derive(Debug, Clone)]
struct UpLevel {
    res0: ConditionalResidualBlock1d,
    res1: ConditionalResidualBlock1d,
    up: Upsample1d,
}

/// Doubles the horizon: nearest-neighbour repeat then a 3-tap conv. (Stands in for the reference design's
/// transposed conv, whose backward candle 0.11 lacks.)
#[derive(Debug, Clone)]
pub struct Upsample1d {
    conv: Conv1d,
}

impl Upsample1d {
    pub fn new(vb: VarBuilder, channels: usize) -> candle::Result<Self> {
        Ok(Self { conv: Conv1d::new(vb, channels, channels, 3, 1, 1)? })
    }

    pub fn forward(&self, x: &Tensor) -> candle::Result<Tensor> {
        let (b, c, t) = x.dims3()?;
        let x = x.unsqueeze(3)?.broadcast_as((b, c, t, 2))?.reshape((b, c, 2 * t))?;
        self.conv.forward(&x)
    }
}

/// The conditional U-Net: step embedding MLP, down path (two FiLM residual blocks and a stride-2 conv per
/// level), two mid blocks, up path with skip connections (nearest upsampling + conv), final conv.
#[derive(Debug, Clone)]
pub struct ConditionalUnet1d {
    step_dim: usize,
    step_fc0: Linear,
    step_fc1: Linear,
    downs: Vec<DownLevel>,
    mids: Vec<ConditionalResidualBlock1d>,
    ups: Vec<UpLevel>,
    final_block: Conv1dBlock,
    final_conv: Conv1d,
    global_cond_dim: usize,
}

impl ConditionalUnet1d {
    pub fn new(vb: VarBuilder, cfg: &UnetConfig, action_dim: usize, global_cond_dim: usize) -> candle::Result<Self> {
        let (k, g, dsed) = (cfg.kernel_size, cfg.n_groups, cfg.diffusion_step_embed_dim);
        let step_fc0 = linear(dsed, dsed * 4, vb.pp("step_mlp.fc0"))?;
        let step_fc1 = linear(dsed * 4, dsed, vb.pp("step_mlp.fc1"))?;
        let cond_dim = dsed + global_cond_dim;
        let mut dims = vec![action_dim];
        dims.extend_from_slice(&cfg.down_dims);
        let n = cfg.down_dims.len();
        let mut downs = Vec::with_capacity(n);
        for i in 0..n {
            let (c_in, c_out) = (dims[i], dims[i + 1]);
            let vb = vb.pp(format!("down.{i}"));
            let last = i + 1 == n;
            downs.push(DownLevel {
                res0: ConditionalResidualBlock1d::new(vb.pp("res0"), c_in, c_out, cond_dim, k, g)?,
                res1: ConditionalResidualBlock1d::new(vb.pp("res1"), c_out, c_out, cond_dim, k, g)?,
                down: if last { None } else { Some(Conv1d::new(vb.pp("downsample"), c_out, c_out, 3, 1, 2)?) },
            });
        }
        let mid_dim = *cfg.down_dims.last().expect("validated: down_dims not empty");
        let mids = (0..2)
            .map(|i| ConditionalResidualBlock1d::new(vb.pp(format!("mid.{i}")), mid_dim, mid_dim, cond_dim, k, g))
            .collect::<candle::Result<Vec<_>>>()?;
        let mut ups = Vec::with_capacity(n.saturating_sub(1));
        // Up levels mirror down levels 1..n in reverse: (c_in = dims[i], c_out = dims[i+1]) for i = n-1 .. 1.
        for (j, i) in (1..n).rev().enumerate() {
            let (c_small, c_big) = (dims[i], dims[i + 1]);
            let vb = vb.pp(format!("up.{j}"));
            ups.push(UpLevel {
                res0: ConditionalResidualBlock1d::new(vb.pp("res0"), 2 * c_big, c_small, cond_dim, k, g)?,
                res1: ConditionalResidualBlock1d::new(vb.pp("res1"), c_small, c_small, cond_dim, k, g)?,
                up: Upsample1d::new(vb.pp("upsample"), c_small)?,
            });
        }
        let start = cfg.down_dims[0];
        let final_block = Conv1dBlock::new(vb.pp("final_block"), start, start, k, g)?;
        let final_conv = Conv1d::new(vb.pp("final_conv"), start, action_dim, 1, 0, 1)?;
        Ok(Self { step_dim: dsed, step_fc0, step_fc1, downs, mids, ups, final_block, final_conv, global_cond_dim })
    }

    pub fn global_cond_dim(&self) -> usize {
        self.global_cond_dim
    }

    /// `sample [B, T, action_dim]`, `timestep [B]` (any numeric dtype), `global_cond [B, C]`
    /// -> predicted noise `[B, T, action_dim]`.
    pub fn forward(&self, sample: &Tensor, timestep: &Tensor, global_cond: &Tensor) -> candle::Result<Tensor> {
        let (b, _t, _a) = sample.dims3()?;
        let (cb, cd) = global_cond.dims2()?;
        if cb != b || cd != self.global_cond_dim {
            candle::bail!("global_cond is [{cb}, {cd}], expected [{b}, {}]", self.global_cond_dim);
        }
        if timestep.dims1()? != b {
            candle::bail!("timestep has {} entries for a batch of {b}", timestep.dims1()?);
        }
        let emb = sinusoidal_embedding(timestep, self.step_dim)?.to_dtype(sample.dtype())?;
        let emb = self.step_fc1.forward(&mish(&self.step_fc0.forward(&emb)?)?)?;
        let cond = Tensor::cat(&[emb, global_cond.clone()], 1)?;
        // Every FiLM layer starts with Mish on the same cond: compute it once.
        let cond_act = mish(&cond)?;

        let mut x = sample.transpose(1, 2)?.contiguous()?; // [B, A, T]
        let mut skips = Vec::with_capacity(self.downs.len());
        for level in &self.downs {
            x = level.res0.forward(&x, &cond_act)?;
            x = level.res1.forward(&x, &cond_act)?;
            skips.push(x.clone());
            if let Some(d) = &level.down {
                x = d.forward(&x)?;
            }
        }
        for m in &self.mids {
            x = m.forward(&x, &cond_act)?;
        }
        // As in the reference design the skips are consumed deepest first and the full-resolution one is unused.
        for level in &self.ups {
            let skip = skips.pop().expect("one skip per up level");
            x = Tensor::cat(&[x, skip], 1)?;
            x = level.res0.forward(&x, &cond_act)?;
            x = level.res1.forward(&x, &cond_act)?;
            x = level.up.forward(&x)?;
        }
        let x = self.final_conv.forward(&self.final_block.forward(&x)?)?;
        x.transpose(1, 2)?.contiguous()
    }
}
