//! `falcon bench coordinator`: milliseconds per `z_t` tick (three camera frames and both states through CLIP,
//! the adapter and the phase head: what the coordinator does every 100 ms) with the shipped checkpoint and
//! with a full-size ViT-B/32 CLIP (random weights, an adapter of its width), alternating round by round; and,
//! when a PyTorch is installed, PyTorch/transformers-architecture CLIP image features of the same three
//! 224 px views on the same thread count, alternating with our ViT-B/32 tick.

use std::path::PathBuf;

use anyhow::Context;
use candle_core::{DType, Device};
use candle_nn::{VarBuilder, VarMap};
use clap::Args;
use falcon_common::msg::{ArmState, BaseState, Camera, CameraFrame, Pose};
use falcon_coordinator::clip_encoder::ClipCoordinator;
use falcon_coordinator::model::checkpoint::{init_adapter, ClipReference, CoordinatorMeta, TaskPrompts};
use falcon_coordinator::model::frozen_clip::FrozenClip;
use falcon_coordinator::model::{CoordinatorCheckpoint, CoordinatorConfig};
use falcon_coordinator::{CoordinatorObservation, LatentEncoder};
use falcon_kernels::timing::median;
use falcon_policy::checkpoint::TrainingRecord;
use falcon_policy::dataset::Normalizer;
use falcon_tasks::Task;

#[derive(Debug, Args)]
pub struct CoordinatorBenchArgs {
    /// The shipped coordinator checkpoint.
    #[arg(long, default_value = "models/t1/coordinator")]
    pub checkpoint: PathBuf,
    /// Ticks timed per round (median reported).
    #[arg(long, default_value_t = 50)]
    pub ticks: usize,
    /// Rounds; each times the shipped coordinator, then the ViT-B/32 one (then PyTorch, if installed).
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
    /// Skip the ViT-B/32 coordinator (it writes ~300 MB of random weights to a temporary folder).
    #[arg(long)]
    pub skip_vit_b32: bool,
    /// Python with torch for the comparison.
    #[arg(long, env = "FALCON_PYTHON", default_value = "python3")]
    pub python: String,
    #[arg(long, default_value = "scripts/bench_workloads_torch.py")]
    pub torch_workloads: PathBuf,
}

fn observation(side: u32) -> CoordinatorObservation {
    let frame = |camera: Camera, shade: u8| CameraFrame {
        camera,
        seq: 1,
        stamp_ns: 1,
        width: side,
        height: side,
        rgb8: (0..side * side * 3).map(|i| shade.wrapping_add((i % 241) as u8)).collect(),
    };
    CoordinatorObservation {
        stamp_ns: 1,
        wrist: frame(Camera::Wrist, 10),
        body: frame(Camera::Body, 90),
        head: frame(Camera::Head, 170),
        arm: ArmState { seq: 1, stamp_ns: 1, ee_pose: Pose::IDENTITY, joint_positions: [0.0; 6], gripper: 0.0 },
        base: BaseState {
            seq: 1,
            stamp_ns: 1,
            velocity: [0.2, 0.0, 0.0],
            pitch: 0.0,
            height: 0.3,
            projected_gravity: [0.0, 0.0, -1.0],
            angular_velocity: [0.0; 3],
            joint_positions: [0.0; 12],
            joint_velocities: [0.0; 12],
        },
    }
}

/// Median milliseconds of `ticks` encodes (after one warm-up).
fn tick_ms(encoder: &mut dyn LatentEncoder, obs: &CoordinatorObservation, ticks: usize) -> anyhow::Result<f64> {
    encoder.encode(obs)?;
    let mut samples = Vec::with_capacity(ticks);
    for _ in 0..ticks.max(1) {
        let t0 = std::time::Instant::now();
        encoder.encode(obs)?;
        samples.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    Ok(median(&samples))
}

/// A ViT-B/32 CLIP folder with random weights and a coordinator checkpoint over it, in `dir`.
fn vit_b32_coordinator(dir: &std::path::Path, task: &Task) -> anyhow::Result<ClipCoordinator> {
    let cfg = falcon_clip::ClipConfig::vit_b_32();
    let varmap = VarMap::new();
    falcon_clip::ClipModel::new(VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu), &cfg)?;
    falcon_clip::save_model_folder(&dir.join("clip"), &cfg, &varmap)?;
    drop(varmap);
    let clip = FrozenClip::load(&dir.join("clip"), &Device::Cpu)?;
    let mut config = CoordinatorConfig::default();
    config.adapter.clip_dim = clip.dim();
    let (vars, _) = init_adapter(&config, &Device::Cpu)?;
    let weights = vars
        .data()
        .lock()
        .map_err(|_| anyhow::anyhow!("VarMap lock"))?
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
        .collect();
    let meta = CoordinatorMeta {
        kind: String::new(),
        format: 0,
        config,
        task: TaskPrompts::of(task),
        clip: ClipReference {
            path: PathBuf::from("../clip"),
            weights_sha256: clip.weights_sha256.clone(),
            logit_scale: clip.logit_scale()?,
        },
        proprio_stats: Normalizer { min: vec![-1.0; 18], max: vec![1.0; 18] },
        training: TrainingRecord::default(),
        weights_sha256: String::new(),
    };
    CoordinatorCheckpoint::save(&dir.join("coordinator"), meta, &weights)?;
    ClipCoordinator::load(&dir.join("coordinator"), task)
}

