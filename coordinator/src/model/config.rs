//! Every size and constant of the coordinator's trainable model (adapter, projection heads) and of its fixed
//! phase/progress head, validated with errors that name the field. Saved in the coordinator checkpoint.

use anyhow::ensure;
use serde::{Deserialize, Serialize};

/// Width of `h_t` (paper Sec. IV-D.2: `h_t` in R^512; the wire type checks the same number).
pub const H_DIM: usize = falcon_common::msg::LATENT_DIM;

/// Views the coordinator sees, in this order: wrist, body, head (`falcon_common::msg::Camera` names).
pub const VIEWS: [&str; 3] = ["wrist", "body", "head"];

/// Proprioception the adapter's MLP reads: the arm's end-effector pose and gripper (10) and the base state (8),
/// in the policies' own spaces (`falcon_policy::dataset::spaces`), min-max normalised.
pub const PROPRIO_DIM: usize =
    falcon_policy::dataset::spaces::ARM_PROPRIO_DIM + falcon_policy::dataset::spaces::BASE_PROPRIO_DIM;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdapterConfig {
    /// Width of CLIP's shared image-text embedding (the frozen model's `projection_dim`).
    pub clip_dim: usize,
    /// Token width inside the adapter's Transformer encoder.
    pub d_model: usize,
    pub layers: usize,
    pub heads: usize,
    /// Feed-forward width of each encoder layer.
    pub ff_dim: usize,
    /// Hidden width of the proprioception MLP.
    pub proprio_hidden: usize,
    /// Output width: `h_t`.
    pub h_dim: usize,
}

impl Default for AdapterConfig {
    fn default() -> Self {
        Self { clip_dim: 256, d_model: 128, layers: 2, heads: 4, ff_dim: 256, proprio_hidden: 128, h_dim: H_DIM }
    }
}

/// The language-defined phase and progress head (no trainable weights).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PhaseHeadConfig {
    /// Off: the `--no-phase` ablation; `rho` is uniform and `p = 0`, carrying nothing.
    pub enabled: bool,
    /// Multiplies the cosine similarities `<f_t, e_k>` before the softmax. Raw cosines of CLIP embeddings
    /// differ by a few hundredths between prompts, so softmax over them is near-uniform; CLIP's own
    /// zero-shot classifier scales them by its learned `exp(logit_scale)` (100 for OpenAI's weights), and so
    /// does this head unless set here (None: the CLIP model's value).
    pub logit_scale: Option<f32>,
    /// Sharpness `alpha` of the completion sigmoid over `<f, e_done> - <f, e_ongoing>` (cosines).
    pub alpha: f32,
}

impl Default for PhaseHeadConfig {
    fn default() -> Self {
        Self { enabled: true, logit_scale: None, alpha: 50.0 }
    }
}

/// The coordination-aware contrastive loss (paper Eq. 3-7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ContrastiveConfig {
    /// Width of the shared contrastive space of `v_i` and `w_i`.
    pub embed_dim: usize,
    /// Hidden width of both projection MLPs.
    pub hidden: usize,
    /// Temperature `tau`.
    pub temperature: f32,
    /// Weight `delta` in `L_tot = L_arm + L_quad + delta * L_coord`; 0 is the `--no-contrastive` ablation.
    /// 0.01 by default: measured on Task 2 (models/README.md), 0.1 let `L_coord` (about 1, against diffusion
    /// losses of about 0.04) steer the adapter and cost success (18/50 against 32/50 at 0.01).
    pub weight: f32,
}

impl Default for ContrastiveConfig {
    fn default() -> Self {
        Self { embed_dim: 64, hidden: 128, temperature: 0.1, weight: 0.01 }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct CoordinatorConfig {
    pub adapter: AdapterConfig,
    pub phase: PhaseHeadConfig,
    pub contrastive: ContrastiveConfig,
}

fn positive(v: usize, name: &str) -> anyhow::Result<()> {
    ensure!(v > 0, "`{name}` must be positive");
    Ok(())
}

impl CoordinatorConfig {
    /// Every rule; errors name the field.
    pub fn validate(&self) -> anyhow::Result<()> {
        let a = &self.adapter;
        positive(a.clip_dim, "adapter.clip_dim")?;
        positive(a.d_model, "adapter.d_model")?;
        positive(a.layers, "adapter.layers")?;
        positive(a.heads, "adapter.heads")?;
        positive(a.ff_dim, "adapter.ff_dim")?;
        positive(a.proprio_hidden, "adapter.proprio_hidden")?;
        ensure!(
            a.d_model.is_multiple_of(a.heads),
            "`adapter.d_model` ({}) must divide by `adapter.heads` ({})",
            a.d_model,
            a.heads
        );
        ensure!(a.h_dim == H_DIM, "`adapter.h_dim` is {}, z_t carries h_t of {H_DIM}", a.h_dim);
        let p = &self.phase;
        ensure!(p.alpha.is_finite() && p.alpha > 0.0, "`phase.alpha` must be positive");
        if let Some(s) = p.logit_scale {
            ensure!(s.is_finite() && s > 0.0, "`phase.logit_scale` must be positive");
        }
        let c = &self.contrastive;
        positive(c.embed_dim, "contrastive.embed_dim")?;
        positive(c.hidden, "contrastive.hidden")?;
        ensure!(c.temperature.is_finite() && c.temperature > 0.0, "`contrastive.temperature` must be positive");
        ensure!(c.weight.is_finite() && c.weight >= 0.0, "`contrastive.weight` must be non-negative");
        Ok(())
    }

    /// Width of `z_t = [h_t, rho_t, p_t]` for `phases` phases.
    pub fn latent_dim(&self, phases: usize) -> usize {
        self.adapter.h_dim + phases + 1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_bad_fields_are_named() {
        CoordinatorConfig::default().validate().unwrap();
        type Breaker = Box<dyn Fn(&mut CoordinatorConfig)>;
        let cases: Vec<(&str, Breaker)> = vec![
            ("adapter.heads", Box::new(|c| c.adapter.heads = 3)),
            ("adapter.h_dim", Box::new(|c| c.adapter.h_dim = 256)),
            ("adapter.layers", Box::new(|c| c.adapter.layers = 0)),
            ("phase.alpha", Box::new(|c| c.phase.alpha = f32::NAN)),
            ("phase.logit_scale", Box::new(|c| c.phase.logit_scale = Some(-1.0))),
            ("contrastive.temperature", Box::new(|c| c.contrastive.temperature = 0.0)),
            ("contrastive.weight", Box::new(|c| c.contrastive.weight = -0.5)),
        ];
        for (field, break_it) in cases {
            let mut c = CoordinatorConfig::default();
            break_it(&mut c);
            let err = c.validate().unwrap_err().to_string();
            assert!(err.contains(field), "{field}: {err}");
        }
    }

    #[test]
    fn unknown_fields_are_refused() {
        let err = serde_json::from_str::<CoordinatorConfig>(r#"{"adapter": {"width": 3}}"#).unwrap_err().to_string();
        assert!(err.contains("width"), "{err}");
    }
}
