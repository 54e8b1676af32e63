//! OpenAI CLIP's byte-level BPE tokenizer, over `instant-clip-tokenizer` (which bundles OpenAI's
//! `bpe_simple_vocab_16e6` vocabulary, so nothing is downloaded or read from disk at run time).
//!
//! Sequences are laid out as OpenAI's `clip.tokenize(truncate=True)` and HF's `CLIPTokenizer` with padding to
//! `max_length`: `<|startoftext|>` (49406), the text's tokens, `<|endoftext|>` (49407), then 0s. Too-long text
//! is cut and the last slot is the end token again, so the text tower (which pools at the largest id) always
//! pools at an end token.

use anyhow::{bail, Result};
use candle_core::{Device, Tensor};
use instant_clip_tokenizer::{Token, Tokenizer};

/// `<|startoftext|>` of the OpenAI vocabulary.
pub const START_OF_TEXT: u32 = 49406;
/// `<|endoftext|>` of the OpenAI vocabulary (the largest id: where the text tower pools).
pub const END_OF_TEXT: u32 = 49407;
/// Size of the OpenAI vocabulary; a model must have at least this many token embeddings.
pub const VOCAB_SIZE: usize = 49408;

pub struct ClipTokenizer {
    inner: Tokenizer,
}

impl std::fmt::Debug for ClipTokenizer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ClipTokenizer(OpenAI bpe_simple_vocab_16e6)")
    }
}

impl ClipTokenizer {
    /// Builds the merge tables from the bundled vocabulary (tens of ms: build once and reuse).
    pub fn new() -> Result<Self> {
        let inner = Tokenizer::new();
        let (sot, eot) = (inner.start_of_text().to_u16() as u32, inner.end_of_text().to_u16() as u32);
        if (sot, eot) != (START_OF_TEXT, END_OF_TEXT) {
            bail!("CLIP tokenizer: bundled vocabulary has start/end tokens {sot}/{eot}, expected 49406/49407");
        }
        Ok(Self { inner })
    }

    /// The text's BPE tokens without start / end tokens (lower-cased, as CLIP).
    pub fn tokens(&self, text: &str) -> Vec<u32> {
        let mut out: Vec<Token> = Vec::new();
        self.inner.encode(text, &mut out);
        out.into_iter().map(|t| t.to_u16() as u32).collect()
    }

    /// `[start, tokens.., end, 0..]`, exactly `context_length` long; too-long text is truncated keeping the end
    /// token last. `context_length` must leave room for the start and end tokens (>= 2).
    pub fn encode(&self, text: &str, context_length: usize) -> Result<Vec<u32>> {
        if context_length < 2 {
            bail!("CLIP tokenizer: context_length {context_length} leaves no room for the start and end tokens");
        }
        let mut ids = Vec::with_capacity(context_length);
        ids.push(START_OF_TEXT);
        ids.extend(self.tokens(text).into_iter().take(context_length - 2));
        ids.push(END_OF_TEXT);
        ids.resize(context_length, 0);
        Ok(ids)
    }

    /// [`Self::encode`] of each text: `[B, context_length]` u32 on `device`.
    pub fn encode_batch(&self, texts: &[&str], context_length: usize, device: &Device) -> Result<Tensor> {
        let mut flat = Vec::with_capacity(texts.len() * context_length);
        for text in texts {
            flat.extend(self.encode(text, context_length)?);
        }
        Ok(Tensor::from_vec(flat, (texts.len(), context_length), device)?)
    }

    /// Text of token ids (debugging; start / end tokens shown as `<start_of_text>` / `<end_of_text>`, padding
    /// dropped).
    pub fn decode(&self, ids: &[u32]) -> String {
        let tokens = ids
            .iter()
            .filter(|&&id| id != 0)
            .filter_map(|&id| u16::try_from(id).ok().and_then(|id| Token::from_u16(id, &self.inner)));
        self.inner.decode(tokens)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_openai_ids() {
        let tok = ClipTokenizer::new().unwrap();
        // OpenAI `clip.tokenize("a photo of a cat")`, trimmed of its padding.
        assert_eq!(tok.encode("a photo of a cat", 7).unwrap(), [49406, 320, 1125, 539, 320, 2368, 49407]);
        // Case is folded, punctuation is its own token.
        assert_eq!(tok.tokens("A Photo of a CAT"), [320, 1125, 539, 320, 2368]);
        assert_eq!(tok.encode("Hi there", 4).unwrap(), [49406, 1883, 997, 49407]);
    }

    #[test]
    fn pads_with_zeros_and_truncates_keeping_the_end_token() {
        let tok = ClipTokenizer::new().unwrap();
        let ids = tok.encode("a photo of a cat", 10).unwrap();
        assert_eq!(ids, [49406, 320, 1125, 539, 320, 2368, 49407, 0, 0, 0]);
        let ids = tok.encode("a photo of a cat", 5).unwrap();
        assert_eq!(ids, [49406, 320, 1125, 539, 49407]);
        assert_eq!(tok.encode("", 3).unwrap(), [49406, 49407, 0]);
        assert!(tok.encode("a", 1).is_err());
        let batch = tok.encode_batch(&["a photo of a cat", ""], 8, &Device::Cpu).unwrap();
        assert_eq!(batch.dims(), &[2, 8]);
        assert_eq!(batch.to_vec2::<u32>().unwrap()[1], [49406, 49407, 0, 0, 0, 0, 0, 0]);
        assert_eq!(tok.decode(&ids), "<start_of_text>a photo of <end_of_text>");
    }
}
