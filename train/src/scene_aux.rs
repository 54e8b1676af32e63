//! An auxiliary training loss on the arm's camera features: a linear read-out of where the toy rests on the
//! cabinet top, supervised by the simulator's episode start (`--arm-scene-aux`).
//!
//! Why: with `z_t` always present the arm's image encoders hardly learn where things lie (models/README.md,
//! `vision_probe`), so the arm reaches for where the toy usually is. This term gives the encoders a direct
//! reason to place the toy while `z_t` keeps timing the stages. It is a training signal only: the head is not
//! saved with the arm, nothing at run time reads scene state, and it is off unless asked for.

use candle_core::{DType, Device, Tensor};
use candle_nn::{linear, Linear, Module, VarBuilder, VarMap};
use falcon_policy::dataset::Dataset;
use falcon_policy::model::PolicyConfig;
use falcon_record::EpisodeMeta;
use falcon_tasks::Task;

/// Where the toy rests at an episode's start (world x, y, metres), from its recorded task, region and seed.
pub type ToyRest = fn(&EpisodeMeta) -> anyhow::Result<[f32; 2]>;

/// The auxiliary term of `falcon train --arm-scene-aux`.
#[derive(Debug, Clone, Copy)]
pub struct ArmSceneAux {
    /// Its weight in `L_tot` (the diffusion losses are about 0.03 when trained).
    pub weight: f32,
    /// Scene state of a recorded episode (the simulator supplies it; training never reads it otherwise).
    pub toy_rest: ToyRest,
}

/// The read-out head and each arm episode's target, in units of the task's start range (`[-1, 1]`).
pub struct SceneAuxHead {
    pub vars: VarMap,
    /// Its weight in `L_tot`.
    pub weight: f32,
    head: Linear,
    /// Per arm episode, the normalised toy (x, y).
    targets: Vec<[f32; 2]>,
    /// The camera features of the last observation step within the arm's conditioning vector.
    offset: usize,
    width: usize,
}

/// `value` mapped from the range `[lo, hi]` onto `[-1, 1]` (0 for a range of one value).
fn normalise(value: f32, [lo, hi]: [f32; 2]) -> f32 {
    if hi > lo {
        2.0 * (value - lo) / (hi - lo) - 1.0
    } else {
        0.0
    }
}

impl SceneAuxHead {
    /// The head over `arm`'s cameras and the targets of every episode of `arm` (refused, naming the file,
    /// when an episode's start cannot be rebuilt).
    pub fn new(
        aux: &ArmSceneAux,
        task: &Task,
        arm: &Dataset,
        cfg: &PolicyConfig,
        device: &Device,
    ) -> anyhow::Result<Self> {
        anyhow::ensure!(
            aux.weight.is_finite() && aux.weight > 0.0,
            "`arm_scene_aux` weight is {}; it must be positive",
            aux.weight
        );
        anyhow::ensure!(
            !task.start.holding_toy,
            "task {} starts with the toy in hand: there is no toy to place",
            task.id
        );
        let targets = arm
            .episodes()
            .iter()
            .map(|e| {
                let [x, y] = (aux.toy_rest)(&e.meta).map_err(|err| {
                    anyhow::anyhow!("{}: no toy position for the scene aux loss: {err:#}", e.path.display())
                })?;
                Ok([normalise(x, task.start.toy_x), normalise(y, task.start.toy_y)])
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        let width = cfg.cameras.len() * cfg.vision.feature_dim;
        let offset = (cfg.obs_horizon - 1) * cfg.obs_feature_dim();
        let vars = VarMap::new();
        let head = linear(width, 2, VarBuilder::from_varmap(&vars, DType::F32, device).pp("toy"))?;
        Ok(Self { vars, weight: aux.weight, head, targets, offset, width })
    }

    /// Mean squared error of the toy read-out from the arm's conditioning `cond` (`[B, obs_horizon * F]`) for
    /// the arm episodes `episodes` of the batch.
    pub fn loss(&self, cond: &Tensor, episodes: &[usize]) -> anyhow::Result<Tensor> {
        let features = cond.narrow(1, self.offset, self.width)?;
        let predicted = self.head.forward(&features)?;
        let flat: Vec<f32> = episodes.iter().flat_map(|&e| self.targets[e]).collect();
        let target = Tensor::from_vec(flat, (episodes.len(), 2), cond.device())?;
        Ok((predicted - target)?.sqr()?.mean_all()?)
    }

    /// The normalised target of arm episode `episode`.
    pub fn target(&self, episode: usize) -> [f32; 2] {
        self.targets[episode]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn targets_span_the_start_range() {
        assert_eq!(normalise(-0.12, [-0.12, 0.12]), -1.0);
        assert_eq!(normalise(0.12, [-0.12, 0.12]), 1.0);
        assert!(normalise(0.0, [-0.12, 0.12]).abs() < 1e-6);
        assert_eq!(normalise(2.0, [2.0, 2.0]), 0.0);
    }
}
