//! Model tests on tiny CPU configs (seconds), plus an ignored release timing of the default config.

use candle_core::{DType, Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};
use rand::{rngs::StdRng, SeedableRng};

use super::*;
use falcon_kernels::randn;

fn tiny_config(latent_dim: usize) -> PolicyConfig {
    PolicyConfig {
        action_dim: 2,
        proprio_dim: 3,
        proprio_embed_dim: 8,
        cameras: vec![CameraConfig::new("wrist", 20, 16)],
        obs_horizon: 2,
        pred_horizon: 8,
        n_action_steps: 4,
        latent_dim,
        latent_embed_dim: 8,
        unet: UnetConfig { down_dims: vec![16, 32], kernel_size: 3, n_groups: 4, diffusion_step_embed_dim: 16 },
        vision: VisionConfig {
            channels: vec![8, 8],
            n_groups: 4,
            pooling: VisionPooling::SpatialSoftmax,
            num_keypoints: 4,
            feature_dim: 8,
            random_crop: true,
        },
        ..Default::default()
    }
}

fn fixed_obs(cfg: &PolicyConfig, b: usize, seed: u64, with_latent: bool) -> PolicyObs {
    let dev = Device::Cpu;
    let mut rng = StdRng::seed_from_u64(seed);
    let to = cfg.obs_horizon;
    let images = cfg
        .cameras
        .iter()
        .map(|c| {
            let n = randn(&mut rng, (b, to, 3, c.image_side, c.image_side), &dev).unwrap();
            ((n * 0.2).unwrap() + 0.5).unwrap().clamp(0f32, 1f32).unwrap()
        })
        .collect();
    let proprio = randn(&mut rng, (b, to, cfg.proprio_dim), &dev).unwrap();
    let latent = (with_latent && cfg.latent_dim > 0).then(|| randn(&mut rng, (b, to, cfg.latent_dim), &dev).unwrap());
    PolicyObs { images, proprio, latent }
}

fn fixed_batch(cfg: &PolicyConfig, b: usize, seed: u64) -> PolicyBatch {
    let obs = fixed_obs(cfg, b, seed, true);
    // Smooth, per-sample-distinct trajectories in [-1, 1].
    let mut v = Vec::with_capacity(b * cfg.pred_horizon * cfg.action_dim);
    for i in 0..b {
        for t in 0..cfg.pred_horizon {
            for a in 0..cfg.action_dim {
                v.push((0.3 * t as f32 + i as f32 + 1.7 * a as f32).sin() * 0.8);
            }
        }
    }
    let actions = Tensor::from_vec(v, (b, cfg.pred_horizon, cfg.action_dim), &Device::Cpu).unwrap();
    PolicyBatch { obs, actions }
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
}

#[test]
fn model_output_shapes() -> anyhow::Result<()> {
    let cfg = tiny_config(5);
    let (_vm, policy) = DiffusionPolicy::init(&cfg, &Device::Cpu)?;
    let obs = fixed_obs(&cfg, 3, 1, true);
    let cond = policy.encoder.forward(&obs, None)?;
    assert_eq!(cond.dims(), &[3, cfg.global_cond_dim()]);
    assert_eq!(cfg.global_cond_dim(), 2 * (8 + 8 + 8));
    let x = Tensor::zeros((3, cfg.pred_horizon, cfg.action_dim), DType::F32, &Device::Cpu)?;
    let ts = Tensor::new(&[0f32, 10., 99.], &Device::Cpu)?;
    let eps = policy.unet.forward(&x, &ts, &cond)?;
    assert_eq!(eps.dims(), &[3, 8, 2]);
    let chunk = policy.sample_seeded(&obs, 0)?;
    assert_eq!(chunk.dims(), &[3, 8, 2]);
    assert_eq!(policy.executable_actions(&chunk)?.dims(), &[3, 4, 2]);
    let loss = policy.compute_loss(&fixed_batch(&cfg, 3, 2), &mut StdRng::seed_from_u64(0))?;
    assert_eq!(loss.dims(), &[] as &[usize]);
    // Wrong shapes are errors, not panics.
    let bad = PolicyObs { proprio: Tensor::zeros((3, 1, 3), DType::F32, &Device::Cpu)?, ..obs.clone() };
    assert!(policy.encoder.forward(&bad, None).is_err());
    Ok(())
}

