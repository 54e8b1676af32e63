//! Activations: Mish, GELU (erf), quick GELU (CLIP's `x * sigmoid(1.702 x)`), SiLU, ReLU.
//!
//! candle's composed activations are several element-wise passes each (and `ops::mish`'s backward is `NaN`
//! once `exp` overflows); the fused ones are a single pass forward and a single pass backward. All of them are
//! built on [`fast_exp`], a branch-free `exp` the compiler vectorises (libm's `expf` is a scalar call).

use std::marker::PhantomData;

use candle_core::{self as candle, CpuStorage, CustomOp1, CustomOp2, Layout, Shape, Tensor};

use crate::cpu::contiguous_f32;
use crate::norm::par_rows;
use crate::profile::record;
use crate::use_fused;

/// `exp(x)` to about 2 ulp (Cephes `expf`): range reduction by `ln 2`, a degree-6 polynomial, and the exponent
/// put together from bits. Round-to-nearest uses the 1.5 * 2^23 trick so no `floor`/`round` call is needed.
/// Returns 0 below -87 and +inf above 88 (the f32 limits, without subnormals).
#[inline(always)]
pub(crate) fn fast_exp(x: f32) -> f32 {
    const MAGIC: f32 = 12_582_912.0;
    let xc = x.clamp(-87.0, 88.0);
    let t = xc * std::f32::consts::LOG2_E + MAGIC;
    let n = t - MAGIC;
    let r = xc - n * 0.693_359_4 - n * -2.121_944_4e-4;
    let mut p = 1.987_569_1e-4f32;
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 0.166_666_65;
    p = p * r + 0.5;
    let e = p * r * r + r + 1.0;
    let ni = t.to_bits().wrapping_sub(MAGIC.to_bits()) as i32;
    let y = e * f32::from_bits(((ni + 127) << 23) as u32);
    if x < -87.0 {
        0.0
    } else if x > 88.0 {
        f32::INFINITY
    } else {
        y
    }
}

/// Run `f` compiled for AVX-512 (16 lanes) or AVX2 (8 lanes), with FMA, when the CPU has them (SSE2's 4
/// lanes otherwise); `f` and what it calls are inlined into the target-feature function, so the loops inside
/// get the wider vectors. Quick GELU over [150, 3072] on one thread: 0.69 ms with AVX2, 0.42 ms with AVX-512
/// here (`cargo bench -p falcon-kernels --bench design -- qgelu` times the current path).
#[inline(always)]
pub(crate) fn with_simd<R>(f: impl FnOnce() -> R) -> R {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
        unsafe fn avx512<R>(f: impl FnOnce() -> R) -> R {
            f()
        }
        #[target_feature(enable = "avx2,fma")]
        unsafe fn avx2<R>(f: impl FnOnce() -> R) -> R {
            f()
        }
        if std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("avx512vl") {
            // Safety: the features were detected at run time.
            return unsafe { avx512(f) };
        }
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // Safety: the features were detected at run time.
            return unsafe { avx2(f) };
        }
    }
    f()
}

/// An element-wise activation with its derivative, both inlined into the fused loops.
trait Act: Send + Sync + 'static {
    const NAME: &'static str;
    const GRAD_NAME: &'static str;
    fn f(x: f32) -> f32;
    fn df(x: f32) -> f32;
}

#[inline(always)]
fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + fast_exp(-x))
}

struct MishAct;

impl Act for MishAct {
    const NAME: &'static str = "falcon-mish";
    const GRAD_NAME: &'static str = "falcon-mish-grad";

    /// `tanh(softplus(x)) = n / (n + 2)` with `n = e^x (e^x + 2)`; capping `x` at 20 keeps `n` finite and the
    /// ratio already rounds to 1 there.
    #[inline(always)]
    fn f(x: f32) -> f32 {
        let e = fast_exp(x.min(20.0));
        let n = e * (e + 2.0);
        x * (n / (n + 2.0))
    }

