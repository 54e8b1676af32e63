//! CLIP (ViT image tower + causal text transformer) in candle, on the fused CPU kernels of `falcon-kernels`,
//! loading Hugging Face `CLIPModel` folders (`config.json` + `model.safetensors`) with HF variable names.
//!
//! - [`ClipTokenizer`]: OpenAI's BPE tokenizer (vocabulary bundled), so text goes in as strings
//!   ([`ClipModel::encode_text`]) or token ids ([`ClipModel::text_features`]).
//! - [`scene_embedding`]: the coordinator's `f_t`, the normalised mean of a scene's normalised view features.
//! - [`ClipConfig::falcon_small`]: the small CLIP FALCON pretrains on its simulator ([`pretrain`]) and ships
//!   in `models/clip`, written by [`save_model_folder`] (f16).

pub mod bench;
pub mod config;
pub mod encoder;
pub mod features;
pub mod model;
pub mod plot;
pub mod preprocess;
pub mod pretrain;
pub mod save;
pub mod text;
pub mod tokenizer;
pub mod vision;

pub use config::{Activation, ClipConfig, ClipTextConfig, ClipVisionConfig, EncoderConfig};
pub use features::{scene_embedding, unit};
pub use model::ClipModel;
pub use preprocess::preprocess;
pub use save::save_model_folder;
pub use text::TextOutput;
pub use tokenizer::ClipTokenizer;
pub use vision::VisionOutput;
