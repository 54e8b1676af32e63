//! `falcon bench kernels`: each fused kernel against its composed candle reference (and PyTorch when one is
//! installed), then the two whole workloads the project lives with: one training step of the shipped
//! diffusion policy and one CLIP ViT-B/32 forward over three 224x224 views, each with a per-op profile
//! (every kernel call of one step replayed on its own, composed and fused), all measured in the same run.

use std::collections::BTreeMap;
use std::path::PathBuf;

use candle_core::Device;
use clap::Args;
use falcon_kernels::bench::{
    run_torch_script, shapes_label, standard_shapes, time_op_call, time_op_forward, torch_timings, OpTiming,
    TorchOutput,
};
use falcon_kernels::profile::{self, OpCall};
use falcon_kernels::timing::{median, median_ms, median_ms_composed_fused};
use falcon_kernels::{with_mode, Mode};
use falcon_policy::model::synthetic::TrainingStep;
use falcon_policy::model::DiffusionPolicy;
use rand::{rngs::StdRng, SeedableRng};

#[derive(Debug, Args)]
pub struct KernelBenchArgs {
    /// Timed repetitions per measurement (median reported, after a warm-up).
    #[arg(long, default_value_t = 5)]
    pub runs: usize,
    /// Skip the CLIP ViT-B/32 workload (it allocates ~600 MB of weights).
    #[arg(long)]
    pub skip_clip: bool,
    /// The PyTorch comparison script for single ops (run only if the interpreter can import torch).
    #[arg(long, default_value = "scripts/bench_kernels_torch.py")]
    pub torch_script: PathBuf,
    /// The PyTorch script for the two whole workloads (same shapes, same architecture).
    #[arg(long, default_value = "scripts/bench_workloads_torch.py")]
    pub torch_workloads: PathBuf,
    /// Python interpreter with torch (e.g. a virtual environment's `bin/python`).
    #[arg(long, env = "FALCON_PYTHON", default_value = "python3")]
    pub python: String,
    /// Profile rows to print per workload (largest composed time first).
    #[arg(long, default_value_t = 12)]
    pub top: usize,
    /// Rounds of PyTorch against ours per workload, alternating (each round `--runs` runs of each side): the
    /// ratio is the median of the rounds' ratios, so load that comes and goes on the machine hits both.
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
}

/// PyTorch's whole-workload timings, measured in rounds that alternate with ours.
struct TorchRounds {
    /// `(torch_ms, ours_ms)` per round.
    rounds: Vec<(f64, f64)>,
    params: u64,
}

impl TorchRounds {
    /// `rounds` x (the PyTorch script on `workload` alone, then `ours`), or `None` without a PyTorch.
    fn measure(
        args: &KernelBenchArgs,
        workload: &str,
        mut ours: impl FnMut() -> anyhow::Result<f64>,
    ) -> anyhow::Result<Option<Self>> {
        let mut rounds = Vec::new();
        let mut params = 0;
        for _ in 0..args.rounds.max(1) {
            let out = run_torch_script(&args.python, &args.torch_workloads, args.runs, &["--only", workload]);
            let Some(&(torch_ms, p)) =
                out.as_ref().map(|o| parse_workloads(&o.lines)).unwrap_or_default().get(workload)
            else {
                return Ok(None);
            };
            params = p;
            rounds.push((torch_ms, ours()?));
        }
        Ok(Some(Self { rounds, params }))
    }

    /// The PyTorch line of a workload: times and ratio (median over rounds), every round's ratio, and
    /// whether the ported model has our size.
    fn line(&self, our_params: usize) -> String {
        let ratios: Vec<f64> = self.rounds.iter().map(|(t, o)| o / t).collect();
        let each: Vec<String> = ratios.iter().map(|r| format!("{r:.2}x")).collect();
        format!(
            "PyTorch {:.0} ms, ours fused {:.0} ms (ours / PyTorch = {:.2}x, median of {} alternating rounds: {}; PyTorch model {} parameters{})",
            median(&self.rounds.iter().map(|r| r.0).collect::<Vec<_>>()),
            median(&self.rounds.iter().map(|r| r.1).collect::<Vec<_>>()),
            median(&ratios),
            self.rounds.len(),
            each.join(" "),
            self.params,
            if self.params as usize == our_params { ", same as ours" } else { ", DIFFERENT from ours" }
        )
    }
}

