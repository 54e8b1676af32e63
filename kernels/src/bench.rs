//! Op-level benchmark: each kernel call (recorded by [`crate::profile`] or from [`standard_shapes`]) timed
//! forward + backward with the composed candle reference and with the fused kernel, and optionally in PyTorch
//! through `scripts/bench_kernels_torch.py` (same op list, same labels).

use std::path::Path;

use candle_core::{self as candle, Device, Tensor, Var};
use rand::{rngs::StdRng, SeedableRng};

use crate::profile::OpCall;
use crate::timing::median_ms_composed_fused;

/// Forward + backward time of one op call, composed against fused (median milliseconds).
#[derive(Debug, Clone, PartialEq)]
pub struct OpTiming {
    pub op: String,
    pub shapes: String,
    pub composed_ms: f64,
    pub fused_ms: f64,
}

impl OpTiming {
    /// Speed-up of the fused kernel (composed / fused).
    pub fn ratio(&self) -> f64 {
        self.composed_ms / self.fused_ms
    }
}

/// The label of a call: its input shapes and parameters, e.g. `[[32, 256, 8], [256], [256]] [8]`.
/// `scripts/bench_kernels_torch.py` prints the same text (Python's `f"{shapes} {params}"`).
pub fn shapes_label(call: &OpCall) -> String {
    format!("{:?} {:?}", call.shapes, call.params)
}

/// Input shapes of a call, filling in the per-channel ones from `x` where only `x` was given.
fn input_shapes(call: &OpCall) -> candle::Result<Vec<Vec<usize>>> {
    let Some(x) = call.shapes.first() else { candle::bail!("{}: no input shape recorded", call.op) };
    let given = |i: usize, default: Vec<usize>| call.shapes.get(i).cloned().unwrap_or(default);
    let need =
        |n: usize| if x.len() < n { candle::bail!("{}: input {x:?} has fewer than {n} axes", call.op) } else { Ok(()) };
    Ok(match call.op {
        "group_norm" => {
            need(2)?;
            vec![x.clone(), given(1, vec![x[1]]), given(2, vec![x[1]])]
        }
        "layer_norm" => {
            need(1)?;
            let d = vec![x[x.len() - 1]];
            vec![x.clone(), given(1, d.clone()), given(2, d)]
        }
        "film" => {
            need(2)?;
            vec![x.clone(), given(1, x[..2].to_vec()), given(2, x[..2].to_vec())]
        }
        "linear" | "linear_packed" => {
            if call.shapes.len() < 2 {
                candle::bail!("linear: needs input and weight shapes");
            }
            let (m, n) = (x[0], call.shapes[1].get(1).copied().unwrap_or(0));
            let mut shapes = call.shapes[..2].to_vec();
            if param(call, 0, 0) == 1 {
                shapes.push(vec![n]);
            }
            if param(call, 1, 0) == 1 {
                shapes.push(vec![m, n]);
            }
            shapes
        }
        "conv1d" | "conv2d" | "matmul" => {
            if call.shapes.len() < 2 {
                candle::bail!("{}: needs input and kernel shapes", call.op);
            }
            call.shapes[..2].to_vec()
        }
        _ => vec![x.clone()],
    })
}

fn param(call: &OpCall, i: usize, default: usize) -> usize {
    call.params.get(i).copied().unwrap_or(default)
}

/// The op itself, through the public (fused-or-reference) entry points.
fn forward(call: &OpCall, t: &[Tensor]) -> candle::Result<Tensor> {
    match call.op {
        "group_norm" => crate::group_norm(&t[0], param(call, 0, 1), &t[1], &t[2], 1e-5),
        "layer_norm" => crate::layer_norm(&t[0], &t[1], &t[2], 1e-5),
        "mish" => crate::mish(&t[0]),
        "gelu" => crate::gelu(&t[0]),
        "quick_gelu" => crate::quick_gelu(&t[0]),
        "silu" => crate::silu(&t[0]),
        "relu" => crate::relu(&t[0]),
        "softmax" => crate::softmax_last_dim(&t[0]),
        "film" => crate::film(&t[0], &t[1], &t[2]),
        "conv1d" => crate::conv1d(&t[0], &t[1], param(call, 0, 0), param(call, 1, 1)),
        "conv2d" => crate::conv2d(&t[0], &t[1], param(call, 0, 0), param(call, 1, 1)),
        // Not a kernel of this crate (candle's matmul either way); timed so profiles account for it.
        "matmul" => t[0].matmul(&t[1]),
        "linear" => {
            let bias = (param(call, 0, 0) == 1).then(|| &t[2]);
            crate::linear(&t[0], &t[1], bias, linear_residual(call, t))
        }
        "linear_packed" => packed_linear(call, t)?.forward_with_residual(&t[0], linear_residual(call, t)),
        "attention" => crate::self_attention(&t[0], param(call, 0, 1), param(call, 1, 1), param(call, 2, 1), None),
        other => candle::bail!("bench: unknown op {other}"),
    }
}