#[test]
fn model_average_pooling_and_no_camera_variants() -> anyhow::Result<()> {
    let mut cfg = tiny_config(0);
    cfg.vision.pooling = VisionPooling::Average;
    cfg.cameras.push(CameraConfig::new("head", 16, 16));
    let (_vm, policy) = DiffusionPolicy::init(&cfg, &Device::Cpu)?;
    assert_eq!(policy.sample_seeded(&fixed_obs(&cfg, 2, 3, false), 1)?.dims(), &[2, 8, 2]);
    let mut cfg = tiny_config(0);
    cfg.cameras.clear();
    let (_vm, policy) = DiffusionPolicy::init(&cfg, &Device::Cpu)?;
    assert_eq!(policy.sample_seeded(&fixed_obs(&cfg, 2, 3, false), 1)?.dims(), &[2, 8, 2]);
    Ok(())
}

#[test]
fn model_film_conditions_the_unet() -> anyhow::Result<()> {
    let dev = Device::Cpu;
    let cfg = tiny_config(0);
    let vm = VarMap::new();
    let unet = ConditionalUnet1d::new(VarBuilder::from_varmap(&vm, DType::F32, &dev), &cfg.unet, 2, 6)?;
    let mut rng = StdRng::seed_from_u64(4);
    let x = randn(&mut rng, (2, 8, 2), &dev)?;
    let ts = Tensor::new(&[5f32, 5.], &dev)?;
    let c1 = randn(&mut rng, (2, 6), &dev)?;
    let c2 = randn(&mut rng, (2, 6), &dev)?;
    let y1 = unet.forward(&x, &ts, &c1)?;
    let y1b = unet.forward(&x, &ts, &c1)?;
    let y2 = unet.forward(&x, &ts, &c2)?;
    assert_eq!(max_abs_diff(&y1, &y1b), 0.0);
    assert!(max_abs_diff(&y1, &y2) > 1e-3, "global cond has no effect");
    // The diffusion step conditions too.
    let y3 = unet.forward(&x, &Tensor::new(&[60f32, 60.], &dev)?, &c1)?;
    assert!(max_abs_diff(&y1, &y3) > 1e-3, "timestep has no effect");
    // A single residual block: cond changes the output through scale and bias.
    let block = ConditionalResidualBlock1d::new(VarBuilder::from_varmap(&vm, DType::F32, &dev).pp("b"), 4, 8, 6, 3, 4)?;
    let h = randn(&mut rng, (2, 4, 8), &dev)?;
    let d = max_abs_diff(&block.forward(&h, &c1)?, &block.forward(&h, &c2)?);
    assert!(d > 1e-3, "FiLM has no effect ({d})");
    Ok(())
}

#[test]
fn model_loss_decreases_when_overfitting_a_tiny_batch() -> anyhow::Result<()> {
    let mut cfg = tiny_config(5);
    cfg.vision.random_crop = false;
    let (vm, policy) = DiffusionPolicy::init(&cfg, &Device::Cpu)?;
    let batch = fixed_batch(&cfg, 8, 7);
    // One fixed draw of timesteps and noise: the network must memorise that mapping, whatever its (unseedable)
    // initialisation, so the check is about learning, not about the luck of the draws.
    let eval = |p: &DiffusionPolicy| -> anyhow::Result<f32> {
        Ok(p.compute_loss(&batch, &mut StdRng::seed_from_u64(1000))?.to_scalar::<f32>()?)
    };
    let before = eval(&policy)?;
    let mut opt = AdamW::new(vm.all_vars(), ParamsAdamW { lr: 3e-3, weight_decay: 1e-6, ..Default::default() })?;
    let mut ema = Ema::new(&vm, cfg.ema.clone())?;
    for _ in 0..100 {
        let loss = policy.compute_loss(&batch, &mut StdRng::seed_from_u64(1000))?;
        opt.backward_step(&loss)?;
        ema.update(&vm)?;
    }
    let after = eval(&policy)?;
    println!("tiny overfit: loss {before:.4} -> {after:.4}");
    assert!(after.is_finite());
    // With correct gradients a tiny model memorises one draw almost exactly (1.01 -> 0.0000 here); before the
    // conv1d fix the loss rose in 7 of 8 runs.
    assert!(after < 0.2 * before, "loss did not fall enough: {before} -> {after}");
    // The EMA weights build a working inference model.
    let ema_policy = DiffusionPolicy::new(ema.var_builder(DType::F32, &Device::Cpu), &cfg)?;
    assert_eq!(ema_policy.sample_seeded(&batch.obs, 0)?.dims(), &[8, 8, 2]);
    Ok(())
}

