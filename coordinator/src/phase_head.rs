//! The language-defined phase and progress head (paper Sec. IV-D.2), as plain math over embeddings:
//!
//! `l_k = <f, e_k^ongoing>`, `rho = softmax(l)`,
//! `c_k = sigmoid(alpha (<f, e_k^done> - <f, e_k^ongoing>))`, `p = (k* + c_{k*}) / K` with `k* = argmax rho`.

fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Phase belief `rho` (sums to 1) and progress `p` in [0, 1] from an image embedding `f` and the pre-encoded
/// ongoing/done prompt embeddings of the K phases. Embeddings are expected L2-normalised, as CLIP's are.
pub fn phase_and_progress(f: &[f32], ongoing: &[Vec<f32>], done: &[Vec<f32>], alpha: f32) -> (Vec<f32>, f32) {
    assert_eq!(ongoing.len(), done.len(), "each phase needs an ongoing and a done prompt");
    let k = ongoing.len();
    let logits: Vec<f32> = ongoing.iter().map(|e| dot(f, e)).collect();
    let max = logits.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
    let exp: Vec<f32> = logits.iter().map(|l| (l - max).exp()).collect();
    let sum: f32 = exp.iter().sum();
    let rho: Vec<f32> = exp.iter().map(|e| e / sum).collect();
    let k_star = rho.iter().enumerate().fold(0, |best, (i, r)| if *r > rho[best] { i } else { best });
    let completion = 1.0 / (1.0 + (-alpha * (dot(f, &done[k_star]) - logits[k_star])).exp());
    let progress = ((k_star as f32 + completion) / k as f32).clamp(0.0, 1.0);
    (rho, progress)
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
        let (rho, p) = phase_and_progress(&unit(2, n), &ongoing, &done, 10.0);
        assert!((rho.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert_eq!(rho.iter().cloned().enumerate().max_by(|a, b| a.1.total_cmp(&b.1)).unwrap().0, 2);
        assert!(p > 0.5 && p < 0.51, "phase 2 of 4, barely complete: {p}");
        // Phase 2 ongoing and done look alike -> halfway through phase 2.
        let mixed: Vec<f32> = (0..n).map(|j| if j == 2 || j == 6 { 0.7 } else { 0.0 }).collect();
        let (_, p) = phase_and_progress(&mixed, &ongoing, &done, 10.0);
        assert!((p - 0.625).abs() < 1e-3, "{p}");
    }
}