/// The residual input of a recorded linear call (the last tensor when its second parameter is set).
fn linear_residual<'a>(call: &OpCall, t: &'a [Tensor]) -> Option<&'a Tensor> {
    (param(call, 1, 0) == 1).then(|| &t[t.len() - 1])
}

/// The layer of a recorded `linear_packed` call: its `[K, N]` weight packed (where the CPU can) as a frozen
/// model's [`crate::nn::Linear`] is; with fused kernels off it runs candle's matmul on the unpacked weight.
fn packed_linear(call: &OpCall, t: &[Tensor]) -> candle::Result<crate::nn::Linear> {
    let bias = (param(call, 0, 0) == 1).then(|| t[2].clone());
    crate::nn::Linear::from_parts(t[1].t()?, bias)
}

/// Time one call forward + backward (gradients for every input, of a random-weighted sum of the output),
/// composed and fused alternating, `runs` times each after a warm-up.
pub fn time_op_call(call: &OpCall, runs: usize) -> candle::Result<OpTiming> {
    let mut rng = StdRng::seed_from_u64(0);
    let inputs = input_shapes(call)?
        .iter()
        .map(|s| Var::from_tensor(&crate::randn(&mut rng, s.as_slice(), &Device::Cpu)?))
        .collect::<candle::Result<Vec<_>>>()?;
    let ts: Vec<Tensor> = inputs.iter().map(|v| v.as_tensor().clone()).collect();
    let w = crate::randn(&mut rng, forward(call, &ts)?.shape(), &Device::Cpu)?;
    let (composed_ms, fused_ms) = median_ms_composed_fused::<candle::Error>(runs, || {
        let grads = (forward(call, &ts)? * &w)?.sum_all()?.backward()?;
        std::hint::black_box(grads);
        Ok(())
    })?;
    Ok(OpTiming { op: call.op.to_string(), shapes: shapes_label(call), composed_ms, fused_ms })
}

/// Time one call forward only (inference), composed and fused, like [`time_op_call`].
pub fn time_op_forward(call: &OpCall, runs: usize) -> candle::Result<OpTiming> {
    let mut rng = StdRng::seed_from_u64(0);
    let ts = input_shapes(call)?
        .iter()
        .map(|s| crate::randn(&mut rng, s.as_slice(), &Device::Cpu))
        .collect::<candle::Result<Vec<_>>>()?;
    // Packed once, as at model load, not inside the timed call.
    let layer = (call.op == "linear_packed").then(|| packed_linear(call, &ts)).transpose()?;
    let (composed_ms, fused_ms) = median_ms_composed_fused::<candle::Error>(runs, || {
        let y = match &layer {
            Some(l) => l.forward_with_residual(&ts[0], linear_residual(call, &ts))?,
            None => forward(call, &ts)?,
        };
        std::hint::black_box(y);
        Ok(())
    })?;
    Ok(OpTiming { op: call.op.to_string(), shapes: shapes_label(call), composed_ms, fused_ms })
}

/// Representative calls from one training step: the diffusion-policy U-Net, the vision encoder and CLIP
/// ViT-B/32 over 3 camera views.
pub fn standard_shapes() -> Vec<OpCall> {
    let call = |op, shapes: &[&[usize]], params: &[usize]| OpCall {
        op,
        shapes: shapes.iter().map(|s| s.to_vec()).collect(),
        params: params.to_vec(),
    };
    vec![
        call("group_norm", &[&[32, 256, 8], &[256], &[256]], &[8]),
        call("group_norm", &[&[32, 512, 4], &[512], &[512]], &[8]),
        call("mish", &[&[32, 256, 8]], &[]),
        call("film", &[&[32, 256, 8], &[32, 256], &[32, 256]], &[]),
        call("group_norm", &[&[64, 32, 42, 42], &[32], &[32]], &[8]),
        call("layer_norm", &[&[3, 50, 768], &[768], &[768]], &[]),
        call("quick_gelu", &[&[3, 50, 3072]], &[]),
        call("softmax", &[&[36, 50, 50]], &[]),
        call("gelu", &[&[9216, 512]], &[]),
        call("silu", &[&[9216, 512]], &[]),
    ]
}

/// One line of `scripts/bench_kernels_torch.py` output.
#[derive(Debug, Clone, PartialEq)]
pub struct TorchTiming {
    pub op: String,
    pub shapes: String,
    pub torch_ms: f64,
}

/// Whether `python` (an interpreter path or name) can import torch.
pub fn has_torch(python: &str) -> bool {
    std::process::Command::new(python).args(["-c", "import torch"]).output().is_ok_and(|o| o.status.success())
}