#[test]
fn model_sampling_is_deterministic_for_a_seed() -> anyhow::Result<()> {
    let cfg = tiny_config(5);
    let (_vm, policy) = DiffusionPolicy::init(&cfg, &Device::Cpu)?;
    let obs = fixed_obs(&cfg, 2, 9, true);
    let a = policy.sample_seeded(&obs, 42)?;
    let b = policy.sample_seeded(&obs, 42)?;
    let c = policy.sample_seeded(&obs, 43)?;
    assert_eq!(max_abs_diff(&a, &b), 0.0);
    assert!(max_abs_diff(&a, &c) > 0.0);
    let vals = a.flatten_all()?.to_vec1::<f32>()?;
    assert!(vals.iter().all(|v| v.is_finite() && v.abs() <= 1.0 + 1e-5), "clip_sample bounds the chunk");
    Ok(())
}

#[test]
fn model_runs_with_and_without_latent() -> anyhow::Result<()> {
    // latent_dim = 0: no z_t anywhere.
    let cfg0 = tiny_config(0);
    let (vm0, p0) = DiffusionPolicy::init(&cfg0, &Device::Cpu)?;
    assert!(!vm0.data().lock().unwrap().keys().any(|k| k.contains("latent")));
    assert_eq!(cfg0.global_cond_dim(), 2 * (8 + 8));
    let obs = fixed_obs(&cfg0, 2, 5, false);
    assert_eq!(p0.sample_seeded(&obs, 0)?.dims(), &[2, 8, 2]);
    assert!(p0.compute_loss(&fixed_batch(&cfg0, 2, 5), &mut StdRng::seed_from_u64(0))?.to_scalar::<f32>()?.is_finite());
    // latent_dim = 512 + K + 1 with K = 3: z_t conditions the sample, and without z_t the policy refuses
    // (a zero embedding is an input it never saw in training).
    let cfg = tiny_config(512 + 3 + 1);
    let (_vm, p) = DiffusionPolicy::init(&cfg, &Device::Cpu)?;
    let with = fixed_obs(&cfg, 2, 5, true);
    let other = fixed_obs(&cfg, 2, 6, true);
    let other_z = PolicyObs { latent: other.latent.clone(), ..with.clone() };
    let a = p.sample_seeded(&with, 0)?;
    let b = p.sample_seeded(&other_z, 0)?;
    assert_eq!(b.dims(), &[2, 8, 2]);
    assert!(max_abs_diff(&a, &b) > 0.0, "z_t must condition the sample");
    let without = PolicyObs { latent: None, ..with.clone() };
    let err = p.sample_seeded(&without, 0).unwrap_err();
    assert!(err.to_string().contains("conditioned on z_t"), "{err}");
    Ok(())
}

