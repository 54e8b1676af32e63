use super::*;
use crate::timing::median_ms_interleaved;
use crate::{with_mode, Mode};
use candle_core::{DType, Var};
use proptest::prelude::*;
use rand::rngs::StdRng;
use rand::SeedableRng;

type ConvFn = fn(&Tensor, &Tensor, usize, usize) -> candle::Result<Tensor>;

/// Max |a - b| over max(1, max |b|): small relative to the values' magnitude.
fn rel_diff(a: &Tensor, b: &Tensor) -> f32 {
    let a = a.to_dtype(DType::F32).unwrap();
    let b = b.to_dtype(DType::F32).unwrap();
    let diff = (&a - &b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap();
    let mag = b.abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap();
    diff / mag.max(1.0)
}

/// Output, dx and dw of `sum(conv(x, w) * r)` with `r` random (so every output position weighs differently).
fn run(conv: ConvFn, x: &Tensor, w: &Tensor, pad: usize, stride: usize, seed: u64) -> [Tensor; 3] {
    let (xv, wv) = (Var::from_tensor(x).unwrap(), Var::from_tensor(w).unwrap());
    let y = conv(xv.as_tensor(), wv.as_tensor(), pad, stride).unwrap();
    let r =
        crate::randn(&mut StdRng::seed_from_u64(seed), y.shape(), &Device::Cpu).unwrap().to_dtype(y.dtype()).unwrap();
    let grads = (&y * &r).unwrap().sum_all().unwrap().backward().unwrap();
    [y, grads.get(xv.as_tensor()).unwrap().clone(), grads.get(wv.as_tensor()).unwrap().clone()]
}

/// Fused forward and gradients against `reference` on one shape; returns the worst relative difference.
fn check(reference: ConvFn, x_shape: &[usize], w_shape: &[usize], pad: usize, stride: usize, seed: u64) -> f32 {
    let mut rng = StdRng::seed_from_u64(seed);
    let x = crate::randn(&mut rng, x_shape, &Device::Cpu).unwrap();
    let w = crate::randn(&mut rng, w_shape, &Device::Cpu).unwrap();
    let fused: ConvFn = if x_shape.len() == 3 { conv1d_fused } else { conv2d_fused };
    let ours = run(fused, &x, &w, pad, stride, seed + 1);
    let theirs = with_mode(Mode::Composed, || run(reference, &x, &w, pad, stride, seed + 1));
    assert_eq!(ours[0].dims(), theirs[0].dims(), "output shape for x {x_shape:?} w {w_shape:?} p{pad} s{stride}");
    ours.iter().zip(&theirs).map(|(a, b)| rel_diff(a, b)).fold(0.0, f32::max)
}

const TOL: f32 = 1e-4;

/// Composed, differentiable conv2d (im2col from shifted, strided views, then a batched matmul), like
/// `conv1d_reference`: the gradient reference where candle's conv2d backward fails (see
/// `candle_conv2d_backward_fails_when_height_and_width_parity_differ`).
fn conv2d_composed(x: &Tensor, w: &Tensor, p: usize, s: usize) -> candle::Result<Tensor> {
    let (b, c, _, _) = x.dims4()?;
    let (c_out, _, kh, kw) = w.dims4()?;
    let xp = x.pad_with_zeros(2, p, p)?.pad_with_zeros(3, p, p)?;
    let (ho, wo) = ((xp.dim(2)? - kh) / s + 1, (xp.dim(3)? - kw) / s + 1);
    // Every `s`-th value along `dim` from `start`: narrow, pad to a multiple of `s`, fold `s` into an axis, take 0.
    let strided = |v: &Tensor, dim: usize, start: usize, n: usize| -> candle::Result<Tensor> {
        let v = v.narrow(dim, start, (n - 1) * s + 1)?.pad_with_zeros(dim, 0, s - 1)?;
        let mut dims = v.dims().to_vec();
        dims[dim] = n;
        dims.insert(dim + 1, s);
        v.reshape(dims)?.narrow(dim + 1, 0, 1)?.squeeze(dim + 1)
    };
    let mut cols = vec![];
    for i in 0..kh {
        let rows = strided(&xp, 2, i, ho)?;
        for j in 0..kw {
            cols.push(strided(&rows, 3, j, wo)?);
        }
    }
    let cols = Tensor::stack(&cols, 2)?.reshape((b, c * kh * kw, ho * wo))?;
    w.reshape((c_out, c * kh * kw))?.broadcast_matmul(&cols)?.reshape((b, c_out, ho, wo))
}

#[test]
fn fused_conv1d_matches_reference_forward_and_backward() {
    // (B, C_in, T, C_out, K, pad, stride): odd lengths, kernel 1/3/5, padding 0..2, stride 1/2.
    let shapes = [
        (1, 1, 1, 1, 1, 0, 1),
        (2, 3, 9, 4, 3, 1, 1),
        (3, 7, 10, 5, 5, 2, 2),
        (5, 16, 7, 3, 3, 0, 2),
        (2, 2, 16, 8, 5, 2, 1),
        (4, 3, 4, 7, 5, 2, 1),
        (1, 5, 6, 2, 1, 1, 2),
        (2, 4, 3, 3, 5, 1, 2),
    ];
    for (i, &(b, c, t, co, k, p, s)) in shapes.iter().enumerate() {
        let d = check(conv1d_reference, &[b, c, t], &[co, c, k], p, s, i as u64);
        assert!(d < TOL, "conv1d x [{b},{c},{t}] w [{co},{c},{k}] p{p} s{s}: differs by {d}");
    }
}

#[test]
fn fused_conv2d_matches_candle_forward_and_backward() {
    // (B, C_in, H, W, C_out, K, pad, stride): odd and non-square sizes, kernel 1/3/5/7 (candle's backward needs
    // (H + 2p - K) % s == (W + 2p - K) % s, hence the composed reference for the mixed cases).
    let shapes = [
        (1, 1, 1, 1, 1, 1, 0, 1),
        (2, 3, 9, 7, 4, 3, 1, 2),
        (3, 7, 8, 11, 5, 5, 2, 1),
        (2, 16, 6, 6, 3, 1, 0, 2),
        (1, 3, 13, 12, 6, 7, 2, 2),
        (5, 2, 5, 5, 3, 3, 0, 1),
        (2, 4, 4, 9, 2, 5, 1, 2),
        (2, 3, 6, 7, 4, 3, 0, 2),
        (3, 3, 16, 16, 4, 3, 1, 2),
    ];
    for (i, &(b, c, h, w, co, k, p, s)) in shapes.iter().enumerate() {
        let mixed = (h + 2 * p - k) % s != (w + 2 * p - k) % s;
        let reference: ConvFn = if mixed { conv2d_composed } else { conv2d_reference };
        let d = check(reference, &[b, c, h, w], &[co, c, k, k], p, s, 100 + i as u64);
        assert!(d < TOL, "conv2d x [{b},{c},{h},{w}] w [{co},{c},{k},{k}] p{p} s{s}: differs by {d}");
    }
}

#[test]
fn fused_conv_accepts_non_contiguous_input() {
    let mut rng = StdRng::seed_from_u64(7);
    let x = crate::randn(&mut rng, (3, 6, 2), &Device::Cpu).unwrap().transpose(1, 2).unwrap(); // [3, 2, 6]
    let w = crate::randn(&mut rng, (4, 2, 3), &Device::Cpu).unwrap();
    let d = rel_diff(&conv1d_fused(&x, &w, 1, 1).unwrap(), &conv1d_reference(&x, &w, 1, 1).unwrap());
    assert!(d < TOL, "differs by {d}");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, .. ProptestConfig::default() })]

    #[test]
    fn fused_conv1d_matches_reference_on_random_shapes(
        b in 1usize..6, c in 1usize..9, co in 1usize..9, k in prop::sample::select(vec![1usize, 3, 5]),
        extra in 0usize..9, p in 0usize..3, s in 1usize..3, seed in 0u64..1000,
    ) {
        let t = (k + extra).saturating_sub(2 * p).max(1);
        prop_assume!(t + 2 * p >= k);
        let d = check(conv1d_reference, &[b, c, t], &[co, c, k], p, s, seed);
        prop_assert!(d < TOL, "conv1d x [{b},{c},{t}] w [{co},{c},{k}] p{p} s{s}: differs by {d}");
    }

    #[test]
    fn fused_conv2d_matches_candle_on_random_shapes(
        b in 1usize..6, c in 1usize..8, co in 1usize..8, k in prop::sample::select(vec![1usize, 3, 5, 7]),
        eh in 0usize..6, ew in 0usize..6, p in 0usize..3, s in 1usize..3, seed in 0u64..1000,
    ) {
        let (h, w) = ((k + eh).saturating_sub(2 * p).max(1), (k + ew).saturating_sub(2 * p).max(1));
        prop_assume!(h + 2 * p >= k && w + 2 * p >= k);
        let d = check(conv2d_composed, &[b, c, h, w], &[co, c, k, k], p, s, seed);
        prop_assert!(d < TOL, "conv2d x [{b},{c},{h},{w}] w [{co},{c},{k},{k}] p{p} s{s}: differs by {d}");
    }
}

