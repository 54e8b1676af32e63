//! CLIP sizes, parsed from a Hugging Face `config.json` (`CLIPModel`: `text_config`, `vision_config`).
//!
//! The size fields are required: a checkpoint whose sizes we guessed would only fail later with a confusing
//! shape error. Fields with a fixed HF default (`hidden_act`, `layer_norm_eps`, `num_channels`, top-level
//! `projection_dim`, `logit_scale_init_value`) may be absent and take that default. Unknown fields are ignored.

use anyhow::{anyhow, bail, Context, Result};
use serde_json::{json, Map, Value};

/// The MLP activation (`hidden_act`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    /// `x * sigmoid(1.702 x)`, what the OpenAI checkpoints use.
    QuickGelu,
    /// Exact (erf) GELU, used by some LAION / fine-tuned checkpoints.
    Gelu,
}

impl Activation {
    fn parse(name: &str) -> Option<Self> {
        match name {
            "quick_gelu" => Some(Self::QuickGelu),
            "gelu" => Some(Self::Gelu),
            _ => None,
        }
    }

    pub fn hf_name(self) -> &'static str {
        match self {
            Self::QuickGelu => "quick_gelu",
            Self::Gelu => "gelu",
        }
    }
}

/// The sizes one encoder (text or vision) shares: what [`crate::vision`] and [`crate::text`] layers need.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EncoderConfig {
    pub hidden_size: usize,
    pub intermediate_size: usize,
    pub num_hidden_layers: usize,
    pub num_attention_heads: usize,
    pub hidden_act: Activation,
    pub layer_norm_eps: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct ClipTextConfig {
    pub encoder: EncoderConfig,
    pub vocab_size: usize,
    pub max_position_embeddings: usize,
}

#[derive(Debug, Clone, PartialEq)]
pub struct ClipVisionConfig {
    pub encoder: EncoderConfig,
    pub image_size: usize,
    pub patch_size: usize,
    pub num_channels: usize,
}

impl ClipVisionConfig {
    /// Patches per side.
    pub fn grid(&self) -> usize {
        self.image_size / self.patch_size
    }