/// A field's name and a change that makes the config invalid in that field.
type BadField = (&'static str, Box<dyn Fn(&mut PolicyConfig)>);

#[test]
fn model_bad_configs_are_refused_naming_the_field() {
    let cases: Vec<BadField> = vec![
        ("action_dim", Box::new(|c| c.action_dim = 0)),
        ("proprio_dim", Box::new(|c| c.proprio_dim = 0)),
        ("n_action_steps", Box::new(|c| c.n_action_steps = 20)),
        ("pred_horizon", Box::new(|c| c.pred_horizon = 10)),
        ("unet.down_dims", Box::new(|c| c.unet.down_dims = vec![64, 100])),
        ("unet.down_dims", Box::new(|c| c.unet.down_dims.clear())),
        ("unet.kernel_size", Box::new(|c| c.unet.kernel_size = 4)),
        ("cameras[1].name", Box::new(|c| c.cameras[1].name = "wrist".into())),
        ("cameras[0].crop_side", Box::new(|c| c.cameras[0].crop_side = 100)),
        ("vision.channels", Box::new(|c| c.vision.channels = vec![16, 30])),
        ("num_inference_steps", Box::new(|c| c.num_inference_steps = 0)),
        ("num_inference_steps", Box::new(|c| c.num_inference_steps = 101)),
        ("ema.max_decay", Box::new(|c| c.ema.max_decay = 1.5)),
        ("latent_embed_dim", Box::new(|c| (c.latent_dim, c.latent_embed_dim) = (516, 0))),
    ];
    assert_eq!(PolicyConfig::default().validate(), Ok(()));
    for (field, mutate) in cases {
        let mut cfg = PolicyConfig::default();
        mutate(&mut cfg);
        let err = cfg.validate().expect_err(field);
        assert_eq!(err.field, field, "{err}");
        assert!(err.to_string().contains(field));
        assert!(DiffusionPolicy::init(&cfg, &Device::Cpu).is_err());
    }
    // Unknown fields are refused at any depth; defaults fill what is missing.
    assert!(PolicyConfig::from_json(r#"{"action_dim": 4, "bogus": 1}"#).is_err());
    assert!(PolicyConfig::from_json(r#"{"unet": {"down_dim": [8]}}"#).is_err());
    let cfg =
        PolicyConfig::from_json(r#"{"action_dim": 4, "latent_dim": 516, "unet": {"down_dims": [32, 64]}}"#).unwrap();
    assert_eq!((cfg.action_dim, cfg.latent_dim, cfg.unet.kernel_size), (4, 516, 5));
    let round = serde_json::to_string(&cfg).unwrap();
    assert_eq!(PolicyConfig::from_json(&round).unwrap(), cfg);
    let e = PolicyConfig::from_json(r#"{"pred_horizon": 18}"#).unwrap_err();
    assert!(e.to_string().contains("pred_horizon"), "{e}");
}

fn default_with_latent() -> PolicyConfig {
    PolicyConfig { latent_dim: falcon_common::msg::LATENT_DIM + 8 + 1, ..Default::default() }
}

#[test]
fn model_default_parameter_count() -> anyhow::Result<()> {
    for (name, cfg) in [("default (no z_t)", PolicyConfig::default()), ("default + z_t (K = 8)", default_with_latent())]
    {
        let (vm, _p) = DiffusionPolicy::init(&cfg, &Device::Cpu)?;
        let total = param_count(&vm);
        let group = |prefix: &str| -> usize {
            vm.data().lock().unwrap().iter().filter(|(k, _)| k.starts_with(prefix)).map(|(_, v)| v.elem_count()).sum()
        };
        println!(
            "{name}: {total} parameters ({:.2} M): unet {}, vision {}, proprio {}, latent {}; global cond {}",
            total as f64 / 1e6,
            group("unet."),
            group("obs_encoder.camera."),
            group("obs_encoder.proprio."),
            group("obs_encoder.latent."),
            cfg.global_cond_dim()
        );
        assert!(total < 10_000_000, "{name}: {total} parameters");
    }
    Ok(())
}

/// `cargo test --release -p falcon-policy model_timing -- --ignored --nocapture`
#[test]
#[ignore]
fn model_timing_default_config() -> anyhow::Result<()> {
    use std::time::Instant;
    let cfg = default_with_latent();
    let (vm, policy) = DiffusionPolicy::init(&cfg, &Device::Cpu)?;
    println!("parameters: {}", param_count(&vm));
    let mut opt = AdamW::new(vm.all_vars(), ParamsAdamW { lr: 1e-4, weight_decay: 1e-6, ..Default::default() })?;
    let mut rng = StdRng::seed_from_u64(0);
    for &b in &[32usize, 64] {
        let batch = fixed_batch(&cfg, b, 1);
        let loss = policy.compute_loss(&batch, &mut rng)?;
        opt.backward_step(&loss)?; // warm-up
        let mut times = Vec::new();
        for _ in 0..3 {
            let t0 = Instant::now();
            let loss = policy.compute_loss(&batch, &mut rng)?;
            let t1 = Instant::now();
            opt.backward_step(&loss)?;
            times.push(((t1 - t0).as_secs_f64(), t0.elapsed().as_secs_f64()));
        }
        times.sort_by(|a, b| a.1.total_cmp(&b.1));
        let (fwd, all) = times[1];
        println!(
            "train step batch {b}: {:.0} ms (forward {:.0} ms), {:.1} samples/s",
            all * 1e3,
            fwd * 1e3,
            b as f64 / all
        );
    }
    let obs = fixed_obs(&cfg, 1, 2, true);
    policy.sample_seeded(&obs, 0)?;
    let mut times: Vec<f64> = (0..5)
        .map(|s| {
            let t0 = Instant::now();
            policy.sample_seeded(&obs, s).unwrap();
            t0.elapsed().as_secs_f64()
        })
        .collect();
    times.sort_by(f64::total_cmp);
    println!("DDIM-{} sample, batch 1: {:.1} ms (median of 5)", cfg.num_inference_steps, times[2] * 1e3);
    let cond = policy.encoder.forward(&obs, None)?;
    let t0 = Instant::now();
    for _ in 0..10 {
        policy.encoder.forward(&obs, None)?;
    }
    println!("  of which obs encoding: {:.1} ms", t0.elapsed().as_secs_f64() * 1e2);
    let x = Tensor::zeros((1, cfg.pred_horizon, cfg.action_dim), DType::F32, &Device::Cpu)?;
    let ts = Tensor::new(&[10f32], &Device::Cpu)?;
    let t0 = Instant::now();
    for _ in 0..10 {
        policy.unet.forward(&x, &ts, &cond)?;
    }
    println!("  one U-Net forward: {:.1} ms", t0.elapsed().as_secs_f64() * 1e2);
    Ok(())
}

fn to_f64(b: &PolicyBatch) -> candle_core::Result<PolicyBatch> {
    let f = |t: &Tensor| t.to_dtype(DType::F64);
    Ok(PolicyBatch {
        obs: PolicyObs {
            images: b.obs.images.iter().map(f).collect::<candle_core::Result<_>>()?,
            proprio: f(&b.obs.proprio)?,
            latent: b.obs.latent.as_ref().map(f).transpose()?,
        },
        actions: f(&b.actions)?,
    })
}

/// Every parameter's gradient against central differences along a random direction. (This is what caught
/// candle 0.11's wrong conv1d kernel gradient for batches > 1.)
#[test]
fn model_gradients_match_finite_differences() -> anyhow::Result<()> {
    let mut cfg = tiny_config(5);
    cfg.vision.random_crop = false;
    // In f64 (the composed reference path; the fused f32 kernels have their own gradient tests) so central
    // differences are exact enough to compare tightly.
    let vm = VarMap::new();
    let policy = DiffusionPolicy::new(VarBuilder::from_varmap(&vm, DType::F64, &Device::Cpu), &cfg)?;
    // candle's initialisation is unseeded, and some draws put a ReLU kink inside a probe (CI failed on one,
    // twice): redraw every non-constant parameter from a seeded normal whose spread depends on its shape only
    // (1/sqrt(fan-in) for weights, 0.05 for vectors), so the test checks the very same model every run. The
    // constant ones (GroupNorm scales and shifts) keep their values.
    let mut init_rng = StdRng::seed_from_u64(11);
    let mut init: Vec<_> = vm.data().lock().unwrap().clone().into_iter().collect();
    init.sort_by(|a, b| a.0.cmp(&b.0));
    for (_, var) in &init {
        let t = var.as_tensor();
        let spread = t.broadcast_sub(&t.mean_all()?)?.sqr()?.mean_all()?.to_scalar::<f64>()?.sqrt();
        if spread > 0.0 {
            let dims = t.dims();
            let sd = match dims {
                [out, ..] if dims.len() > 1 => 1.0 / ((t.elem_count() / out) as f64).sqrt(),
                _ => 0.05,
            };
            var.set(&randn(&mut init_rng, t.shape(), &Device::Cpu)?.to_dtype(DType::F64)?.affine(sd, 0.0)?)?;
        }
    }
    let batch = to_f64(&fixed_batch(&cfg, 4, 7))?;
    let loss_at = |p: &DiffusionPolicy| -> anyhow::Result<f64> {
        Ok(p.compute_loss(&batch, &mut StdRng::seed_from_u64(1000))?.to_dtype(DType::F64)?.to_scalar::<f64>()?)
    };
    let loss = policy.compute_loss(&batch, &mut StdRng::seed_from_u64(1000))?;
    let grads = loss.backward()?;
    let mut rng = StdRng::seed_from_u64(3);
    let data = vm.data().lock().unwrap().clone();
    let mut names: Vec<_> = data.keys().cloned().collect();
    names.sort();
    let mut bad = Vec::new();
    for name in names {
        let var = &data[&name];
        let Some(g) = grads.get(var.as_tensor()) else {
            bad.push(format!("{name}: no gradient"));
            continue;
        };
        let dir = randn(&mut rng, var.shape(), &Device::Cpu)?.to_dtype(DType::F64)?;
        let dir = (&dir / dir.sqr()?.sum_all()?.sqrt()?.to_scalar::<f64>()?)?;
        let analytic = (g * &dir)?.sum_all()?.to_scalar::<f64>()?;
        let orig = var.as_tensor().copy()?;
        let eps = 1e-5;
        var.set(&(&orig + (&dir * eps)?)?)?;
        let up = loss_at(&policy)?;
        var.set(&(&orig - (&dir * eps)?)?)?;
        let down = loss_at(&policy)?;
        var.set(&orig)?;
        let numeric = (up - down) / (2.0 * eps);
        // 2% relative: a ReLU kink crossed inside the probe can shift a gradient by a few tenths of a percent; the
        // bugs this guards against were off by factors and signs.
        let tolerance = 1e-6 + 2e-2 * numeric.abs().max(analytic.abs());
        if (numeric - analytic).abs() > tolerance {
            bad.push(format!("{name}: analytic {analytic} numeric {numeric}"));
        }
    }
    assert!(bad.is_empty(), "gradient mismatches:\n{}", bad.join("\n"));
    Ok(())
}

#[test]
fn weighted_loss_averages_the_weighted_samples_and_all_zero_weights_give_zero() -> anyhow::Result<()> {
    let mut cfg = tiny_config(5);
    cfg.vision.random_crop = false;
    let (_vm, policy) = DiffusionPolicy::init(&cfg, &Device::Cpu)?;
    let batch = fixed_batch(&cfg, 2, 7);
    // The same noise and timesteps on every call: only the weights differ.
    let loss = |w: Option<&[f32]>| -> anyhow::Result<f32> {
        Ok(policy.compute_loss_weighted(&batch, w, &mut StdRng::seed_from_u64(5))?.to_scalar::<f32>()?)
    };
    let plain = loss(None)?;
    let (first, second) = (loss(Some(&[1.0, 0.0]))?, loss(Some(&[0.0, 1.0]))?);
    assert!((loss(Some(&[1.0, 1.0]))? - plain).abs() < 1e-6, "weights of 1 are the plain mean");
    assert!((loss(Some(&[3.0, 3.0]))? - plain).abs() < 1e-6, "weights are normalised");
    assert!((0.5 * (first + second) - plain).abs() < 1e-5, "{first} {second} {plain}");
    assert!((first - second).abs() > 1e-6, "the two samples' losses differ");
    assert_eq!(loss(Some(&[0.0, 0.0]))?, 0.0);
    assert!(policy.compute_loss_weighted(&batch, Some(&[1.0]), &mut StdRng::seed_from_u64(5)).is_err());
    Ok(())
}

/// A 56 px image of a noisy grey scene with a red 4 px square whose centre column is `x` (pixels).
fn blob_image(x: usize, y: usize, rng: &mut impl rand::Rng) -> Vec<f32> {
    let side = 56;
    let mut img = vec![0f32; 3 * side * side];
    for r in 0..side {
        for c in 0..side {
            let grey = 0.4 + 0.2 * rng.random::<f32>();
            let red = r.abs_diff(y) <= 2 && c.abs_diff(x) <= 2;
            for ch in 0..3 {
                img[(ch * side + r) * side + c] = if red { [0.9, 0.1, 0.1][ch] } else { grey };
            }
        }
    }
    img
}

#[test]
fn the_image_encoder_learns_where_a_small_blob_is() -> anyhow::Result<()> {
    // The arm must read a toy a few pixels wide off its wrist view: the encoder (the shipped configuration,
    // spatial-softmax keypoints) with a linear read-out, trained on where a 5 px red square lies across a
    // noisy scene, must place it on unseen images far better than its spread.
    use candle_core::Module;
    use candle_nn::linear;
    use rand::Rng;
    let device = Device::Cpu;
    let vars = VarMap::new();
    let vb = VarBuilder::from_varmap(&vars, DType::F32, &device);
    let encoder = crate::model::VisionEncoder::new(vb.pp("enc"), &crate::model::VisionConfig::default())?;
    let head = linear(64, 1, vb.pp("head"))?;
    crate::train::seeded_init(&vars, 5)?;
    let mut opt = crate::optim::AdamW::new(
        vars.data().lock().unwrap().iter().map(|(k, v)| (k.clone(), v.clone())).collect(),
        Default::default(),
    )?;
    let mut rng = StdRng::seed_from_u64(3);
    let batch = |rng: &mut StdRng, n: usize| -> anyhow::Result<(Tensor, Tensor)> {
        let (mut images, mut xs) = (Vec::new(), Vec::new());
        for _ in 0..n {
            let (x, y) = (rng.random_range(4..52), rng.random_range(4..20));
            images.extend(blob_image(x, y, rng));
            xs.push((x as f32 - 28.0) / 24.0);
        }
        Ok((Tensor::from_vec(images, (n, 3, 56, 56), &device)?, Tensor::from_vec(xs, (n, 1), &device)?))
    };
    let before: std::collections::HashMap<String, Tensor> =
        vars.data().lock().unwrap().iter().map(|(k, v)| (k.clone(), v.as_tensor().copy().unwrap())).collect();
    let predict = |images: &Tensor| -> candle_core::Result<Tensor> { head.forward(&encoder.forward(images)?) };
    for _ in 0..150 {
        let (images, xs) = batch(&mut rng, 16)?;
        let loss = (predict(&images)? - &xs)?.sqr()?.mean_all()?;
        opt.step(&loss.backward()?, 1e-3)?;
    }
    let (images, xs) = batch(&mut rng, 64)?;
    let err = (predict(&images)? - &xs)?.sqr()?.mean_all()?.to_scalar::<f32>()?.sqrt();
    let spread = xs.sqr()?.mean_all()?.to_scalar::<f32>()?.sqrt();
    eprintln!("blob column: rms error {err:.3} against a spread of {spread:.3} (units of 24 px)");
    for name in before.keys() {
        let now = vars.data().lock().unwrap()[name].as_tensor().copy()?;
        let change = (&now - &before[name])?.sqr()?.mean_all()?.to_scalar::<f32>()?.sqrt();
        let scale = before[name].sqr()?.mean_all()?.to_scalar::<f32>()?.sqrt();
        // The gradient reaches every layer down to the stem (a trained read-out over frozen random features
        // could place the blob too).
        assert!(change > 1e-4, "{name} moved by {change:.2e} (rms {scale:.2e})");
    }
    assert!(err < 0.3 * spread, "rms error {err} against a spread of {spread}");
    Ok(())
}