    #[inline(always)]
    fn df(x: f32) -> f32 {
        let e = fast_exp(x.min(20.0));
        let n = e * (e + 2.0);
        let inv = 1.0 / (n + 2.0);
        let t = n * inv;
        // 1 - t^2 = (1 - t)(1 + t) with 1 - t = 2 / (n + 2): no cancellation for large x.
        let one_minus_t2 = 2.0 * inv * (1.0 + t);
        let sig = e / (1.0 + e);
        // Past the cap the true derivative is 1 (and `x * one_minus_t2` would grow with `x`).
        if x > 20.0 {
            1.0
        } else {
            t + x * one_minus_t2 * sig
        }
    }
}

struct GeluAct;

const FRAC_1_SQRT_2PI: f32 = 0.398_942_3;

/// `erfc(z)` for `z >= 0` with relative error below 1.2e-7 (Numerical Recipes' Chebyshev fit `erfcc`), so the
/// negative GELU tail keeps its relative accuracy (`1 + erf` would cancel).
#[inline(always)]
fn erfc_pos(z: f32) -> f32 {
    let t = 1.0 / (1.0 + 0.5 * z);
    let mut p = 0.170_872_77f32;
    p = p * t - 0.822_152_23;
    p = p * t + 1.488_515_9;
    p = p * t - 1.135_204;
    p = p * t + 0.278_868_07;
    p = p * t - 0.186_288_06;
    p = p * t + 0.096_784_18;
    p = p * t + 0.374_091_96;
    p = p * t + 1.000_023_7;
    p = p * t - 1.265_512_2;
    t * fast_exp(-z * z + p)
}

/// The normal CDF `Phi(x) = (1 + erf(x / sqrt 2)) / 2`.
#[inline(always)]
fn normal_cdf(x: f32) -> f32 {
    let half_erfc = 0.5 * erfc_pos(x.abs() * std::f32::consts::FRAC_1_SQRT_2);
    if x < 0.0 {
        half_erfc
    } else {
        1.0 - half_erfc
    }
}

impl Act for GeluAct {
    const NAME: &'static str = "falcon-gelu";
    const GRAD_NAME: &'static str = "falcon-gelu-grad";

    #[inline(always)]
    fn f(x: f32) -> f32 {
        x * normal_cdf(x)
    }

    #[inline(always)]
    fn df(x: f32) -> f32 {
        normal_cdf(x) + x * FRAC_1_SQRT_2PI * fast_exp(-0.5 * x * x)
    }
}

struct QuickGeluAct;

impl Act for QuickGeluAct {
    const NAME: &'static str = "falcon-quick-gelu";
    const GRAD_NAME: &'static str = "falcon-quick-gelu-grad";

    #[inline(always)]
    fn f(x: f32) -> f32 {
        x * sigmoid(1.702 * x)
    }

    #[inline(always)]
    fn df(x: f32) -> f32 {
        let s = sigmoid(1.702 * x);
        s + 1.702 * x * s * (1.0 - s)
    }
}

struct SiluAct;

impl Act for SiluAct {
    const NAME: &'static str = "falcon-silu";
    const GRAD_NAME: &'static str = "falcon-silu-grad";

    #[inline(always)]
    fn f(x: f32) -> f32 {
        x * sigmoid(x)
    }

    #[inline(always)]
    fn df(x: f32) -> f32 {
        let s = sigmoid(x);
        s * (1.0 + x * (1.0 - s))
    }
}

struct ReluAct;

impl Act for ReluAct {
    const NAME: &'static str = "falcon-relu";
    const GRAD_NAME: &'static str = "falcon-relu-grad";

    #[inline(always)]
    fn f(x: f32) -> f32 {
        x.max(0.0)
    }

    /// 0 at `x = 0`, as candle's and PyTorch's ReLU backward.
    #[inline(always)]
    fn df(x: f32) -> f32 {
        if x > 0.0 {
            1.0
        } else {
            0.0
        }
    }
}