fn op_table(title: &str, rows: &[OpTiming], torch: Option<&[falcon_kernels::bench::TorchTiming]>) {
    println!("\n{title}");
    println!(
        "  {:<11} {:<48} {:>11} {:>10} {:>7} {:>10}",
        "op", "shapes [params]", "composed", "fused", "ratio", "torch"
    );
    for r in rows {
        let t = torch.and_then(|t| t.iter().find(|t| t.op == r.op && t.shapes == r.shapes));
        println!(
            "  {:<11} {:<48} {:>8.2} ms {:>7.2} ms {:>6.2}x {:>10}",
            r.op,
            r.shapes,
            r.composed_ms,
            r.fused_ms,
            r.ratio(),
            t.map_or("-".to_string(), |t| format!("{:.2} ms", t.torch_ms))
        );
    }
}

/// Recorded calls grouped by op and shapes, with their count, in first-seen order.
fn group(calls: Vec<OpCall>) -> Vec<(OpCall, usize)> {
    let mut order: Vec<(OpCall, usize)> = Vec::new();
    let mut index: BTreeMap<String, usize> = BTreeMap::new();
    for c in calls {
        let key = format!("{} {}", c.op, shapes_label(&c));
        match index.get(&key) {
            Some(&i) => order[i].1 += 1,
            None => {
                index.insert(key, order.len());
                order.push((c, 1));
            }
        }
    }
    order
}

/// Per-op profile: each distinct call timed on its own, times its count; prints the largest and the totals
/// against the measured whole (the rest is what no kernel covers: candle's matmuls, element-wise glue,
/// the optimiser, allocation).
fn profile_table(
    title: &str,
    grouped: &[(OpCall, usize)],
    forward_only: bool,
    runs: usize,
    top: usize,
    whole: (f64, f64),
) -> anyhow::Result<()> {
    let mut rows = Vec::new();
    for (call, count) in grouped {
        let t = if forward_only { time_op_forward(call, runs)? } else { time_op_call(call, runs)? };
        rows.push((t, *count));
    }
    let mut by_op: BTreeMap<String, (f64, f64, usize)> = BTreeMap::new();
    for (t, n) in &rows {
        let e = by_op.entry(t.op.clone()).or_default();
        e.0 += t.composed_ms * *n as f64;
        e.1 += t.fused_ms * *n as f64;
        e.2 += n;
    }
    println!(
        "\n{title}: per op ({}), summed over one step",
        if forward_only { "forward" } else { "forward + backward" }
    );
    println!("  {:<11} {:>6} {:>12} {:>11} {:>7}", "op", "calls", "composed", "fused", "ratio");
    let mut ops: Vec<_> = by_op.into_iter().collect();
    ops.sort_by(|a, b| b.1 .0.total_cmp(&a.1 .0));
    let (mut sc, mut sf) = (0.0, 0.0);
    for (op, (c, f, n)) in &ops {
        println!("  {:<11} {:>6} {:>9.1} ms {:>8.1} ms {:>6.2}x", op, n, c, f, c / f);
        sc += c;
        sf += f;
    }
    println!("  {:<11} {:>6} {:>9.1} ms {:>8.1} ms", "sum", "", sc, sf);
    println!(
        "  {:<11} {:>6} {:>9.1} ms {:>8.1} ms   (measured whole minus the sum)",
        "other",
        "",
        (whole.0 - sc).max(0.0),
        (whole.1 - sf).max(0.0)
    );
    rows.sort_by(|a, b| (b.0.composed_ms * b.1 as f64).total_cmp(&(a.0.composed_ms * a.1 as f64)));
    println!("  largest calls:");
    for (t, n) in rows.iter().take(top) {
        println!(
            "    {n:>3}x {:<11} {:<46} {:>8.2} -> {:>7.2} ms ({:.2}x)",
            t.op,
            t.shapes,
            t.composed_ms,
            t.fused_ms,
            t.ratio()
        );
    }
    Ok(())
}

fn policy_workload(args: &KernelBenchArgs, with_torch: bool) -> anyhow::Result<()> {
    let cfg = falcon_policy::model::synthetic::training_workload_config();
    let dev = Device::Cpu;
    let mut rng = StdRng::seed_from_u64(0);
    let b = 32;
    let (varmap, policy) = DiffusionPolicy::init(&cfg, &dev)?;
    let mut step = TrainingStep::new(&cfg, &varmap, b, &mut rng, &dev)?;
    let whole = median_ms_composed_fused(args.runs, || step.run(&policy, &mut rng, 1e-5))?;
    println!(
        "\ndiffusion policy train step ({:.2} M parameters, batch {b}, two 56 px cameras): composed {:.0} ms, fused {:.0} ms, {:.2}x; {:.1} vs {:.1} samples/s",
        falcon_policy::model::param_count(&varmap) as f64 / 1e6,
        whole.0,
        whole.1,
        whole.0 / whole.1,
        b as f64 / whole.0 * 1e3,
        b as f64 / whole.1 * 1e3
    );
    let torch = if with_torch {
        TorchRounds::measure(args, "policy_train_step", || {
            Ok(with_mode(Mode::Fused, || median_ms(args.runs, || step.run(&policy, &mut rng, 1e-5)))?)
        })?
    } else {
        None
    };
    println!("  {}", torch_line(torch.as_ref(), falcon_policy::model::param_count(&varmap)));
    profile::start();
    let _ = policy.compute_loss(&step.batch, &mut rng)?;
    let calls = group(profile::stop());
    profile_table("diffusion policy train step", &calls, false, args.runs, args.top, whole)
}

