//! The coordination-aware contrastive loss (paper Sec. IV-D.1, Eq. 3-7).
//!
//! For a batch of B samples: `z_bar_i`, the temporal mean of `z_t` over the observation window; `a_bar_i^arm`
//! and `a_bar_i^quad`, the means of each side's (normalised) action chunk over the prediction horizon; the
//! joint action `u_i = [a_bar_i^arm; a_bar_i^quad]`. Two MLP heads map `z_bar_i` to `v_i` and `u_i` to `w_i`
//! (both L2-normalised, so `v^T w` is a cosine). A derangement `lambda` (no fixed point) builds the hard
//! negatives `u_i^(arm) = [a_bar_i^arm; a_bar_lambda(i)^quad]` and `u_i^(quad) = [a_bar_lambda(i)^arm;
//! a_bar_i^quad]`, encoded as `w_i^(arm)`, `w_i^(quad)`.
//!
//! `L_z->u`: for each `v_i` the candidates `C` are every coordinated `w_j` and every mismatched `w_j^(arm)`,
//! `w_j^(quad)` of the batch (3B), the positive `w_i`. `L_u->z`: for each `w_i` the candidates are every `v_j`,
//! the positive `v_i`. `L_coord = (L_z->u + L_u->z) / 2`, InfoNCE with temperature `tau` in both directions.

use candle_core::{Module, Result, Tensor, D};
use candle_nn::{linear, Linear, VarBuilder};
use falcon_clip::unit as unit_rows;
use rand::Rng;

use super::config::ContrastiveConfig;

/// A uniformly random cyclic permutation of `0..n` (Sattolo's algorithm): `perm[i] != i` for every `i` when
/// `n >= 2`. Panics for `n < 2`, where no derangement exists.
pub fn derangement<R: Rng + ?Sized>(n: usize, rng: &mut R) -> Vec<usize> {
    assert!(n >= 2, "a derangement needs at least two samples, got {n}");
    let mut perm: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        let j = rng.random_range(0..i); // j < i, never i itself: the result is one n-cycle
        perm.swap(i, j);
    }
    perm
}

/// Two-layer MLP, GELU between.
#[derive(Debug, Clone)]
struct Mlp {
    fc1: Linear,
    fc2: Linear,
}

impl Mlp {
    fn new(vb: VarBuilder, d_in: usize, hidden: usize, d_out: usize) -> Result<Self> {
        Ok(Self { fc1: linear(d_in, hidden, vb.pp("fc1"))?, fc2: linear(hidden, d_out, vb.pp("fc2"))? })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.fc2.forward(&self.fc1.forward(x)?.gelu_erf()?)
    }
}

/// The projection heads `z_bar -> v` and `u -> w` (variables `z_head.*`, `u_head.*`).
#[derive(Debug, Clone)]
pub struct ProjectionHeads {
    z_head: Mlp,
    u_head: Mlp,
    temperature: f64,
}

impl ProjectionHeads {
    pub fn new(vb: VarBuilder, cfg: &ContrastiveConfig, latent_dim: usize, joint_action_dim: usize) -> Result<Self> {
        Ok(Self {
            z_head: Mlp::new(vb.pp("z_head"), latent_dim, cfg.hidden, cfg.embed_dim)?,
            u_head: Mlp::new(vb.pp("u_head"), joint_action_dim, cfg.hidden, cfg.embed_dim)?,
            temperature: cfg.temperature as f64,
        })
    }

    /// `z_window [B, T_obs, Z]`, `arm_actions [B, H, A_arm]`, `quad_actions [B, H, A_quad]` (normalised),
    /// `perm` a derangement of `0..B` -> `L_coord`.
    pub fn loss(
        &self,
        z_window: &Tensor,
        arm_actions: &Tensor,
        quad_actions: &Tensor,
        perm: &[usize],
    ) -> Result<Tensor> {
        let v = unit_rows(&self.z_head.forward(&z_window.mean(1)?)?)?;
        let (u, u_arm, u_quad) = joint_actions(arm_actions, quad_actions, perm)?;
        let w = |u: &Tensor| unit_rows(&self.u_head.forward(u)?);
        coordination_loss(&v, &w(&u)?, &w(&u_arm)?, &w(&u_quad)?, self.temperature)
    }
}