/// Documents the candle 0.11 bug: `Tensor::conv1d`'s kernel gradient is wrong for batch > 1. Ours must match the
/// f64 composed reference always; candle's result is only printed, so a fixed candle does not fail this test.
#[test]
fn candle_conv1d_weight_grad_is_wrong() {
    let mut rng = StdRng::seed_from_u64(42);
    let x = crate::randn(&mut rng, (2, 3, 9), &Device::Cpu).unwrap();
    let w = crate::randn(&mut rng, (4, 3, 3), &Device::Cpu).unwrap();
    let f64_ref =
        |x: &Tensor, w: &Tensor, p, s| conv1d_reference(&x.to_dtype(DType::F64)?, &w.to_dtype(DType::F64)?, p, s);
    let truth = run(f64_ref, &x, &w, 1, 1, 5);
    let ours = run(conv1d_fused, &x, &w, 1, 1, 5);
    let candle_conv: ConvFn = |x, w, p, s| x.conv1d(w, p, s, 1, 1);
    let candle = run(candle_conv, &x, &w, 1, 1, 5);
    for (name, i) in [("output", 0), ("dx", 1), ("dw", 2)] {
        let d = rel_diff(&ours[i], &truth[i]);
        assert!(d < TOL, "our conv1d {name} differs from the f64 reference by {d}");
    }
    let candle_dw = rel_diff(&candle[2], &truth[2]);
    if candle_dw > 1e-3 {
        println!("candle conv1d weight gradient is still wrong for batch 2 (relative diff {candle_dw})");
    } else {
        println!("candle conv1d weight gradient now matches (relative diff {candle_dw}): its conv1d may be usable");
    }
}

