//! Tokenizer-to-features, f16 folders, the CLIP loss and the training loop on tiny models and data.

use std::path::PathBuf;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use falcon_clip::pretrain::{clip_loss, dedup_captions, init_varmap, pretrain, PairData, PretrainOptions};
use falcon_clip::{save_model_folder, scene_embedding, ClipConfig, ClipModel, ClipTokenizer};

struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("falcon-clip-pretrain-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// The tiny test model with OpenAI's vocabulary, so the real tokenizer feeds it.
fn tiny_openai() -> ClipConfig {
    let mut cfg = ClipConfig::tiny();
    cfg.text.vocab_size = 49408;
    cfg
}

fn model_of(varmap: &VarMap, cfg: &ClipConfig) -> ClipModel {
    ClipModel::new(VarBuilder::from_varmap(varmap, DType::F32, &Device::Cpu), cfg).unwrap()
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar().unwrap()
}

#[test]
fn encode_text_pools_the_end_token_whatever_the_padding() {
    let cfg = tiny_openai();
    let varmap = init_varmap(&cfg, 3, &Device::Cpu).unwrap();
    let model = model_of(&varmap, &cfg);
    let tok = ClipTokenizer::new().unwrap();
    let texts = ["a photo of a cat", "the top drawer is half open"];
    let f = model.encode_text(&tok, &texts).unwrap();
    assert_eq!(f.dims(), &[2, cfg.projection_dim]);
    // Causal attention: the padding after the end token cannot change it, so the features equal those of the
    // unpadded ids (the end token last).
    for (i, text) in texts.iter().enumerate() {
        let n = tok.tokens(text).len() + 2;
        let ids = tok.encode_batch(&[text], n, &Device::Cpu).unwrap();
        assert_eq!(ids.to_vec2::<u32>().unwrap()[0][n - 1], 49407);
        let alone = model.text_features(&ids).unwrap();
        let d = max_abs_diff(&f.narrow(0, i, 1).unwrap(), &alone);
        assert!(d < 1e-4, "{text}: padded vs unpadded features differ by {d}");
        // And the pooled row is the end token's row of the padded sequence.
        let padded = tok.encode_batch(&[text], cfg.text.max_position_embeddings, &Device::Cpu).unwrap();
        let out = model.text_outputs(&padded).unwrap();
        let eot_row = out.last_hidden_state.narrow(1, n - 1, 1).unwrap().squeeze(1).unwrap();
        assert!(max_abs_diff(&out.pooled, &eot_row) < 1e-6);
    }
    // A model without OpenAI's vocabulary is refused by name.
    let small = ClipConfig::tiny();
    let e = model_of(&VarMap::new(), &small).encode_text(&tok, &texts).unwrap_err().to_string();
    assert!(e.contains("vocab_size"), "{e}");
}

#[test]
fn f16_folder_round_trips_and_loads_as_f32() {
    let cfg = tiny_openai();
    let varmap = init_varmap(&cfg, 5, &Device::Cpu).unwrap();
    let dir = TempDir::new("f16");
    save_model_folder(&dir.0, &cfg, &varmap).unwrap();
    let text = std::fs::read_to_string(dir.0.join("config.json")).unwrap();
    assert_eq!(ClipConfig::from_hf_json(&text).unwrap(), cfg);
    let stored = candle_core::safetensors::load(dir.0.join("model.safetensors"), &Device::Cpu).unwrap();
    assert!(stored.values().all(|t| t.dtype() == DType::F16), "weights stored as f16");
    assert_eq!(stored.len(), varmap.all_vars().len());
    let loaded = ClipModel::load(&dir.0, &Device::Cpu).unwrap();
    let original = model_of(&varmap, &cfg);
    let s = cfg.vision.image_size;
    let pixels = Tensor::randn(0f32, 1.0, (2, 3, s, s), &Device::Cpu).unwrap();
    let a = loaded.image_features(&pixels).unwrap();
    assert_eq!(a.dtype(), DType::F32);
    let d = max_abs_diff(&a, &original.image_features(&pixels).unwrap());
    assert!(d < 2e-2, "f16 rounding moved image features by {d}");
    let tok = ClipTokenizer::new().unwrap();
    let d =
        max_abs_diff(&loaded.encode_text(&tok, &["a toy"]).unwrap(), &original.encode_text(&tok, &["a toy"]).unwrap());
    assert!(d < 2e-2, "f16 rounding moved text features by {d}");
    // Seeded initialisation: the same seed gives the same weights, another seed others.
    let again = init_varmap(&cfg, 5, &Device::Cpu).unwrap();
    let other = init_varmap(&cfg, 6, &Device::Cpu).unwrap();
    let feats = |vm: &VarMap| model_of(vm, &cfg).image_features(&pixels).unwrap();
    assert_eq!(max_abs_diff(&feats(&again), &original.image_features(&pixels).unwrap()), 0.0);
    assert!(max_abs_diff(&feats(&other), &original.image_features(&pixels).unwrap()) > 1e-3);
}

#[test]
fn falcon_small_fits_30_mib_in_f16_and_runs_three_views() {
    let cfg = ClipConfig::falcon_small();
    let varmap = init_varmap(&cfg, 0, &Device::Cpu).unwrap();
    let held: usize = varmap.all_vars().iter().map(|v| v.elem_count()).sum();
    assert_eq!(held, cfg.parameter_count());
    let dir = TempDir::new("small");
    save_model_folder(&dir.0, &cfg, &varmap).unwrap();
    let bytes = std::fs::metadata(dir.0.join("model.safetensors")).unwrap().len();
    println!("falcon_small: {held} parameters, {:.1} MiB f16", bytes as f64 / (1 << 20) as f64);
    assert!(bytes <= 30 << 20, "{bytes} bytes");
    let model = ClipModel::load(&dir.0, &Device::Cpu).unwrap();
    let views: Vec<Tensor> = (0..3).map(|_| Tensor::randn(0f32, 1.0, (1, 3, 64, 64), &Device::Cpu).unwrap()).collect();
    let f = scene_embedding(&model, &views).unwrap();
    assert_eq!(f.dims(), &[1, 256]);
    let tok = ClipTokenizer::new().unwrap();
    assert_eq!(model.encode_text(&tok, &["the robot is closing the drawer"]).unwrap().dims(), &[1, 256]);
}

/// Scaled so that a logit is `scale * cos`.
fn log_scale(scale: f64) -> Tensor {
    Tensor::new(scale.ln() as f32, &Device::Cpu).unwrap()
}

#[test]
fn clip_loss_is_clips_for_distinct_captions() {
    let img = Tensor::new(&[[1f32, 0.0], [0.6, 0.8], [0.0, 2.0]], &Device::Cpu).unwrap();
    let txt = Tensor::new(&[[1f32, 0.0], [0.0, 1.0], [-1.0, 1.0]], &Device::Cpu).unwrap();
    let scale = 10.0;
    let loss: f32 = clip_loss(&img, &txt, &[0, 1, 2], &log_scale(scale)).unwrap().to_scalar().unwrap();
    // By hand: logits = scale * cos, CE over rows (targets the diagonal) and over columns.
    let unit = |v: [f64; 2]| {
        let n = (v[0] * v[0] + v[1] * v[1]).sqrt();
        [v[0] / n, v[1] / n]
    };
    let (i, t) = ([[1.0, 0.0], [0.6, 0.8], [0.0, 2.0]].map(unit), [[1.0, 0.0], [0.0, 1.0], [-1.0, 1.0]].map(unit));
    let logit = |a: usize, b: usize| scale * (i[a][0] * t[b][0] + i[a][1] * t[b][1]);
    let ce = |row: &dyn Fn(usize) -> f64, target: usize| {
        let lse = (0..3).map(|k| row(k).exp()).sum::<f64>().ln();
        lse - row(target)
    };
    let rows: f64 = (0..3).map(|a| ce(&|b| logit(a, b), a)).sum::<f64>() / 3.0;
    let cols: f64 = (0..3).map(|b| ce(&|a| logit(a, b), b)).sum::<f64>() / 3.0;
    let want = (rows + cols) / 2.0;
    assert!((loss as f64 - want).abs() < 1e-4, "{loss} vs {want}");
}

#[test]
fn identical_captions_are_not_negatives() {
    // Two images share a caption and look the same; a third has its own. Perfect alignment at a large scale.
    let img = Tensor::new(&[[1f32, 0.0], [1.0, 0.0], [0.0, 1.0]], &Device::Cpu).unwrap();
    let (distinct, local) = dedup_captions(&[7, 7, 2]);
    assert_eq!((distinct.as_slice(), local.as_slice()), ([7, 2].as_slice(), [0, 0, 1].as_slice()));
    let txt = Tensor::new(&[[1f32, 0.0], [0.0, 1.0]], &Device::Cpu).unwrap();
    let loss: f32 = clip_loss(&img, &txt, &local, &log_scale(100.0)).unwrap().to_scalar().unwrap();
    // Each image's one positive wins (image->text ~0); the shared caption's column spreads evenly over its two
    // images, the uniform target itself: its cross-entropy is the target's entropy ln 2, the least it can be.
    let perfect = (0.0 + (2f32.ln() + 0.0) / 2.0) / 2.0;
    assert!((loss - perfect).abs() < 1e-3, "deduplicated loss {loss} vs {perfect}");
    // The naive batch (the caption's text twice, each the other's negative) pays ln 2 on both sides for each
    // duplicate: more than the de-duplicated loss at the same perfect alignment.
    let dup = Tensor::new(&[[1f32, 0.0], [1.0, 0.0], [0.0, 1.0]], &Device::Cpu).unwrap();
    let naive: f32 = clip_loss(&img, &dup, &[0, 1, 2], &log_scale(100.0)).unwrap().to_scalar().unwrap();
    let floor = (2.0f32.ln() * 2.0 / 3.0 + 2.0f32.ln() * 2.0 / 3.0) / 2.0;
    assert!((naive - floor).abs() < 1e-3, "naive {naive} vs {floor}");
    assert!(naive > loss + 0.2);
    // Unused text rows or out-of-range indices are refused.
    assert!(clip_loss(&img, &txt, &[0, 0, 0], &log_scale(1.0)).is_err());
    assert!(clip_loss(&img, &txt, &[0, 1, 2], &log_scale(1.0)).is_err());
}

/// Four captions, each a coloured square at a place; 8 noisy images of each.
fn tiny_pairs(cfg: &ClipConfig) -> PairData {
    let s = cfg.vision.image_size;
    let captions = [
        "a red square on the left",
        "a red square on the right",
        "a blue square on the left",
        "a blue square on the right",
    ];
    let mut images = Vec::new();
    let mut caption_of = Vec::new();
    let mut noise = 1u32;
    for (c, _) in captions.iter().enumerate() {
        for _ in 0..8 {
            let mut px = vec![0f32; 3 * s * s];
            let channel = if c < 2 { 0 } else { 2 };
            let x0 = if c % 2 == 0 { 2 } else { s / 2 + 2 };
            for y in 8..s - 8 {
                for x in x0..x0 + s / 2 - 4 {
                    px[channel * s * s + y * s + x] = 1.5;
                }
            }
            for v in px.iter_mut() {
                noise = noise.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                *v += ((noise >> 8) as f32 / (1u32 << 24) as f32 - 0.5) * 0.4;
            }
            images.push(Tensor::from_vec(px, (1, 3, s, s), &Device::Cpu).unwrap());
            caption_of.push(c);
        }
    }
    PairData {
        images: Tensor::cat(&images, 0).unwrap(),
        caption_of,
        captions: captions.iter().map(|c| c.to_string()).collect(),
    }
}

fn tiny_options(steps: usize) -> PretrainOptions {
    PretrainOptions { steps, batch_size: 16, lr: 2e-3, weight_decay: 0.01, warmup_steps: 5, seed: 11, progress: false }
}

#[test]
fn one_optimizer_step_changes_the_output() {
    let cfg = tiny_openai();
    let data = tiny_pairs(&cfg);
    let tok = ClipTokenizer::new().unwrap();
    let varmap = init_varmap(&cfg, 1, &Device::Cpu).unwrap();
    let before = model_of(&varmap, &cfg);
    let pixels = data.images.narrow(0, 0, 2).unwrap();
    let f0 = before.image_features(&pixels).unwrap();
    pretrain(&varmap, &cfg, &data, &tok, &tiny_options(1)).unwrap();
    let after = model_of(&varmap, &cfg);
    let moved = max_abs_diff(&after.image_features(&pixels).unwrap(), &f0);
    assert!(moved > 1e-5, "one step did not change the image features ({moved})");
    // The model built before the step holds copies of its linear weights (the fused q/k/v, transposed
    // linears) and sees only the in-place updates of the rest (LayerNorms, embeddings): it is not the trained
    // model, only one rebuilt from the variables is.
    let stale = max_abs_diff(&before.image_features(&pixels).unwrap(), &after.image_features(&pixels).unwrap());
    assert!(stale > 1e-6, "a model built before the step computes the trained features ({stale})");
    let t0 = before.encode_text(&tok, &["a red square on the left"]).unwrap();
    let t1 = after.encode_text(&tok, &["a red square on the left"]).unwrap();
    assert!(max_abs_diff(&t0, &t1) > 1e-5, "one step did not change the text features");
}

#[test]
fn loss_goes_down_on_tiny_data_deterministically() {
    let cfg = tiny_openai();
    let data = tiny_pairs(&cfg);
    let tok = ClipTokenizer::new().unwrap();
    let run = || {
        let varmap = init_varmap(&cfg, 2, &Device::Cpu).unwrap();
        pretrain(&varmap, &cfg, &data, &tok, &tiny_options(60)).unwrap()
    };
    let a = run();
    let first = a.losses[..5].iter().sum::<f32>() / 5.0;
    let last = a.tail_loss(10);
    println!("tiny pretraining: loss {first:.3} -> {last:.3}, scale {:.1}, {:.1} s", a.logit_scales[59], a.wall_s);
    assert!(last < 0.5 * first, "loss did not halve: {first} -> {last}");
    let b = run();
    assert_eq!(a.losses, b.losses, "same seed, same losses");
    let dir = TempDir::new("plot");
    let png = dir.0.join("loss.png");
    falcon_clip::plot::loss_curve_png(&png, "tiny", &a.losses, 10).unwrap();
    assert!(std::fs::read(&png).unwrap().starts_with(b"\x89PNG"));
}
