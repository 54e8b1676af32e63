//! The language-defined phase and progress head (paper Sec. IV-D.2), as plain math over embeddings:
//!
//! `l_k = s <f, e_k^ongoing>`, `rho = softmax(l)`,
//! `c_k = sigmoid(alpha (<f, e_k^done> - <f, e_k^ongoing>))`, `p = (k* + c_{k*}) / K` with `k* = argmax rho`.
//!
//! `f` is `f_t`: the L2-normalised mean of the L2-normalised CLIP image embeddings of the three views
//! (`falcon_clip::scene_embedding`); `e_k` are the unit CLIP text embeddings of each phase's prompts, encoded
//! once at load. `<.,.>` of unit vectors is a cosine, and cosines between one image and a handful of prompts
//! differ by a few hundredths, so the paper's `softmax(l)` over raw cosines would be near-uniform: the logits
//! are scaled by `s`, CLIP's own learned `exp(logit_scale)` (the scale its zero-shot classifier uses), unless
//! the checkpoint's `phase.logit_scale` sets another. Nothing here is trained and no phase label is used.

fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Phase belief `rho` (sums to 1) and progress `p` in [0, 1] from an image embedding `f` and the pre-encoded
/// ongoing/done prompt embeddings of the K phases. Embeddings are expected L2-normalised, as CLIP's are.
pub fn phase_and_progress(
    f: &[f32],
    ongoing: &[Vec<f32>],
    done: &[Vec<f32>],
    logit_scale: f32,
    alpha: f32,
) -> (Vec<f32>, f32) {
    assert_eq!(ongoing.len(), done.len(), "each phase needs an ongoing and a done prompt");
    let k = ongoing.len();
    let cosines: Vec<f32> = ongoing.iter().map(|e| dot(f, e)).collect();
    let logits: Vec<f32> = cosines.iter().map(|c| logit_scale * c).collect();
    let max = logits.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
    let exp: Vec<f32> = logits.iter().map(|l| (l - max).exp()).collect();
    let sum: f32 = exp.iter().sum();
    let rho: Vec<f32> = exp.iter().map(|e| e / sum).collect();
    let k_star = rho.iter().enumerate().fold(0, |best, (i, r)| if *r > rho[best] { i } else { best });
    let completion = 1.0 / (1.0 + (-alpha * (dot(f, &done[k_star]) - cosines[k_star])).exp());
    let progress = ((k_star as f32 + completion) / k as f32).clamp(0.0, 1.0);
    (rho, progress)
}

/// The head with its prompt embeddings, as the coordinator runs it.
#[derive(Debug, Clone, PartialEq)]
pub struct PhaseHead {
    /// Unit text embeddings of the K `ongoing` and `done` prompts.
    pub ongoing: Vec<Vec<f32>>,
    pub done: Vec<Vec<f32>>,
    pub logit_scale: f32,
    pub alpha: f32,
    /// False: the `--no-phase` ablation (uniform `rho`, `p = 0`).
    pub enabled: bool,
}

impl PhaseHead {
    pub fn phases(&self) -> usize {
        self.ongoing.len()
    }

    /// `(rho_t, p_t)` for the scene embedding `f_t`.
    pub fn evaluate(&self, f: &[f32]) -> (Vec<f32>, f32) {
        if !self.enabled {
            let k = self.phases();
            return (vec![1.0 / k as f32; k], 0.0);
        }
        phase_and_progress(f, &self.ongoing, &self.done, self.logit_scale, self.alpha)
    }

    /// `[rho_t, p_t]` of every row of `f [N, P]`, flattened `[N, K + 1]`.
    pub fn evaluate_rows(&self, f: &[f32], dim: usize) -> Vec<f32> {
        f.chunks(dim)
            .flat_map(|row| {
                let (rho, p) = self.evaluate(row);
                rho.into_iter().chain(std::iter::once(p))
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit(i: usize, n: usize) -> Vec<f32> {
        (0..n).map(|j| if i == j { 1.0 } else { 0.0 }).collect()
    }

    #[test]
    fn belief_follows_the_closest_ongoing_prompt_and_progress_its_completion() {
        let n = 8;
        let ongoing: Vec<_> = (0..4).map(|k| unit(k, n)).collect();
        let done: Vec<_> = (0..4).map(|k| unit(k + 4, n)).collect();
        // Looks like phase 2 ongoing, and not done.
        let (rho, p) = phase_and_progress(&unit(2, n), &ongoing, &done, 1.0, 10.0);
        assert!((rho.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert_eq!(rho.iter().cloned().enumerate().max_by(|a, b| a.1.total_cmp(&b.1)).unwrap().0, 2);
        assert!(p > 0.5 && p < 0.51, "phase 2 of 4, barely complete: {p}");
        // Phase 2 ongoing and done look alike -> halfway through phase 2.
        let mixed: Vec<f32> = (0..n).map(|j| if j == 2 || j == 6 { 0.7 } else { 0.0 }).collect();
        let (_, p) = phase_and_progress(&mixed, &ongoing, &done, 1.0, 10.0);
        assert!((p - 0.625).abs() < 1e-3, "{p}");
    }

    #[test]
    fn raw_cosines_give_a_near_uniform_belief_and_the_clip_scale_a_decided_one() {
        // Cosines as CLIP gives them: 0.27 for the right prompt, 0.22-0.24 for the others.
        let n = 4;
        let f: Vec<f32> = vec![0.27, 0.22, 0.24, 0.23];
        let ongoing: Vec<_> = (0..n).map(|k| unit(k, n)).collect();
        let done = ongoing.clone();
        let (raw, _) = phase_and_progress(&f, &ongoing, &done, 1.0, 10.0);
        let (scaled, _) = phase_and_progress(&f, &ongoing, &done, 100.0, 10.0);
        assert!(raw.iter().all(|r| (r - 0.25).abs() < 0.02), "raw cosines: {raw:?}");
        assert!(scaled[0] > 0.8, "scaled by 100: {scaled:?}");
        let off = PhaseHead { ongoing, done, logit_scale: 100.0, alpha: 10.0, enabled: false };
        assert_eq!(off.evaluate(&f), (vec![0.25; 4], 0.0));
        assert_eq!(off.evaluate_rows(&[f.clone(), f].concat(), 4).len(), 10);
    }
}
