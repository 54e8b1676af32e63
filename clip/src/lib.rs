//! CLIP (ViT image tower + causal text transformer) in candle, on the fused CPU kernels of `falcon-kernels`,
//! loading Hugging Face `CLIPModel` folders (`config.json` + `model.safetensors`) with HF variable names.
//!
//! Text goes in as token ids: the tokenizer is not here yet (the coordinator issue adds a BPE tokenizer
//! loaded from the model folder).

pub mod bench;
pub mod config;
pub mod encoder;
pub mod model;
pub mod preprocess;
pub mod text;
pub mod vision;

pub use config::{Activation, ClipConfig, ClipTextConfig, ClipVisionConfig, EncoderConfig};
pub use model::ClipModel;
pub use preprocess::preprocess;
pub use text::TextOutput;
pub use vision::VisionOutput;