/// What a PyTorch script printed, after its first line (`{"torch": "2.5.1", "threads": 2}`).
#[derive(Debug, Clone, PartialEq)]
pub struct TorchOutput {
    /// torch's version.
    pub version: String,
    /// The intra-op threads torch ran on (`torch.get_num_threads()` after the script set them).
    pub threads: usize,
    /// The script's other lines.
    pub lines: String,
}

/// `python script --runs N --threads T [extra_args]`, with `T` the kernels' own thread count so both sides
/// use the same cores; `None` (saying why) if the interpreter lacks torch, the script fails, or torch did not
/// take `T` threads.
pub fn run_torch_script(python: &str, script: &Path, runs: usize, extra_args: &[&str]) -> Option<TorchOutput> {
    if !has_torch(python) {
        return None;
    }
    let threads = crate::threads();
    let out = std::process::Command::new(python)
        .arg(script)
        .args(["--runs", &runs.to_string(), "--threads", &threads.to_string()])
        .args(extra_args)
        .output()
        .ok()?;
    if !out.status.success() {
        eprintln!("{} failed: {}", script.display(), String::from_utf8_lossy(&out.stderr));
        return None;
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    let Some(parsed) = parse_torch_output(&stdout) else {
        eprintln!("{}: no `{{\"torch\": .., \"threads\": ..}}` first line in its output", script.display());
        return None;
    };
    if parsed.threads != threads {
        eprintln!(
            "{}: torch ran on {} threads, not the {threads} asked: not compared",
            script.display(),
            parsed.threads
        );
        return None;
    }
    Some(parsed)
}

/// The header line (torch's version and threads) and the rest of a script's output.
fn parse_torch_output(stdout: &str) -> Option<TorchOutput> {
    let (first, rest) = stdout.split_once('\n').unwrap_or((stdout, ""));
    let version = string_field(first, "torch")?;
    let threads = number_field(first, "threads")?.parse().ok()?;
    Some(TorchOutput { version, threads, lines: rest.to_string() })
}

/// Run the PyTorch op script at `script` (median of `runs`) if `python` can import torch; `None` otherwise or
/// when the script fails. Lines are matched to [`OpTiming`]s by `(op, shapes)`.
pub fn torch_timings(python: &str, script: &Path, runs: usize) -> Option<(TorchOutput, Vec<TorchTiming>)> {
    let out = run_torch_script(python, script, runs, &[])?;
    let timings = out.lines.lines().filter_map(parse_torch_line).collect();
    Some((out, timings))
}

/// The string value of `"key": "value"` in a line of the scripts' `json.dumps` (labels have no quotes).
fn string_field(line: &str, key: &str) -> Option<String> {
    let rest = &line[line.find(&format!("\"{key}\""))? + key.len() + 2..];
    let rest = &rest[rest.find('"')? + 1..];
    Some(rest[..rest.find('"')?].to_string())
}

/// The text of the number in `"key": 1.5`.
fn number_field<'a>(line: &'a str, key: &str) -> Option<&'a str> {
    let rest = &line[line.find(&format!("\"{key}\""))? + key.len() + 2..];
    let rest = rest.trim_start_matches([' ', ':']);
    Some(rest[..rest.find([',', '}']).unwrap_or(rest.len())].trim())
}

