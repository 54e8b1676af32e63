//! The `a_quad` commands an episode asks the controller to track, drawn per episode and again every
//! `resample_s` seconds, so one rollout covers walking, turning, standing and the body poses the base agent asks
//! for while manipulating.

use rand::Rng;
use serde::{Deserialize, Serialize};

/// Ranges, each `[min, max]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CommandRanges {
    /// Forward and lateral velocity, m/s, and yaw rate, rad/s (trunk frame).
    pub vx: [f32; 2],
    pub vy: [f32; 2],
    pub wz: [f32; 2],
    /// Trunk pitch, radians (positive nose down), and height, metres.
    pub pitch: [f32; 2],
    pub height: [f32; 2],
    /// Share of draws that stand still (zero velocities): standing is most of a manipulation task.
    pub standing_share: f32,
    pub resample_s: f32,
}

impl Default for CommandRanges {
    fn default() -> Self {
        // The base expert's and the base policies' range: walking up to 0.6 m/s, side steps, turning, the
        // pitch and height of the manipulation stages.
        Self {
            vx: [-0.3, 0.6],
            vy: [-0.25, 0.25],
            wz: [-0.9, 0.9],
            pitch: [-0.1, 0.1],
            height: [0.25, 0.32],
            standing_share: 0.2,
            resample_s: 5.0,
        }
    }
}

impl CommandRanges {
    pub fn validate(&self) -> anyhow::Result<()> {
        for (field, [lo, hi]) in
            [("vx", self.vx), ("vy", self.vy), ("wz", self.wz), ("pitch", self.pitch), ("height", self.height)]
        {
            anyhow::ensure!(
                lo.is_finite() && hi.is_finite() && lo <= hi,
                "command range `{field}`: [{lo}, {hi}] is not an ordered range"
            );
        }
        anyhow::ensure!(self.height[0] > 0.0, "command range `height` must be above the ground");
        anyhow::ensure!((0.0..=1.0).contains(&self.standing_share), "`standing_share` must be in [0, 1]");
        anyhow::ensure!(self.resample_s > 0.0, "`resample_s` must be positive");
        Ok(())
    }

    /// One command `[vx, vy, wz, pitch, height]`.
    pub fn sample(&self, rng: &mut impl Rng) -> [f32; 5] {
        let mut within = |[lo, hi]: [f32; 2]| if hi > lo { rng.random_range(lo..=hi) } else { lo };
        let (pitch, height) = (within(self.pitch), within(self.height));
        let (vx, vy, wz) = (within(self.vx), within(self.vy), within(self.wz));
        if rng.random::<f32>() < self.standing_share {
            return [0.0, 0.0, 0.0, pitch, height];
        }
        [vx, vy, wz, pitch, height]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn draws_stay_in_range_and_some_stand_still() {
        let r = CommandRanges::default();
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let draws: Vec<[f32; 5]> = (0..400).map(|_| r.sample(&mut rng)).collect();
        for c in &draws {
            assert!((r.vx[0]..=r.vx[1]).contains(&c[0]) && (r.height[0]..=r.height[1]).contains(&c[4]), "{c:?}");
        }
        let standing = draws.iter().filter(|c| c[0] == 0.0 && c[2] == 0.0).count();
        assert!((40..=140).contains(&standing), "about a fifth stand: {standing}");
        let bad = CommandRanges { vx: [1.0, 0.0], ..r };
        assert!(bad.validate().unwrap_err().to_string().contains("`vx`"));
    }
}
