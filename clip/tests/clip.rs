//! Loader, refusal and equality tests against candle-transformers' CLIP on random weights.

use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use falcon_clip::bench::{candle_transformers_config, vit_b32_three_view_forward_ms};
use falcon_clip::{ClipConfig, ClipModel};

/// A temporary model folder, deleted on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("falcon-clip-{name}-{}", std::process::id()));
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

/// Random weights created by our constructor (then nudged so LayerNorm weights / biases are not exactly 1 / 0).
fn random_varmap(cfg: &ClipConfig, nudge: bool) -> VarMap {
    let varmap = VarMap::new();
    ClipModel::new(VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu), cfg).unwrap();
    if nudge {
        for var in varmap.all_vars() {
            let noise = Tensor::randn(0f32, 0.05, var.shape(), &Device::Cpu).unwrap();
            var.set(&(var.as_tensor() + noise).unwrap()).unwrap();
        }
    }
    varmap
}

fn write_folder(dir: &Path, cfg: &ClipConfig, varmap: &VarMap) {
    std::fs::write(dir.join("config.json"), cfg.to_hf_json().to_string()).unwrap();
    varmap.save(dir.join("model.safetensors")).unwrap();
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims());
    (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar().unwrap()
}

#[test]
fn matches_candle_transformers_on_random_weights() {
    let cfg = ClipConfig::tiny();
    let dir = TempDir::new("equal");
    write_folder(&dir.0, &cfg, &random_varmap(&cfg, true));
    let ours = ClipModel::load(&dir.0, &Device::Cpu).unwrap();
    assert_eq!(ours.config(), &cfg);
    let weights = dir.0.join("model.safetensors");
    let vb = unsafe { VarBuilder::from_mmaped_safetensors(&[&weights], DType::F32, &Device::Cpu) }.unwrap();
    let theirs =
        candle_transformers::models::clip::ClipModel::new(vb, &candle_transformers_config(&cfg).unwrap()).unwrap();

    let s = cfg.vision.image_size;
    let pixels = Tensor::randn(0f32, 1f32, (2, 3, s, s), &Device::Cpu).unwrap();
    let a = ours.image_features(&pixels).unwrap();
    assert_eq!(a.dims(), &[2, cfg.projection_dim]);
    let d = max_abs_diff(&a, &theirs.get_image_features(&pixels).unwrap());
    assert!(d < 1e-4, "image features differ by {d}");

    // End-of-text (the largest id) at different positions per row, and a full-length row.
    let l = cfg.text.max_position_embeddings;
    let mut ids = vec![0u32; 3 * l];
    for (i, t) in ids.iter_mut().enumerate() {
        *t = ((i * 37) % 90) as u32;
    }
    ids[3] = 99;
    ids[l + 9] = 99;
    ids[3 * l - 1] = 99;
    let ids = Tensor::from_vec(ids, (3, l), &Device::Cpu).unwrap();
    let a = ours.text_features(&ids).unwrap();
    assert_eq!(a.dims(), &[3, cfg.projection_dim]);
    let d = max_abs_diff(&a, &theirs.get_text_features(&ids).unwrap());
    assert!(d < 1e-4, "text features differ by {d}");
    // A shorter sequence too (the causal mask and positions are cut to L).
    let short = ids.narrow(1, 0, 5).unwrap();
    let d = max_abs_diff(&ours.text_features(&short).unwrap(), &theirs.get_text_features(&short).unwrap());
    assert!(d < 1e-4, "short text features differ by {d}");

    let (per_text, per_image) = theirs.forward(&pixels, &ids).unwrap();
    let ours_logits = ours.logits_per_image(&ours.image_features(&pixels).unwrap(), &a).unwrap();
    assert!(max_abs_diff(&ours_logits, &per_image) < 1e-3);
    assert_eq!(per_text.dims(), &[3, 2]);
}

#[test]
fn full_size_vit_b32_folder_loads_and_runs() {
    let t0 = Instant::now();
    let cfg = ClipConfig::vit_b_32();
    let dir = TempDir::new("vitb32");
    write_folder(&dir.0, &cfg, &random_varmap(&cfg, false));
    let t_write = t0.elapsed();
    let model = ClipModel::load(&dir.0, &Device::Cpu).unwrap();
    let t_load = t0.elapsed() - t_write;
    let rgb: Vec<u8> = (0..224 * 224 * 3).map(|i| (i * 7 % 256) as u8).collect();
    let pixels = model.preprocess(&rgb, 224, 224).unwrap().unsqueeze(0).unwrap();
    let f = model.image_features(&pixels).unwrap();
    assert_eq!(f.dims(), &[1, 512]);
    assert!(f.flatten_all().unwrap().to_vec1::<f32>().unwrap().iter().all(|v| v.is_finite()));
    println!("ViT-B/32 folder: write {t_write:.1?}, load {t_load:.1?}, total {:.1?}", t0.elapsed());
}