pub fn run(args: &CoordinatorBenchArgs) -> anyhow::Result<()> {
    println!("machine: {}; the kernels use {} threads", crate::machine::describe(), falcon_kernels::threads());
    let meta: serde_json::Value = serde_json::from_slice(
        &std::fs::read(args.checkpoint.join(falcon_coordinator::model::checkpoint::META_FILE))
            .with_context(|| format!("reading the coordinator checkpoint {}", args.checkpoint.display()))?,
    )?;
    let task = Task::load(meta["task"]["id"].as_str().context("checkpoint without task.id")?)?;
    let mut shipped = ClipCoordinator::load(&args.checkpoint, &task)?;
    // The frames the shipped checkpoints were trained on: the simulator's 64 px renders.
    let small_side = 64;
    let tmp = std::env::temp_dir().join(format!("falcon-bench-coordinator-{}", std::process::id()));
    let mut vit = if args.skip_vit_b32 { None } else { Some(vit_b32_coordinator(&tmp, &task)?) };
    let (obs_small, obs_224) = (observation(small_side), observation(224));
    // Per round: shipped ms/tick, ViT-B/32 ms/tick, PyTorch ms.
    type Round = (f64, Option<f64>, Option<f64>);
    let mut rows: Vec<Round> = Vec::new();
    for round in 0..args.rounds.max(1) {
        let ours_small = tick_ms(&mut shipped, &obs_small, args.ticks)?;
        let ours_vit = match vit.as_mut() {
            Some(v) => Some(tick_ms(v, &obs_224, args.ticks)?),
            None => None,
        };
        let torch = if vit.is_some() {
            falcon_kernels::bench::run_torch_script(
                &args.python,
                &args.torch_workloads,
                args.ticks.min(20),
                &["--only", "clip_vit_b32_3views"],
            )
            .and_then(|o| crate::bench_kernels::parse_workloads(&o.lines).get("clip_vit_b32_3views").map(|w| w.0))
        } else {
            None
        };
        println!(
            "round {}: shipped {ours_small:.2} ms/tick; ViT-B/32 {}; PyTorch CLIP image features {}",
            round + 1,
            ours_vit.map_or("-".into(), |v| format!("{v:.1} ms/tick")),
            torch.map_or("not measured".into(), |t| format!("{t:.1} ms"))
        );
        rows.push((ours_small, ours_vit, torch));
    }
    let _ = std::fs::remove_dir_all(&tmp);
    let med = |f: &dyn Fn(&Round) -> Option<f64>| {
        let v: Vec<f64> = rows.iter().filter_map(f).collect();
        (!v.is_empty()).then(|| median(&v))
    };
    println!(
        "z_t tick, median of {} rounds x {} ticks: shipped coordinator ({}) {:.2} ms at {small_side} px",
        rows.len(),
        args.ticks,
        args.checkpoint.display(),
        med(&|r| Some(r.0)).unwrap_or(f64::NAN)
    );
    if let Some(v) = med(&|r| r.1) {
        println!("  full ViT-B/32 (random weights) at 224 px: {v:.1} ms per tick");
    }
    let ratios: Vec<f64> = rows.iter().filter_map(|r| Some(r.1? / r.2?)).collect();
    if !ratios.is_empty() {
        println!(
            "  ours (whole tick: preprocessing, CLIP, adapter, phase head) / PyTorch (CLIP image features only), same 3 views and threads: {:.2}x (median of the rounds' ratios)",
            median(&ratios)
        );
    } else if vit.is_some() {
        println!("  PyTorch: not measured (set --python or FALCON_PYTHON to an interpreter with torch)");
    }
    Ok(())
}