/// Parse `{"op": "..", "shapes": "..", "torch_ms": 1.5}`.
fn parse_torch_line(line: &str) -> Option<TorchTiming> {
    Some(TorchTiming {
        op: string_field(line, "op")?,
        shapes: string_field(line, "shapes")?,
        torch_ms: number_field(line, "torch_ms")?.parse().ok()?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_standard_call_and_conv_runs() -> candle::Result<()> {
        // Tiny versions of every op, 1 run each: checks the dispatch and input shapes, not speed.
        let mut calls: Vec<OpCall> = standard_shapes()
            .into_iter()
            .map(|mut c| {
                c.shapes = vec![c.shapes[0].iter().map(|&d| d.min(8)).collect()];
                c
            })
            .collect();
        calls.push(OpCall { op: "conv1d", shapes: vec![vec![2, 3, 9], vec![4, 3, 3]], params: vec![1, 1] });
        calls.push(OpCall { op: "conv2d", shapes: vec![vec![2, 3, 6, 6], vec![4, 3, 3, 3]], params: vec![1, 2] });
        for call in &calls {
            let t = time_op_call(call, 1)?;
            assert!(t.composed_ms >= 0.0 && t.fused_ms >= 0.0, "{t:?}");
        }
        // The inference-only kernels, as CLIP profiles record them.
        let inference = [
            OpCall { op: "linear", shapes: vec![vec![6, 8], vec![8, 5]], params: vec![1, 1] },
            OpCall { op: "linear", shapes: vec![vec![6, 8], vec![8, 5]], params: vec![0, 0] },
            OpCall { op: "linear_packed", shapes: vec![vec![6, 8], vec![8, 5]], params: vec![1, 1] },
            OpCall { op: "attention", shapes: vec![vec![6, 3 * 8]], params: vec![2, 3, 2] },
        ];
        for call in &inference {
            let t = time_op_forward(call, 1)?;
            assert!(t.composed_ms >= 0.0 && t.fused_ms >= 0.0, "{t:?}");
        }
        Ok(())
    }

    /// Every op name a kernel records into profiles (`record("name", ..)` in this crate's sources) must be
    /// one the benchmark can replay: a profile table of a workload otherwise fails on its first new op.
    #[test]
    fn every_recorded_op_can_be_replayed() -> candle::Result<()> {
        let sources = [
            include_str!("activation.rs"),
            include_str!("attention.rs"),
            include_str!("conv.rs"),
            include_str!("film.rs"),
            include_str!("linear.rs"),
            include_str!("norm.rs"),
            include_str!("softmax.rs"),
        ];
        const NEEDLE: &str = "record(\"";
        let mut names: Vec<&str> = sources
            .iter()
            .flat_map(|s| s.match_indices(NEEDLE).map(move |(i, _)| &s[i + NEEDLE.len()..]))
            .filter_map(|rest| rest.split('"').next())
            .collect();
        names.sort_unstable();
        names.dedup();
        assert!(names.len() >= 10, "found only {names:?}");
        for name in names {
            let call = match name {
                "conv1d" => OpCall { op: "conv1d", shapes: vec![vec![2, 3, 9], vec![4, 3, 3]], params: vec![1, 1] },
                "conv2d" => {
                    OpCall { op: "conv2d", shapes: vec![vec![2, 3, 6, 6], vec![4, 3, 3, 3]], params: vec![1, 1] }
                }
                "linear" | "linear_packed" => OpCall {
                    op: if name == "linear" { "linear" } else { "linear_packed" },
                    shapes: vec![vec![6, 8], vec![8, 5]],
                    params: vec![1, 1],
                },
                "attention" => OpCall { op: "attention", shapes: vec![vec![6, 3 * 8]], params: vec![2, 3, 2] },
                "group_norm" => {
                    OpCall { op: "group_norm", shapes: vec![vec![2, 4, 5], vec![4], vec![4]], params: vec![2] }
                }
                "layer_norm" => {
                    OpCall { op: "layer_norm", shapes: vec![vec![2, 3, 8], vec![8], vec![8]], params: vec![] }
                }
                "film" => OpCall { op: "film", shapes: vec![vec![2, 4, 5], vec![2, 4], vec![2, 4]], params: vec![] },
                other => OpCall { op: other, shapes: vec![vec![3, 7]], params: vec![] },
            };
            let inputs = input_shapes(&call)?
                .iter()
                .map(|s| Tensor::zeros(s.as_slice(), candle::DType::F32, &Device::Cpu))
                .collect::<candle::Result<Vec<_>>>()?;
            forward(&call, &inputs).map_err(|e| candle::Error::Msg(format!("recorded op {name}: {e}")))?;
        }
        Ok(())
    }

    #[test]
    fn torch_lines_parse() {
        let line = r#"{"op": "group_norm", "shapes": "[[32, 256, 8], [256], [256]] [8]", "torch_ms": 0.125}"#;
        let t = parse_torch_line(line).unwrap();
        assert_eq!(
            (t.op.as_str(), t.shapes.as_str(), t.torch_ms),
            ("group_norm", "[[32, 256, 8], [256], [256]] [8]", 0.125)
        );
        assert_eq!(t.shapes, shapes_label(&standard_shapes()[0]));
        let out = parse_torch_output(&format!("{{\"torch\": \"2.5.1+cpu\", \"threads\": 2}}\n{line}\n")).unwrap();
        assert_eq!((out.version.as_str(), out.threads), ("2.5.1+cpu", 2));
        assert_eq!(out.lines.lines().filter_map(parse_torch_line).collect::<Vec<_>>(), vec![t]);
        assert!(parse_torch_output(line).is_none(), "an output without the header line is refused");
    }

    /// `cargo test -p falcon-kernels --release -- --ignored kernel_timing --nocapture`
    #[test]
    #[ignore]
    fn kernel_timing() -> candle::Result<()> {
        println!("{}", crate::timing::machine());
        println!("{:<11} {:<36} {:>12} {:>10} {:>7}", "op", "shapes", "composed ms", "fused ms", "ratio");
        for call in standard_shapes() {
            let t = time_op_call(&call, 15)?;
            println!("{:<11} {:<36} {:>12.3} {:>10.3} {:>6.2}x", t.op, t.shapes, t.composed_ms, t.fused_ms, t.ratio());
        }
        Ok(())
    }
}