#[test]
fn refusals_name_the_missing_or_mismatched_thing() {
    let err = |dir: &Path| {
        let e = format!("{:#}", ClipModel::load(dir, &Device::Cpu).unwrap_err());
        println!("refused: {e}");
        e
    };
    let cfg = ClipConfig::tiny();
    let dir = TempDir::new("refuse");

    let e = err(&dir.0);
    assert!(e.contains("missing") && e.contains("config.json"), "{e}");
    std::fs::write(dir.0.join("config.json"), cfg.to_hf_json().to_string()).unwrap();
    let e = err(&dir.0);
    assert!(e.contains("missing") && e.contains("model.safetensors"), "{e}");

    // Missing config field.
    let mut j = cfg.to_hf_json();
    j["vision_config"].as_object_mut().unwrap().remove("patch_size");
    std::fs::write(dir.0.join("config.json"), j.to_string()).unwrap();
    let varmap = random_varmap(&cfg, false);
    varmap.save(dir.0.join("model.safetensors")).unwrap();
    let e = err(&dir.0);
    assert!(e.contains("vision_config.patch_size"), "{e}");

    // Wrong tensor shape.
    std::fs::write(dir.0.join("config.json"), cfg.to_hf_json().to_string()).unwrap();
    let name = "vision_model.encoder.layers.1.mlp.fc1.weight";
    let bad = candle_core::Var::zeros((7, 5), DType::F32, &Device::Cpu).unwrap();
    let good = varmap.data().lock().unwrap().insert(name.to_string(), bad).unwrap();
    varmap.save(dir.0.join("model.safetensors")).unwrap();
    let e = err(&dir.0);
    assert!(e.contains(name) && e.contains("[7, 5]") && e.contains("[96, 48]"), "{e}");

    // Missing tensor.
    varmap.data().lock().unwrap().insert(name.to_string(), good);
    varmap.data().lock().unwrap().remove("text_projection.weight");
    varmap.save(dir.0.join("model.safetensors")).unwrap();
    let e = err(&dir.0);
    assert!(e.contains("text_projection.weight"), "{e}");
}

#[test]
fn wrong_inputs_are_refused() {
    let cfg = ClipConfig::tiny();
    let varmap = VarMap::new();
    let model = ClipModel::new(VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu), &cfg).unwrap();
    let pixels = Tensor::zeros((1, 3, 24, 24), DType::F32, &Device::Cpu).unwrap();
    assert!(model.image_features(&pixels).is_err());
    let too_long = Tensor::zeros((1, cfg.text.max_position_embeddings + 1), DType::U32, &Device::Cpu).unwrap();
    assert!(model.text_features(&too_long).is_err());
    let out_of_vocab = Tensor::new(&[[1u32, 100]], &Device::Cpu).unwrap();
    assert!(model.text_features(&out_of_vocab).is_err());
}

/// `cargo test -p falcon-clip --release -- --ignored clip_timing --nocapture`
#[test]
#[ignore = "release timing run; ViT-B/32 on 3 views takes seconds"]
fn clip_timing() {
    let (ours, theirs) = vit_b32_three_view_forward_ms(5).unwrap();
    println!(
        "ViT-B/32 image_features, 3x224x224, median of 5: ours {ours:.1} ms, candle-transformers {theirs:.1} ms, \
         ratio {:.2}x",
        theirs / ours
    );
}

#[test]
fn profile_sees_the_matmuls() {
    let cfg = ClipConfig::tiny();
    let varmap = VarMap::new();
    let model = ClipModel::new(VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu), &cfg).unwrap();
    let s = cfg.vision.image_size;
    let pixels = Tensor::zeros((2, 3, s, s), DType::F32, &Device::Cpu).unwrap();
    falcon_kernels::profile::start();
    model.image_features(&pixels).unwrap();
    let calls = falcon_kernels::profile::stop();
    // Other tests may run meanwhile, so look for this model's shapes rather than exact counts.
    let (d, tokens) = (cfg.vision.encoder.hidden_size, 2 * cfg.vision.num_positions());
    let qkv: &[Vec<usize>] = &[vec![tokens, d], vec![d, 3 * d]];
    let n = calls.iter().filter(|c| c.op == "linear" && c.shapes == qkv).count();
    assert!(n >= cfg.vision.encoder.num_hidden_layers, "{calls:?}");
    assert!(calls.iter().any(|c| c.op == "linear" && c.shapes == [vec![2, d], vec![d, cfg.projection_dim]]));
    let heads = cfg.vision.encoder.num_attention_heads;
    let attention = calls.iter().filter(|c| c.op == "attention" && c.params == [2, tokens / 2, heads]).count();
    assert!(attention >= cfg.vision.encoder.num_hidden_layers, "{calls:?}");

    // Frozen weights (a loaded checkpoint) take the packed linear where the CPU has AVX-512.
    let vb = falcon_clip::bench::frozen_random_weights(&Device::Cpu, |vb| ClipModel::new(vb, &cfg).map(drop)).unwrap();
    let frozen = ClipModel::new(vb, &cfg).unwrap();
    falcon_kernels::profile::start();
    frozen.image_features(&pixels).unwrap();
    let calls = falcon_kernels::profile::stop();
    let packed = calls.iter().filter(|c| c.op == "linear_packed" && c.shapes == qkv).count();
    if falcon_kernels::packed::available() {
        assert!(packed >= cfg.vision.encoder.num_hidden_layers, "{calls:?}");
    } else {
        assert_eq!(packed, 0);
    }
}