/// Horizon means of both sides and the joint actions: coordinated `u`, and the mismatched `u^(arm)` (the
/// arm's own with another sample's base) and `u^(quad)` (another sample's arm with the base's own), each
/// `[B, A_arm + A_quad]`.
pub fn joint_actions(arm: &Tensor, quad: &Tensor, perm: &[usize]) -> Result<(Tensor, Tensor, Tensor)> {
    let (arm_bar, quad_bar) = (arm.mean(1)?, quad.mean(1)?);
    if perm.len() != arm_bar.dim(0)? || perm.iter().enumerate().any(|(i, &j)| i == j) {
        candle_core::bail!("joint_actions: the permutation must be a derangement of the batch");
    }
    let index = Tensor::from_vec(perm.iter().map(|&j| j as u32).collect::<Vec<_>>(), perm.len(), arm.device())?;
    let (arm_other, quad_other) = (arm_bar.index_select(&index, 0)?, quad_bar.index_select(&index, 0)?);
    let u = Tensor::cat(&[&arm_bar, &quad_bar], 1)?;
    let u_arm = Tensor::cat(&[&arm_bar, &quad_other], 1)?;
    let u_quad = Tensor::cat(&[&arm_other, &quad_bar], 1)?;
    Ok((u, u_arm, u_quad))
}

/// Mean cross-entropy of `logits [B, C]` with the positive of row `i` in column `i`.
fn info_nce_diagonal(logits: &Tensor) -> Result<Tensor> {
    let b = logits.dim(0)?;
    let log_p = candle_nn::ops::log_softmax(logits, D::Minus1)?;
    let eye = Tensor::eye(b, log_p.dtype(), log_p.device())?;
    let positives = log_p.narrow(1, 0, b)?.mul(&eye)?.sum(1)?; // log p of column i in row i
    positives.mean(0)?.neg()
}

/// `L_coord` from unit embeddings `v, w, w_arm, w_quad [B, E]`; see the module docs for the candidate sets.
pub fn coordination_loss(v: &Tensor, w: &Tensor, w_arm: &Tensor, w_quad: &Tensor, temperature: f64) -> Result<Tensor> {
    let candidates = Tensor::cat(&[w, w_arm, w_quad], 0)?; // [3B, E]: coordinated first, so the positive is column i
    let z_to_u = info_nce_diagonal(&(v.matmul(&candidates.t()?)? / temperature)?)?;
    let u_to_z = info_nce_diagonal(&(w.matmul(&v.t()?)? / temperature)?)?;
    (z_to_u + u_to_z)? / 2.0
}

#[cfg(test)]
mod tests {
    use candle_core::{DType, Device, Var};
    use rand::SeedableRng;

    use super::*;