/// candle 0.11's conv2d backward takes the transposed conv's output padding from the height only, so a stride-2
/// conv whose height and width leave different remainders fails its backward with a shape error. Printed only.
#[test]
fn candle_conv2d_backward_fails_when_height_and_width_parity_differ() {
    let mut rng = StdRng::seed_from_u64(3);
    let x = Var::from_tensor(&crate::randn(&mut rng, (1, 2, 6, 7), &Device::Cpu).unwrap()).unwrap();
    let w = crate::randn(&mut rng, (3, 2, 3, 3), &Device::Cpu).unwrap();
    let candle = x.as_tensor().conv2d(&w, 0, 2, 1, 1).unwrap().sum_all().unwrap().backward();
    println!("candle conv2d backward on x [1, 2, 6, 7], stride 2: {:?}", candle.err().map(|e| e.to_string()));
    let ours = conv2d_fused(x.as_tensor(), &w, 0, 2).unwrap().sum_all().unwrap().backward().unwrap();
    assert_eq!(ours.get(x.as_tensor()).unwrap().dims(), &[1, 2, 6, 7]);
}

/// Release timing at the diffusion policy's shapes: `cargo test -p falcon-kernels --release -- --ignored
/// conv_timing --nocapture`.
#[test]
#[ignore]
fn conv_timing() {
    // (op, x, w, padding, stride)
    type Case = (&'static str, &'static [usize], &'static [usize], usize, usize);
    let cases: &[Case] = &[
        ("conv1d", &[32, 256, 8], &[256, 256, 5], 2, 1),
        ("conv1d", &[32, 512, 4], &[512, 512, 5], 2, 1),
        ("conv1d", &[32, 2, 16], &[256, 2, 5], 2, 1),
        ("conv1d", &[32, 256, 8], &[512, 256, 1], 0, 1),
        ("conv2d", &[64, 3, 84, 84], &[32, 3, 3, 3], 1, 2),
        ("conv2d", &[64, 32, 42, 42], &[64, 32, 3, 3], 1, 2),
        ("conv2d", &[64, 64, 21, 21], &[64, 64, 3, 3], 1, 1),
        ("conv2d", &[64, 32, 42, 42], &[64, 32, 1, 1], 0, 2),
        ("conv2d", &[64, 64, 21, 21], &[128, 64, 1, 1], 0, 2),
    ];
    // One forward (+ backward) of `f`; `grad` makes x and w variables.
    let once = |f: ConvFn, x: &Tensor, w: &Tensor, p, s, grad: bool| -> candle::Result<()> {
        let (xv, wv) = (Var::from_tensor(x)?, Var::from_tensor(w)?);
        let (x, w) = if grad { (xv.as_tensor(), wv.as_tensor()) } else { (x, w) };
        let y = f(x, w, p, s)?;
        if grad {
            std::hint::black_box(y.sum_all()?.backward()?);
        }
        Ok(())
    };
    println!("{}", crate::timing::machine());
    println!("| op | x | w | pad | stride | reference fwd ms | fused fwd ms | reference fwd+bwd ms | fused fwd+bwd ms | speed-up |");
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for &(op, xs, ws, p, s) in cases {
        let mut rng = StdRng::seed_from_u64(1);
        let x = crate::randn(&mut rng, xs, &Device::Cpu).unwrap();
        let w = crate::randn(&mut rng, ws, &Device::Cpu).unwrap();
        // The public functions, with their dispatch, in fused mode; the references in composed mode.
        let (reference, fused): (ConvFn, ConvFn) =
            if op == "conv1d" { (conv1d_reference, conv1d) } else { (conv2d_reference, conv2d) };
        let composed = |grad| with_mode(Mode::Composed, || once(reference, &x, &w, p, s, grad));
        let fused = |grad| with_mode(Mode::Fused, || once(fused, &x, &w, p, s, grad));
        let [rf, ff, rb, fb] = median_ms_interleaved(
            5,
            [&mut || composed(false), &mut || fused(false), &mut || composed(true), &mut || fused(true)],
        )
        .unwrap();
        println!("| {op} | {xs:?} | {ws:?} | {p} | {s} | {rf:.2} | {ff:.2} | {rb:.2} | {fb:.2} | {:.2}x |", rb / fb);
    }
}

#[test]
fn second_backward_recomputes_cols_and_agrees() {
    // A batched-layout shape and a per-image one (the latter keeps every image's cols from the forward).
    for (xs, stride) in [([2, 3, 7, 6], 2), ([3, 2, 18, 18], 1)] {
        let mut rng = StdRng::seed_from_u64(9);
        let x = Var::from_tensor(&crate::randn(&mut rng, &xs[..], &Device::Cpu).unwrap()).unwrap();
        let w = Var::from_tensor(&crate::randn(&mut rng, (4, xs[1], 3, 3), &Device::Cpu).unwrap()).unwrap();
        let loss = conv2d_fused(x.as_tensor(), w.as_tensor(), 1, stride).unwrap().sqr().unwrap().sum_all().unwrap();
        let (first, second) = (loss.backward().unwrap(), loss.backward().unwrap()); // the second has no kept cols
        for v in [&x, &w] {
            let d = rel_diff(first.get(v.as_tensor()).unwrap(), second.get(v.as_tensor()).unwrap());
            assert!(d < 1e-6, "x {xs:?}: second backward differs by {d}");
        }
    }
}

/// The bias fused into the conv node: output and the gradients of x, w and the bias against conv + broadcast add.
#[test]
fn fused_bias_matches_broadcast_add_forward_and_backward() {
    let cases: [(&[usize], &[usize], usize, usize); 4] = [
        (&[3, 5, 11], &[7, 5, 3], 1, 1),
        (&[2, 4, 9], &[6, 4, 5], 2, 2),
        (&[2, 3, 9, 8], &[5, 3, 3, 3], 1, 2),
        (&[1, 2, 5, 5], &[3, 2, 1, 1], 0, 1),
    ];
    for (i, (xs, ws, p, s)) in cases.into_iter().enumerate() {
        let mut rng = StdRng::seed_from_u64(40 + i as u64);
        let x = Var::from_tensor(&crate::randn(&mut rng, xs, &Device::Cpu).unwrap()).unwrap();
        let w = Var::from_tensor(&crate::randn(&mut rng, ws, &Device::Cpu).unwrap()).unwrap();
        let b = Var::from_tensor(&crate::randn(&mut rng, ws[0], &Device::Cpu).unwrap()).unwrap();
        let conv2 = xs.len() == 4;
        let fused = if conv2 {
            conv2d_fused_with_bias(&x, &w, Some(&b), p, s)
        } else {
            conv1d_fused_with_bias(&x, &w, Some(&b), p, s)
        }
        .unwrap();
        let plain = if conv2 { conv2d_fused(&x, &w, p, s) } else { conv1d_fused(&x, &w, p, s) }.unwrap();
        let composed = add_channel_bias(plain, Some(b.as_tensor())).unwrap();
        let r = crate::randn(&mut rng, fused.shape(), &Device::Cpu).unwrap();
        let g1 = (&fused * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let g2 = (&composed * &r).unwrap().sum_all().unwrap().backward().unwrap();
        assert!(rel_diff(&fused, &composed) < TOL, "case {i}: output");
        for (name, v) in [("x", &x), ("w", &w), ("bias", &b)] {
            let d = rel_diff(g1.get(v.as_tensor()).unwrap(), g2.get(v.as_tensor()).unwrap());
            assert!(d < TOL, "case {i}: gradient of {name} differs by {d}");
        }
    }
    let x = crate::randn(&mut StdRng::seed_from_u64(1), (1, 2, 5), &Device::Cpu).unwrap();
    let w = crate::randn(&mut StdRng::seed_from_u64(2), (3, 2, 3), &Device::Cpu).unwrap();
    let wrong = Tensor::zeros(4, DType::F32, &Device::Cpu).unwrap();
    let err = conv1d_fused_with_bias(&x, &w, Some(&wrong), 1, 1).unwrap_err().to_string();
    assert!(err.contains("bias"), "{err}");
}

/// A constant input (a first layer's images) skips the input gradient; the kernel gradient is unchanged.
#[test]
fn constant_input_gets_the_same_kernel_gradient() {
    let mut rng = StdRng::seed_from_u64(11);
    let x = crate::randn(&mut rng, (2, 3, 8, 7), &Device::Cpu).unwrap();
    let w = Var::from_tensor(&crate::randn(&mut rng, (4, 3, 3, 3), &Device::Cpu).unwrap()).unwrap();
    let xv = Var::from_tensor(&x).unwrap();
    let dw = |input: &Tensor| {
        let loss = conv2d_fused(input, w.as_tensor(), 1, 2).unwrap().sqr().unwrap().sum_all().unwrap();
        let grads = loss.backward().unwrap();
        (grads.get(w.as_tensor()).unwrap().clone(), grads.get(input).is_some())
    };
    let ((dw_const, has_dx_const), (dw_var, has_dx_var)) = (dw(&x), dw(xv.as_tensor()));
    assert!(!has_dx_const && has_dx_var);
    assert!(rel_diff(&dw_const, &dw_var) < 1e-6);
}

/// Both layouts (whole batch as one matrix, one image at a time over threads) give the same output and
/// gradients of x, w and bias, on batches that split evenly and unevenly over the threads.
#[test]
fn per_image_and_batched_layouts_agree() {
    let cases: [([usize; 4], [usize; 4], usize, usize); 4] = [
        ([5, 3, 9, 8], [4, 3, 3, 3], 1, 1),
        ([2, 4, 12, 12], [6, 4, 3, 3], 1, 2),
        ([3, 2, 7, 9], [5, 2, 1, 1], 0, 2),
        ([1, 3, 6, 6], [2, 3, 3, 3], 1, 1),
    ];
    for (i, (xs, ws, p, s)) in cases.into_iter().enumerate() {
        let mut rng = StdRng::seed_from_u64(70 + i as u64);
        let x = Var::from_tensor(&crate::randn(&mut rng, &xs[..], &Device::Cpu).unwrap()).unwrap();
        let w = Var::from_tensor(&crate::randn(&mut rng, &ws[..], &Device::Cpu).unwrap()).unwrap();
        let b = Var::from_tensor(&crate::randn(&mut rng, ws[0], &Device::Cpu).unwrap()).unwrap();
        let g = Geom::new("conv2d", xs, ws, [p; 2], [s; 2]).unwrap();
        let outputs = [true, false].map(|per_image| {
            let y = apply_conv_in(&x, &w, Some(&b), g, per_image).unwrap();
            let r = crate::randn(&mut StdRng::seed_from_u64(5), y.shape(), &Device::Cpu).unwrap();
            let grads = (&y * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let grad = |v: &Var| grads.get(v.as_tensor()).unwrap().clone();
            [y.clone(), grad(&x), grad(&w), grad(&b)]
        });
        let reference = conv2d_composed(&x, &w, p, s).unwrap();
        let reference = add_channel_bias(reference, Some(b.as_tensor())).unwrap();
        assert!(rel_diff(&outputs[0][0], &reference) < TOL, "case {i}: per-image output");
        for (name, (a, b)) in ["output", "dx", "dw", "db"].iter().zip(outputs[0].iter().zip(&outputs[1])) {
            let d = rel_diff(a, b);
            assert!(d < TOL, "case {i}: {name} differs between layouts by {d}");
        }
    }
}
