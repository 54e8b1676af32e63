//! Simulated human operators for the mixed-autonomy (human-in-the-loop) experiments: an expert's commands
//! seen through a person's reaction latency, hand tremor and occasional hesitation, per operator profile.

use std::collections::VecDeque;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// How a simulated operator differs from the scripted expert.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct OperatorProfile {
    /// Delay between what the expert would do and what the operator does, seconds.
    pub reaction_latency_s: f32,
    /// Uniform noise added to every command channel, as a fraction of the channel's magnitude + an offset.
    pub noise: f32,
    /// Probability per second of a hesitation (the operator holds the previous command).
    pub hesitation_rate: f32,
    /// Length of a hesitation, seconds.
    pub hesitation_s: f32,
}

impl OperatorProfile {
    /// A skilled operator: quick and steady.
    pub const SKILLED: OperatorProfile =
        OperatorProfile { reaction_latency_s: 0.15, noise: 0.03, hesitation_rate: 0.0, hesitation_s: 0.0 };
    /// A novice: slower, shakier, hesitates now and then.
    pub const NOVICE: OperatorProfile =
        OperatorProfile { reaction_latency_s: 0.35, noise: 0.10, hesitation_rate: 0.05, hesitation_s: 0.8 };
    /// Distracted: long latency and long pauses.
    pub const DISTRACTED: OperatorProfile =
        OperatorProfile { reaction_latency_s: 0.5, noise: 0.05, hesitation_rate: 0.15, hesitation_s: 1.5 };

    /// Shaky hands: quick, no pauses, but three times the novice's tremor.
    pub const SHAKY: OperatorProfile =
        OperatorProfile { reaction_latency_s: 0.2, noise: 0.3, hesitation_rate: 0.0, hesitation_s: 0.0 };
    /// Hesitant: steady hands that stop often and briefly to look.
    pub const HESITANT: OperatorProfile =
        OperatorProfile { reaction_latency_s: 0.25, noise: 0.03, hesitation_rate: 0.3, hesitation_s: 0.6 };

    /// Every named profile, in a fixed order (the human-in-the-loop experiments run each).
    pub const NAMES: [&'static str; 5] = ["skilled", "novice", "distracted", "shaky", "hesitant"];

    pub fn named(name: &str) -> Option<OperatorProfile> {
        match name {
            "skilled" => Some(Self::SKILLED),
            "novice" => Some(Self::NOVICE),
            "distracted" => Some(Self::DISTRACTED),
            "shaky" => Some(Self::SHAKY),
            "hesitant" => Some(Self::HESITANT),
            _ => None,
        }
    }

    /// [`named`](Self::named), or an error listing the names.
    pub fn parse(name: &str) -> anyhow::Result<OperatorProfile> {
        Self::named(name)
            .ok_or_else(|| anyhow::anyhow!("unknown operator profile `{name}` (one of {})", Self::NAMES.join(", ")))
    }
}

/// Filters a stream of commands (`N` channels) through an operator profile.
pub struct Operator<const N: usize> {
    profile: OperatorProfile,
    rng: StdRng,
    queue: VecDeque<(f32, [f32; N])>,
    output: Option<[f32; N]>,
    hesitating_until: f32,
}

impl<const N: usize> Operator<N> {
    pub fn new(profile: OperatorProfile, seed: u64) -> Self {
        Self { profile, rng: StdRng::seed_from_u64(seed), queue: VecDeque::new(), output: None, hesitating_until: 0.0 }
    }

    /// Takes the expert's command at time `t` (s) and returns what the operator sends now (None before the
    /// first command has made it through the latency).
    pub fn filter(&mut self, t: f32, command: [f32; N], dt: f32) -> Option<[f32; N]> {
        self.queue.push_back((t, command));
        if self.profile.hesitation_rate > 0.0
            && t >= self.hesitating_until
            && self.rng.random::<f32>() < self.profile.hesitation_rate * dt
        {
            self.hesitating_until = t + self.profile.hesitation_s;
        }
        let mut latest = None;
        while let Some(&(stamp, cmd)) = self.queue.front() {
            if stamp + self.profile.reaction_latency_s > t {
                break;
            }
            latest = Some(cmd);
            self.queue.pop_front();
        }
        if t < self.hesitating_until {
            return self.output;
        }
        if let Some(mut cmd) = latest {
            for v in cmd.iter_mut() {
                let amplitude = self.profile.noise * (v.abs() + 0.05);
                *v += self.rng.random_range(-1.0..=1.0) * amplitude;
            }
            self.output = Some(cmd);
        }
        self.output
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latency_delays_and_noise_perturbs() {
        let mut op = Operator::<2>::new(OperatorProfile::NOVICE, 1);
        let dt = 0.02;
        let mut first = None;
        for i in 0..100 {
            let t = i as f32 * dt;
            if let Some(out) = op.filter(t, [0.5, 0.0], dt) {
                first.get_or_insert((t, out));
            }
        }
        let (t, out) = first.expect("commands come through");
        assert!(t >= OperatorProfile::NOVICE.reaction_latency_s - 1e-4, "arrived after {t}");
        assert!(out[0] != 0.5 && (out[0] - 0.5).abs() < 0.1);
    }

    #[test]
    fn skilled_profile_has_no_hesitations_and_small_noise() {
        let mut op = Operator::<1>::new(OperatorProfile::SKILLED, 2);
        let outs: Vec<f32> = (0..500).filter_map(|i| op.filter(i as f32 * 0.02, [1.0], 0.02)).map(|c| c[0]).collect();
        assert!(outs.iter().all(|v| (v - 1.0).abs() <= 0.03 * 1.05 + 1e-6));
        assert!(OperatorProfile::named("novice").is_some() && OperatorProfile::named("x").is_none());
        assert!(OperatorProfile::NAMES.iter().all(|n| OperatorProfile::named(n).is_some()));
        assert!(OperatorProfile::parse("x").unwrap_err().to_string().contains("hesitant"));
    }
}