    /// Tokens per image: one per patch plus the class token.
    pub fn num_positions(&self) -> usize {
        self.grid() * self.grid() + 1
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct ClipConfig {
    pub text: ClipTextConfig,
    pub vision: ClipVisionConfig,
    /// Width of the shared image-text embedding (`visual_projection` / `text_projection` outputs).
    pub projection_dim: usize,
    /// `logit_scale` when the checkpoint has none (HF `logit_scale_init_value`, a log scale).
    pub logit_scale_init: f64,
}

fn encoder(hidden: usize, inter: usize, layers: usize, heads: usize) -> EncoderConfig {
    EncoderConfig {
        hidden_size: hidden,
        intermediate_size: inter,
        num_hidden_layers: layers,
        num_attention_heads: heads,
        hidden_act: Activation::QuickGelu,
        layer_norm_eps: 1e-5,
    }
}

impl ClipConfig {
    /// openai/clip-vit-base-patch32.
    pub fn vit_b_32() -> Self {
        Self {
            text: ClipTextConfig { encoder: encoder(512, 2048, 12, 8), vocab_size: 49408, max_position_embeddings: 77 },
            vision: ClipVisionConfig {
                encoder: encoder(768, 3072, 12, 12),
                image_size: 224,
                patch_size: 32,
                num_channels: 3,
            },
            projection_dim: 512,
            logit_scale_init: 2.6592,
        }
    }

    /// The embedded model FALCON pretrains on its simulator (`falcon pretrain-clip`, shipped in `models/clip`).
    ///
    /// - OpenAI's vocabulary (49408 tokens) so [`crate::ClipTokenizer`] works unchanged; 32 positions fit the
    ///   scene captions and the task files' phase prompts (< 25 tokens each).
    /// - 64 px images, patch 8 (an 8 x 8 grid, 65 tokens): the coordinator's camera renders are 64 px.
    /// - Width 192, 4 layers, 4 heads (head dim 48), MLP 4x, in both towers: the token embedding is most of
    ///   the text tower (49408 x 192 = 9.5 M of 13.2 M parameters), so f16 weights are ~25 MiB (<= 30 MiB), and
    ///   a 3-view forward is ~0.7 GFLOP (a few ms on two cores with the fused kernels). Width 256 would be
    ///   ~33 MiB.
    /// - Projection 256, the width of `h_t` the coordinator's adapter reads.
    pub fn falcon_small() -> Self {
        Self {
            text: ClipTextConfig { encoder: encoder(192, 768, 4, 4), vocab_size: 49408, max_position_embeddings: 32 },
            vision: ClipVisionConfig {
                encoder: encoder(192, 768, 4, 4),
                image_size: 64,
                patch_size: 8,
                num_channels: 3,
            },
            projection_dim: 256,
            logit_scale_init: 2.6592,
        }
    }

    /// Number of parameters (weights the safetensors file holds).
    pub fn parameter_count(&self) -> usize {
        let layers = |e: &EncoderConfig| {
            let (d, i) = (e.hidden_size, e.intermediate_size);
            e.num_hidden_layers * (4 * (d * d + d) + 2 * d * i + i + d + 4 * d)
        };
        let (t, v) = (&self.text, &self.vision);
        let (dt, dv) = (t.encoder.hidden_size, v.encoder.hidden_size);
        let text = (t.vocab_size + t.max_position_embeddings) * dt + layers(&t.encoder) + 2 * dt;
        let patch = dv * v.num_channels * v.patch_size * v.patch_size;
        let vision = patch + dv + v.num_positions() * dv + layers(&v.encoder) + 4 * dv;
        text + vision + (dt + dv) * self.projection_dim + 1
    }

    /// A few-thousand-parameter model for tests (text and vision widths differ on purpose, to catch mix-ups).
    pub fn tiny() -> Self {
        Self {
            text: ClipTextConfig { encoder: encoder(32, 64, 2, 4), vocab_size: 100, max_position_embeddings: 16 },
            vision: ClipVisionConfig { encoder: encoder(48, 96, 2, 3), image_size: 32, patch_size: 8, num_channels: 3 },
            projection_dim: 24,
            logit_scale_init: 2.6592,
        }
    }

    /// Parse the text of a Hugging Face `config.json`.
    pub fn from_hf_json(text: &str) -> Result<Self> {
        let root: Value = serde_json::from_str(text).context("config.json is not valid JSON")?;
        let root = root.as_object().ok_or_else(|| anyhow!("config.json is not a JSON object"))?;
        let top = Section { name: "", obj: root };
        let t = Section::new(root, "text_config")?;
        let text = ClipTextConfig {
            encoder: t.encoder()?,
            vocab_size: t.usize("vocab_size")?,
            max_position_embeddings: t.usize("max_position_embeddings")?,
        };
        let v = Section::new(root, "vision_config")?;
        let vision = ClipVisionConfig {
            encoder: v.encoder()?,
            image_size: v.usize("image_size")?,
            patch_size: v.usize("patch_size")?,
            num_channels: v.usize_or("num_channels", 3)?,
        };
        if !vision.image_size.is_multiple_of(vision.patch_size) {
            bail!(
                "vision_config.image_size {} is not a multiple of vision_config.patch_size {}",
                vision.image_size,
                vision.patch_size
            );
        }
        let cfg = Self {
            text,
            vision,
            projection_dim: top.usize_or("projection_dim", 512)?,
            logit_scale_init: top.f64_or("logit_scale_init_value", 2.6592)?,
        };
        Ok(cfg)
    }

    /// The Hugging Face `config.json` for these sizes (what [`Self::from_hf_json`] reads back).
    pub fn to_hf_json(&self) -> Value {
        let enc = |e: &EncoderConfig| {
            json!({
                "hidden_size": e.hidden_size,
                "intermediate_size": e.intermediate_size,
                "num_hidden_layers": e.num_hidden_layers,
                "num_attention_heads": e.num_attention_heads,
                "hidden_act": e.hidden_act.hf_name(),
                "layer_norm_eps": e.layer_norm_eps,
                "projection_dim": self.projection_dim,
            })
        };
        let mut text = enc(&self.text.encoder);
        text["vocab_size"] = json!(self.text.vocab_size);
        text["max_position_embeddings"] = json!(self.text.max_position_embeddings);
        let mut vision = enc(&self.vision.encoder);
        vision["image_size"] = json!(self.vision.image_size);
        vision["patch_size"] = json!(self.vision.patch_size);
        vision["num_channels"] = json!(self.vision.num_channels);
        json!({
            "architectures": ["CLIPModel"],
            "model_type": "clip",
            "projection_dim": self.projection_dim,
            "logit_scale_init_value": self.logit_scale_init,
            "text_config": text,
            "vision_config": vision,
        })
    }
}

/// One JSON object of the config, named for error messages (`""` for the top level).
struct Section<'a> {
    name: &'static str,
    obj: &'a Map<String, Value>,
}

impl<'a> Section<'a> {
    fn new(root: &'a Map<String, Value>, name: &'static str) -> Result<Self> {
        match root.get(name) {
            Some(Value::Object(obj)) => Ok(Self { name, obj }),
            Some(_) => bail!("config.json: {name} is not an object"),
            None => bail!("config.json: missing required field {name}"),
        }
    }

