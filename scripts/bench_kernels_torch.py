#!/usr/bin/env python3
"""PyTorch reference timings for the fused CPU kernels in `falcon-kernels` (see kernels/src/bench.rs).

Times the same op calls as `falcon_kernels::bench::standard_shapes()` forward + backward (gradients for every
input of a random-weighted sum of the output), on as many CPU threads as the Rust kernels use (`--threads`,
which `falcon bench kernels` passes), median of N runs after one warm-up. Prints torch's version and the
threads it runs on first, then one JSON line per call:

    {"torch": "2.5.1", "threads": 2}
    {"op": "group_norm", "shapes": "[[32, 256, 8], [256], [256]] [8]", "torch_ms": 0.41}

`shapes` is the same label the Rust side prints (`format!("{:?} {:?}", shapes, params)`), so lines can be
matched to Rust timings by (op, shapes). Other calls (for example a recorded training step) can be passed as
JSON lines on stdin with `--stdin`: {"op": "conv1d", "shapes": [[32, 64, 16], [128, 64, 5]], "params": [2, 1]}.

Usage: python3 scripts/bench_kernels_torch.py --threads N [--runs 15] [--stdin]
"""
import argparse
import json
import statistics
import sys
import time

import torch
import torch.nn.functional as F

STANDARD = [
    ("group_norm", [[32, 256, 8], [256], [256]], [8]),
    ("group_norm", [[32, 512, 4], [512], [512]], [8]),
    ("mish", [[32, 256, 8]], []),
    ("film", [[32, 256, 8], [32, 256], [32, 256]], []),
    ("group_norm", [[64, 32, 42, 42], [32], [32]], [8]),
    ("layer_norm", [[3, 50, 768], [768], [768]], []),
    ("quick_gelu", [[3, 50, 3072]], []),
    ("softmax", [[36, 50, 50]], []),
    ("gelu", [[9216, 512]], []),
    ("silu", [[9216, 512]], []),
]


def input_shapes(op, shapes):
    """The full input list, filling in per-channel shapes from x as the Rust side does."""
    x = shapes[0]
    if op == "group_norm":
        return [x, shapes[1] if len(shapes) > 1 else [x[1]], shapes[2] if len(shapes) > 2 else [x[1]]]
    if op == "layer_norm":
        return [x, shapes[1] if len(shapes) > 1 else [x[-1]], shapes[2] if len(shapes) > 2 else [x[-1]]]
    if op == "film":
        return [x, shapes[1] if len(shapes) > 1 else x[:2], shapes[2] if len(shapes) > 2 else x[:2]]
    if op in ("conv1d", "conv2d"):
        return shapes[:2]
    return [x]


def forward(op, params, t):
    p = lambda i, d: params[i] if len(params) > i else d
    if op == "group_norm":
        return F.group_norm(t[0], p(0, 1), t[1], t[2], 1e-5)
    if op == "layer_norm":
        return F.layer_norm(t[0], (t[0].shape[-1],), t[1], t[2], 1e-5)
    if op == "mish":
        return F.mish(t[0])
    if op == "gelu":
        return F.gelu(t[0])  # exact erf form, like the Rust kernel
    if op == "quick_gelu":
        return t[0] * torch.sigmoid(1.702 * t[0])
    if op == "silu":
        return F.silu(t[0])
    if op == "softmax":
        return torch.softmax(t[0], dim=-1)
    if op == "film":
        extra = (1,) * (t[0].dim() - 2)
        return t[0] * t[1].view(*t[1].shape, *extra) + t[2].view(*t[2].shape, *extra)
    if op == "conv1d":
        return F.conv1d(t[0], t[1], padding=p(0, 0), stride=p(1, 1))
    if op == "conv2d":
        return F.conv2d(t[0], t[1], padding=p(0, 0), stride=p(1, 1))
    raise ValueError(f"unknown op {op}")


def time_call(op, shapes, params, runs):
    gen = torch.Generator().manual_seed(0)
    inputs = [torch.randn(s, generator=gen).requires_grad_() for s in input_shapes(op, shapes)]
    w = torch.randn(forward(op, params, inputs).shape, generator=gen)

    def step():
        for t in inputs:
            t.grad = None
        (forward(op, params, inputs) * w).sum().backward()

    step()  # warm-up
    ms = []
    for _ in range(max(runs, 1)):
        start = time.perf_counter()
        step()
        ms.append((time.perf_counter() - start) * 1e3)
    return statistics.median(ms)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=15)
    ap.add_argument("--threads", type=int, required=True, help="torch.set_num_threads: the Rust kernels' thread count")
    ap.add_argument("--stdin", action="store_true", help="read calls as JSON lines from stdin")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    # The threads torch actually takes, so the Rust side can check that both sides ran on as many.
    print(json.dumps({"torch": torch.__version__, "threads": torch.get_num_threads()}), flush=True)
    if args.stdin:
        calls = [json.loads(l) for l in sys.stdin if l.strip()]
        calls = [(c["op"], c["shapes"], c.get("params", [])) for c in calls]
    else:
        calls = STANDARD
    for op, shapes, params in calls:
        ms = time_call(op, shapes, params, args.runs)
        # Same label as the Rust `shapes_label`: Python's list repr matches Rust's `{:?}` for lists of ints.
        print(json.dumps({"op": op, "shapes": f"{shapes} {params}", "torch_ms": round(ms, 4)}), flush=True)


if __name__ == "__main__":
    main()