    #[test]
    fn derangements_have_no_fixed_point_and_are_permutations() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        for n in [2, 3, 5, 32, 64] {
            for _ in 0..50 {
                let p = derangement(n, &mut rng);
                assert!(p.iter().enumerate().all(|(i, &j)| i != j), "fixed point in {p:?}");
                let mut sorted = p.clone();
                sorted.sort_unstable();
                assert_eq!(sorted, (0..n).collect::<Vec<_>>(), "not a permutation: {p:?}");
            }
        }
        assert_eq!(derangement(2, &mut rng), vec![1, 0]);
    }

    fn t(rows: &[&[f64]]) -> Tensor {
        let (r, c) = (rows.len(), rows[0].len());
        Tensor::from_vec(rows.concat(), (r, c), &Device::Cpu).unwrap()
    }

    #[test]
    fn a_hand_checked_batch_of_two() {
        // v_0 = w_0 = e0, v_1 = w_1 = e1; mismatched candidates orthogonal to both (e2).
        let (e0, e1, e2): (&[f64], &[f64], &[f64]) = (&[1.0, 0.0, 0.0], &[0.0, 1.0, 0.0], &[0.0, 0.0, 1.0]);
        let (v, w, mis) = (t(&[e0, e1]), t(&[e0, e1]), t(&[e2, e2]));
        let tau = 0.5;
        let loss = coordination_loss(&v, &w, &mis, &mis, tau).unwrap().to_scalar::<f64>().unwrap();
        // z->u: logits of row 0 are [2, 0, 0, 0, 0, 0]; u->z: [2, 0].
        let z_to_u = -(2f64.exp() / (2f64.exp() + 5.0)).ln();
        let u_to_z = -(2f64.exp() / (2f64.exp() + 1.0)).ln();
        assert!((loss - (z_to_u + u_to_z) / 2.0).abs() < 1e-12, "{loss}");
    }

    #[test]
    fn aligned_pairs_give_the_lower_loss() {
        let dev = Device::Cpu;
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let b = 8;
        let v = unit_rows(&falcon_kernels::randn(&mut rng, (b, 16), &dev).unwrap()).unwrap();
        let other = unit_rows(&falcon_kernels::randn(&mut rng, (b, 16), &dev).unwrap()).unwrap();
        let noise = |s: f64, rng: &mut rand::rngs::StdRng| {
            unit_rows(&(&v + (falcon_kernels::randn(rng, (b, 16), &dev).unwrap() * s).unwrap()).unwrap()).unwrap()
        };
        let (w_aligned, mis_a, mis_q) = (noise(0.1, &mut rng), noise(2.0, &mut rng), noise(2.0, &mut rng));
        let aligned = coordination_loss(&v, &w_aligned, &mis_a, &mis_q, 0.1).unwrap().to_scalar::<f32>().unwrap();
        let shuffled = coordination_loss(&v, &other, &mis_a, &mis_q, 0.1).unwrap().to_scalar::<f32>().unwrap();
        // Mismatched candidates as close as the positive: the hard negatives make the loss higher.
        let hard = coordination_loss(&v, &w_aligned, &w_aligned, &w_aligned, 0.1).unwrap().to_scalar::<f32>().unwrap();
        assert!(aligned < shuffled, "aligned {aligned} vs shuffled {shuffled}");
        assert!(aligned < hard, "aligned {aligned} vs hard negatives {hard}");
    }

    #[test]
    fn joint_actions_swap_the_other_side_only() {
        let arm = Tensor::from_vec(vec![1.0f32, 3.0, 10.0, 30.0], (2, 2, 1), &Device::Cpu).unwrap(); // means 2, 20
        let quad = Tensor::from_vec(vec![-1.0f32, -1.0, -5.0, -5.0], (2, 2, 1), &Device::Cpu).unwrap(); // -1, -5
        let (u, ua, uq) = joint_actions(&arm, &quad, &[1, 0]).unwrap();
        assert_eq!(u.to_vec2::<f32>().unwrap(), [[2.0, -1.0], [20.0, -5.0]]);
        assert_eq!(ua.to_vec2::<f32>().unwrap(), [[2.0, -5.0], [20.0, -1.0]]);
        assert_eq!(uq.to_vec2::<f32>().unwrap(), [[20.0, -1.0], [2.0, -5.0]]);
        assert!(joint_actions(&arm, &quad, &[0, 1]).is_err(), "a fixed point must be refused");
    }

    #[test]
    fn gradients_match_finite_differences() {
        let dev = Device::Cpu;
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        let b = 3;
        let mk = |rng: &mut rand::rngs::StdRng| {
            Var::from_tensor(&falcon_kernels::randn(rng, (b, 4), &dev).unwrap().to_dtype(DType::F64).unwrap()).unwrap()
        };
        let vars: Vec<Var> = (0..4).map(|_| mk(&mut rng)).collect();
        let loss_of = |ts: &[Tensor]| -> Tensor {
            let u: Vec<Tensor> = ts.iter().map(|x| unit_rows(x).unwrap()).collect();
            coordination_loss(&u[0], &u[1], &u[2], &u[3], 0.3).unwrap()
        };
        let tensors: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
        let grads = loss_of(&tensors).backward().unwrap();
        let eps = 1e-6;
        for (k, var) in vars.iter().enumerate() {
            let analytic: Vec<f64> = grads.get(var).unwrap().flatten_all().unwrap().to_vec1().unwrap();
            let base: Vec<f64> = var.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
            for idx in 0..base.len() {
                let at = |delta: f64| {
                    let mut vals = base.clone();
                    vals[idx] += delta;
                    let mut ts: Vec<Tensor> = tensors.iter().map(|t| t.detach()).collect();
                    ts[k] = Tensor::from_vec(vals, (b, 4), &dev).unwrap();
                    loss_of(&ts).to_scalar::<f64>().unwrap()
                };
                let numeric = (at(eps) - at(-eps)) / (2.0 * eps);
                assert!((numeric - analytic[idx]).abs() < 1e-6, "input {k}[{idx}]: {numeric} vs {}", analytic[idx]);
            }
        }
    }
}