    fn path(&self, field: &str) -> String {
        if self.name.is_empty() {
            field.to_string()
        } else {
            format!("{}.{field}", self.name)
        }
    }

    /// A positive integer, or `None` when absent (`null` counts as absent, as HF writes it).
    fn opt_usize(&self, field: &str) -> Result<Option<usize>> {
        match self.obj.get(field) {
            None | Some(Value::Null) => Ok(None),
            Some(v) => match v.as_u64() {
                Some(n) if n > 0 => Ok(Some(n as usize)),
                _ => bail!("config.json: {} must be a positive integer, got {v}", self.path(field)),
            },
        }
    }

    fn usize(&self, field: &str) -> Result<usize> {
        self.opt_usize(field)?.ok_or_else(|| anyhow!("config.json: missing required field {}", self.path(field)))
    }

    fn usize_or(&self, field: &str, default: usize) -> Result<usize> {
        Ok(self.opt_usize(field)?.unwrap_or(default))
    }

    fn f64_or(&self, field: &str, default: f64) -> Result<f64> {
        match self.obj.get(field) {
            None | Some(Value::Null) => Ok(default),
            Some(v) => match v.as_f64() {
                Some(x) if x.is_finite() => Ok(x),
                _ => bail!("config.json: {} must be a finite number, got {v}", self.path(field)),
            },
        }
    }

    fn encoder(&self) -> Result<EncoderConfig> {
        let hidden_act = match self.obj.get("hidden_act") {
            None | Some(Value::Null) => Activation::QuickGelu,
            Some(v) => v.as_str().and_then(Activation::parse).ok_or_else(|| {
                anyhow!("config.json: {} must be \"quick_gelu\" or \"gelu\", got {v}", self.path("hidden_act"))
            })?,
        };
        let layer_norm_eps = self.f64_or("layer_norm_eps", 1e-5)?;
        if layer_norm_eps <= 0.0 {
            bail!("config.json: {} must be positive, got {layer_norm_eps}", self.path("layer_norm_eps"));
        }
        let e = EncoderConfig {
            hidden_size: self.usize("hidden_size")?,
            intermediate_size: self.usize("intermediate_size")?,
            num_hidden_layers: self.usize("num_hidden_layers")?,
            num_attention_heads: self.usize("num_attention_heads")?,
            hidden_act,
            layer_norm_eps,
        };
        if !e.hidden_size.is_multiple_of(e.num_attention_heads) {
            bail!(
                "config.json: {} {} is not a multiple of {} {}",
                self.path("hidden_size"),
                e.hidden_size,
                self.path("num_attention_heads"),
                e.num_attention_heads
            );
        }
        Ok(e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hf_json_round_trips_and_ignores_unknown_fields() {
        for cfg in [ClipConfig::vit_b_32(), ClipConfig::tiny(), ClipConfig::falcon_small()] {
            let mut j = cfg.to_hf_json();
            j["text_config"]["bos_token_id"] = json!(0);
            j["vision_config_dict"] = Value::Null;
            assert_eq!(ClipConfig::from_hf_json(&j.to_string()).unwrap(), cfg);
        }
    }

    #[test]
    fn defaults_fill_optional_fields() {
        let mut j = ClipConfig::vit_b_32().to_hf_json();
        for s in ["text_config", "vision_config"] {
            for f in ["hidden_act", "layer_norm_eps", "num_channels", "projection_dim"] {
                j[s].as_object_mut().unwrap().remove(f);
            }
        }
        j.as_object_mut().unwrap().remove("projection_dim");
        assert_eq!(ClipConfig::from_hf_json(&j.to_string()).unwrap(), ClipConfig::vit_b_32());
    }

    #[test]
    fn missing_or_invalid_fields_are_named() {
        let cases: [(&str, &str, Value); 5] = [
            ("vision_config", "patch_size", Value::Null),
            ("text_config", "vocab_size", Value::Null),
            ("vision_config", "hidden_act", json!("relu")),
            ("text_config", "num_attention_heads", json!(5)),
            ("vision_config", "image_size", json!(-3)),
        ];
        for (section, field, value) in cases {
            let mut j = ClipConfig::vit_b_32().to_hf_json();
            if value.is_null() {
                j[section].as_object_mut().unwrap().remove(field);
            } else {
                j[section][field] = value;
            }
            let err = format!("{:#}", ClipConfig::from_hf_json(&j.to_string()).unwrap_err());
            assert!(err.contains(&format!("{section}.{field}")), "{err}");
        }
        let err = format!("{:#}", ClipConfig::from_hf_json("{\"text_config\": {}}").unwrap_err());
        assert!(err.contains("text_config.hidden_size"), "{err}");
        let err = format!("{:#}", ClipConfig::from_hf_json("{}").unwrap_err());
        assert!(err.contains("text_config"), "{err}");
    }
}