fn clip_workload(args: &KernelBenchArgs, with_torch: bool) -> anyhow::Result<()> {
    let vit = falcon_clip::bench::VitB32Bench::new()?;
    let (ours_fused, theirs) = with_mode(Mode::Fused, || vit.both_ms(args.runs))?;
    let (ours_composed, theirs2) = with_mode(Mode::Composed, || vit.both_ms(args.runs))?;
    let theirs = theirs.min(theirs2);
    println!(
        "\nCLIP ViT-B/32 image features, 3 x 224 x 224: candle-transformers {theirs:.0} ms, ours composed {ours_composed:.0} ms, ours fused {ours_fused:.0} ms ({:.2}x vs candle-transformers)",
        theirs / ours_fused
    );
    let dev = Device::Cpu;
    let cfg = falcon_clip::ClipConfig::vit_b_32();
    // Frozen weights, as the coordinator loads them: the profile then records the packed linears that run.
    let (vb, sizes) =
        falcon_clip::bench::frozen_random_weights_named(&dev, |vb| falcon_clip::ClipModel::new(vb, &cfg).map(drop))?;
    let model = falcon_clip::ClipModel::new(vb, &cfg)?;
    let s = cfg.vision.image_size;
    let pixels = falcon_kernels::randn(&mut StdRng::seed_from_u64(1), (3, 3, s, s), &dev)?;
    let vision_params: usize = sizes
        .iter()
        .filter(|(name, _)| name.starts_with("vision_model") || name.starts_with("visual_projection"))
        .map(|(_, n)| n)
        .sum();
    let torch = if with_torch {
        TorchRounds::measure(args, "clip_vit_b32_3views", || with_mode(Mode::Fused, || vit.ours_ms(args.runs)))?
    } else {
        None
    };
    drop(vit);
    println!("  {}", torch_line(torch.as_ref(), vision_params));
    profile::start();
    let _ = model.image_features(&pixels)?;
    let calls = group(profile::stop());
    profile_table("CLIP ViT-B/32, 3 views", &calls, true, args.runs, args.top, (ours_composed, ours_fused))
}

pub fn run(args: &KernelBenchArgs) -> anyhow::Result<()> {
    println!("machine: {}; the kernels use {} threads", crate::machine::describe(), falcon_kernels::threads());
    println!("medians of {} runs; composed and fused alternate run by run", args.runs);
    let mut rows = Vec::new();
    for call in standard_shapes() {
        rows.push(time_op_call(&call, args.runs)?);
    }
    let torch = torch_timings(&args.python, &args.torch_script, args.runs);
    match &torch {
        Some((TorchOutput { version, threads, .. }, _)) => {
            println!("PyTorch {version} on {threads} threads (torch.set_num_threads), ours on {}", falcon_kernels::threads())
        }
        None => println!(
            "PyTorch: `{}` cannot import torch or its script failed (set --python or FALCON_PYTHON); the torch columns stay empty",
            args.python
        ),
    }
    op_table("ops, forward + backward", &rows, torch.as_ref().map(|(_, t)| t.as_slice()));
    policy_workload(args, torch.is_some())?;
    if !args.skip_clip {
        clip_workload(args, torch.is_some())?;
    }
    Ok(())
}

/// `workload -> (torch_ms, params)` from the workload script's JSON lines.
pub(crate) fn parse_workloads(out: &str) -> BTreeMap<String, (f64, u64)> {
    out.lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| Some((v["workload"].as_str()?.to_string(), (v["torch_ms"].as_f64()?, v["params"].as_u64()?))))
        .collect()
}

/// The PyTorch line of a workload, or why there is none.
fn torch_line(torch: Option<&TorchRounds>, our_params: usize) -> String {
    torch.map_or_else(|| "PyTorch: not measured".to_string(), |t| t.line(our_params))
}