/// Forward of activation `A`; its backward is one [`ActGrad`] pass over `(x, grad)`.
struct ActFwd<A>(PhantomData<A>);

impl<A: Act> CustomOp1 for ActFwd<A> {
    fn name(&self) -> &'static str {
        A::NAME
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle::Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(s, l, A::NAME)?;
        let mut out = vec![0f32; x.len()];
        par_rows(&mut out, 1, |o, off| {
            with_simd(|| {
                for (v, &xv) in o.iter_mut().zip(&x[off..]) {
                    *v = A::f(xv);
                }
            })
        });
        Ok((CpuStorage::F32(out), l.shape().clone()))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> candle::Result<Option<Tensor>> {
        let g = arg.contiguous()?.apply_op2_no_bwd(&grad_res.contiguous()?, &ActGrad::<A>(PhantomData))?;
        Ok(Some(g))
    }
}

/// `grad * A'(x)`.
struct ActGrad<A>(PhantomData<A>);

impl<A: Act> CustomOp2 for ActGrad<A> {
    fn name(&self) -> &'static str {
        A::GRAD_NAME
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle::Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(s1, l1, A::GRAD_NAME)?;
        let g = contiguous_f32(s2, l2, A::GRAD_NAME)?;
        if x.len() != g.len() {
            candle::bail!("{}: {} values against {} gradients", A::GRAD_NAME, x.len(), g.len());
        }
        let mut out = vec![0f32; x.len()];
        par_rows(&mut out, 1, |o, off| {
            with_simd(|| {
                for ((v, &xv), &gv) in o.iter_mut().zip(&x[off..]).zip(&g[off..]) {
                    *v = gv * A::df(xv);
                }
            })
        });
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
}

fn apply<A: Act>(xs: &Tensor) -> candle::Result<Tensor> {
    xs.contiguous()?.apply_op1(ActFwd::<A>(PhantomData))
}

/// Mish, `x * tanh(softplus(x))`: fused kernel for f32 on CPU, candle's composed op otherwise.
pub fn mish(xs: &Tensor) -> candle::Result<Tensor> {
    record("mish", &[xs.dims()], &[]);
    if use_fused(xs) {
        apply::<MishAct>(xs)
    } else {
        mish_reference(xs)
    }
}

/// The composed candle Mish.
pub fn mish_reference(xs: &Tensor) -> candle::Result<Tensor> {
    candle_nn::ops::mish(xs)
}

/// GELU with the exact erf form (what `torch.nn.GELU()` computes).
pub fn gelu(xs: &Tensor) -> candle::Result<Tensor> {
    record("gelu", &[xs.dims()], &[]);
    if use_fused(xs) {
        apply::<GeluAct>(xs)
    } else {
        gelu_reference(xs)
    }
}

/// The composed candle GELU (erf).
pub fn gelu_reference(xs: &Tensor) -> candle::Result<Tensor> {
    xs.gelu_erf()
}

/// CLIP's activation, `x * sigmoid(1.702 x)`.
pub fn quick_gelu(xs: &Tensor) -> candle::Result<Tensor> {
    record("quick_gelu", &[xs.dims()], &[]);
    if use_fused(xs) {
        apply::<QuickGeluAct>(xs)
    } else {
        quick_gelu_reference(xs)
    }
}

/// Quick GELU in place (the fused epilogue of [`crate::linear::linear_quick_gelu`]).
pub(crate) fn quick_gelu_in_place(values: &mut [f32]) {
    with_simd(|| values.iter_mut().for_each(|v| *v = QuickGeluAct::f(*v)))
}

/// The composed candle quick GELU.
pub fn quick_gelu_reference(xs: &Tensor) -> candle::Result<Tensor> {
    xs * candle_nn::ops::sigmoid(&(xs * 1.702f64)?)?
}

/// SiLU, `x * sigmoid(x)`.
pub fn silu(xs: &Tensor) -> candle::Result<Tensor> {
    record("silu", &[xs.dims()], &[]);
    if use_fused(xs) {
        apply::<SiluAct>(xs)
    } else {
        silu_reference(xs)
    }
}

