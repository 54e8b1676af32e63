//! Generalised advantage estimation over a rollout of `T` steps of `N` environments (time-major).

/// Advantages and returns. `rewards`, `values`, `dones`: `[T * N]`; `last_values`: `[N]`, the value after the
/// last step. A done step (the episode ended there) does not look past itself.
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    dones: &[bool],
    last_values: &[f32],
    gamma: f32,
    lambda: f32,
) -> (Vec<f32>, Vec<f32>) {
    let n = last_values.len();
    let t_len = rewards.len() / n.max(1);
    let mut adv = vec![0.0; rewards.len()];
    let mut running = vec![0.0f32; n];
    for t in (0..t_len).rev() {
        for e in 0..n {
            let i = t * n + e;
            let next_value = if t + 1 == t_len { last_values[e] } else { values[i + n] };
            let live = if dones[i] { 0.0 } else { 1.0 };
            let delta = rewards[i] + gamma * next_value * live - values[i];
            running[e] = delta + gamma * lambda * live * running[e];
            adv[i] = running[e];
        }
    }
    let returns = adv.iter().zip(values).map(|(a, v)| a + v).collect();
    (adv, returns)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_steps_by_hand() {
        // One env, two steps, no dones: delta1 = 1 + 0.9*3 - 2 = 1.7; delta0 = 0 + 0.9*2 - 1 = 0.8;
        // A1 = 1.7, A0 = 0.8 + 0.9*0.5*1.7 = 1.565.
        let (adv, ret) = gae(&[0.0, 1.0], &[1.0, 2.0], &[false, false], &[3.0], 0.9, 0.5);
        assert!((adv[1] - 1.7).abs() < 1e-6 && (adv[0] - 1.565).abs() < 1e-6, "{adv:?}");
        assert!((ret[0] - 2.565).abs() < 1e-6);
        // A done at step 0 cuts it off from step 1: A0 = 0 - 1.
        let (adv, _) = gae(&[0.0, 1.0], &[1.0, 2.0], &[true, false], &[3.0], 0.9, 0.5);
        assert!((adv[0] + 1.0).abs() < 1e-6, "{adv:?}");
    }

    #[test]
    fn environments_do_not_mix() {
        // Two envs interleaved time-major: env 1 all zeros stays zero whatever env 0 does.
        let (adv, _) = gae(&[5.0, 0.0, 5.0, 0.0], &[0.0; 4], &[false; 4], &[1.0, 0.0], 0.99, 0.95);
        assert_eq!((adv[1], adv[3]), (0.0, 0.0));
        assert!(adv[0] > adv[2] && adv[2] > 5.0);
    }
}