/// ReLU. candle's backward is three passes (compare, cast, multiply) and its forward runs on one thread.
pub fn relu(xs: &Tensor) -> candle::Result<Tensor> {
    record("relu", &[xs.dims()], &[]);
    if use_fused(xs) {
        apply::<ReluAct>(xs)
    } else {
        relu_reference(xs)
    }
}

/// candle's ReLU.
pub fn relu_reference(xs: &Tensor) -> candle::Result<Tensor> {
    xs.relu()
}

/// The composed candle SiLU.
pub fn silu_reference(xs: &Tensor) -> candle::Result<Tensor> {
    xs * candle_nn::ops::sigmoid(xs)?
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::{randn, with_mode, Mode};
    use candle_core::{Device, Var};
    use rand::{rngs::StdRng, SeedableRng};

    /// Largest `|a - b| / (atol + rtol |b|)` over all values: at most 1 means every value is within tolerance.
    pub(crate) fn close(a: &Tensor, b: &Tensor, rtol: f32, atol: f32) -> candle::Result<f32> {
        let a = a.flatten_all()?.to_vec1::<f32>()?;
        let b = b.flatten_all()?.to_vec1::<f32>()?;
        assert_eq!(a.len(), b.len());
        let mut worst = 0f32;
        for (x, y) in a.iter().zip(&b) {
            assert!(x.is_finite(), "non-finite fused value {x} (reference {y})");
            worst = worst.max((x - y).abs() / (atol + rtol * y.abs()));
        }
        Ok(worst)
    }

    /// Forward and input gradients of `f` on `inputs`, with a random-weighted sum so the upstream gradient
    /// is not all ones.
    pub(crate) fn run(
        f: &dyn Fn(&[Tensor]) -> candle::Result<Tensor>,
        inputs: &[Tensor],
        weight_seed: u64,
    ) -> candle::Result<(Tensor, Vec<Tensor>)> {
        let vars = inputs.iter().map(Var::from_tensor).collect::<candle::Result<Vec<_>>>()?;
        let ts: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
        let y = f(&ts)?;
        let w = randn(&mut StdRng::seed_from_u64(weight_seed), y.shape(), &Device::Cpu)?;
        let grads = (&y * &w)?.sum_all()?.backward()?;
        let gs = vars.iter().map(|v| grads.get(v).expect("gradient").clone()).collect();
        Ok((y, gs))
    }

    /// Compare `f` in fused mode against `reference` in composed mode (so whatever public kernel the
    /// reference calls is composed too) on `inputs`, forward and every input gradient.
    pub(crate) fn check(
        name: &str,
        f: &dyn Fn(&[Tensor]) -> candle::Result<Tensor>,
        reference: &dyn Fn(&[Tensor]) -> candle::Result<Tensor>,
        inputs: &[Tensor],
        rtol: f32,
        atol: f32,
    ) -> candle::Result<()> {
        let (y, g) = with_mode(Mode::Fused, || run(f, inputs, 99))?;
        let (yr, gr) = with_mode(Mode::Composed, || run(reference, inputs, 99))?;
        let e = close(&y, &yr, rtol, atol)?;
        assert!(e <= 1.0, "{name}: forward off by {e}x tolerance");
        for (i, (a, b)) in g.iter().zip(&gr).enumerate() {
            let e = close(a, b, rtol, atol)?;
            assert!(e <= 1.0, "{name}: gradient of input {i} off by {e}x tolerance");
        }
        Ok(())
    }

    #[test]
    fn fast_exp_matches_std() {
        for i in -1970..=1990 {
            let x = i as f32 * 0.0441;
            let (a, b) = (fast_exp(x), x.exp());
            assert!((a - b).abs() <= 4e-7 * b, "exp({x}): {a} vs {b}");
        }
        assert_eq!(fast_exp(-1e30), 0.0);
        assert_eq!(fast_exp(1e30), f32::INFINITY);
    }

    #[test]
    fn fused_mish_matches_candle_forward_and_backward() -> candle::Result<()> {
        let dev = Device::Cpu;
        let xs: Vec<f32> = (-60..60).map(|i| i as f32 * 0.25).chain([100.0, -100.0]).collect();
        let n = xs.len();
        let x = candle::Var::from_vec(xs.clone(), n, &dev)?;
        let ours = mish(x.as_tensor())?;
        let x_small = Tensor::from_vec(xs[..n - 2].to_vec(), n - 2, &dev)?;
        let theirs = candle_nn::ops::mish(&x_small)?;
        let diff = (ours.narrow(0, 0, n - 2)? - &theirs)?.abs()?.max(0)?.to_scalar::<f32>()?;
        assert!(diff < 1e-5, "forward differs by {diff}");
        let grads = ours.sum_all()?.backward()?;
        let g = grads.get(&x).unwrap().to_vec1::<f32>()?;
        for (i, &xv) in xs.iter().enumerate() {
            let h = 1e-2f32;
            let fd = (MishAct::f(xv + h) - MishAct::f(xv - h)) / (2.0 * h);
            assert!((g[i] - fd).abs() < 1e-2, "grad at {xv}: {} vs {fd}", g[i]);
            assert!(g[i].is_finite());
        }
        Ok(())
    }

    type Op = fn(&Tensor) -> candle::Result<Tensor>;
    const OPS: [(&str, Op, Op); 5] = [
        ("relu", relu, relu_reference),
        ("mish", mish, mish_reference),
        ("gelu", gelu, gelu_reference),
        ("quick_gelu", quick_gelu, quick_gelu_reference),
        ("silu", silu, silu_reference),
    ];

    #[test]
    fn fused_activations_match_reference_on_random_shapes() -> candle::Result<()> {
        let mut rng = StdRng::seed_from_u64(1);
        for (name, op, reference) in OPS {
            for shape in [vec![1], vec![7, 13], vec![3, 77, 769], vec![1400, 769]] {
                let x = (randn(&mut rng, shape.as_slice(), &Device::Cpu)? * 3.0)?;
                check(name, &|t| op(&t[0]), &|t| reference(&t[0]), &[x], 1e-4, 1e-5)?;
            }
            // Non-contiguous input: a transposed view of the variable.
            let x = randn(&mut rng, (13, 49), &Device::Cpu)?;
            check(name, &|t| op(&t[0].t()?), &|t| reference(&t[0].t()?), &[x], 1e-4, 1e-5)?;
        }
        Ok(())
    }

    #[test]
    fn fused_activations_are_finite_and_exact_on_extreme_inputs() -> candle::Result<()> {
        let xs = [-1e30f32, -1e4, -100.0, -30.0, -9.0, 0.0, 9.0, 30.0, 100.0, 1e4, 1e30];
        for (name, op, _) in OPS {
            let x = Var::from_slice(&xs, xs.len(), &Device::Cpu)?;
            let y = op(x.as_tensor())?;
            let g = y.sum_all()?.backward()?.get(&x).unwrap().to_vec1::<f32>()?;
            for ((&xv, &yv), &gv) in xs.iter().zip(&y.to_vec1::<f32>()?).zip(&g) {
                assert!(yv.is_finite() && gv.is_finite(), "{name}({xv}) = {yv}, grad {gv}");
                // Far tails: identity on the right, zero on the left.
                if xv >= 30.0 {
                    assert!((yv - xv).abs() <= 1e-6 * xv && (gv - 1.0).abs() < 1e-6, "{name}({xv}) = {yv}, {gv}");
                }
                if xv <= -100.0 {
                    assert!(yv.abs() < 1e-20 && gv.abs() < 1e-20, "{name}({xv}) = {yv}, grad {gv}");
                }
            }
        }
        Ok(())
    }
}
