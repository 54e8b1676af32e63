//! An auxiliary training loss on the arm's camera features: a linear read-out of what the simulator drew for
//! the episode's start (where the toy rests on the cabinet top, how far the top drawer is open), supervised by
//! the recorded episode's start (`--arm-scene-aux`). Only what the task's start ranges vary is read out.
//!
//! Why: with `z_t` always present the arm's image encoders hardly learn where things lie (models/README.md,
//! `vision_probe`), so the arm reaches for where the toy usually is. This term gives the encoders a direct
//! reason to place things while `z_t` keeps timing the stages. It is a training signal only: the head is not
//! saved with the arm, nothing at run time reads scene state, and it is off unless asked for.

use candle_core::{DType, Device, Tensor};
use candle_nn::{linear, Linear, Module, VarBuilder, VarMap};
use falcon_policy::dataset::Dataset;
use falcon_policy::model::PolicyConfig;
use falcon_record::EpisodeMeta;
use falcon_tasks::Task;

/// What the simulator drew for an episode's start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneStart {
    /// Where the toy rests (world x, y, metres); unused when the task starts with it in hand.
    pub toy_xy: [f32; 2],
    /// How far the top drawer is open, metres.
    pub drawer_opening: f32,
}

/// An episode's [`SceneStart`] from its recorded task, region and seed.
pub type SceneStartOf = fn(&EpisodeMeta) -> anyhow::Result<SceneStart>;

/// The auxiliary term of `falcon train --arm-scene-aux`.
#[derive(Debug, Clone, Copy)]
pub struct ArmSceneAux {
    /// Its weight in `L_tot` (the diffusion losses are about 0.03 when trained).
    pub weight: f32,
    /// Scene state of a recorded episode (the simulator supplies it; training never reads it otherwise).
    pub scene_start: SceneStartOf,
}

/// A start quantity the head reads out: its name, its range in the task file and its value in a start.
type Quantity = (&'static str, [f32; 2], fn(&SceneStart) -> f32);

/// The start quantities `task` draws from a range (a fixed value teaches nothing), in this order: the toy's x
/// and y unless it starts in hand, then the top drawer's opening.
fn read_out(task: &Task) -> Vec<Quantity> {
    let start = &task.start;
    let mut all: Vec<Quantity> = Vec::new();
    if !start.holding_toy {
        all.push(("start.toy_x", start.toy_x, |s| s.toy_xy[0]));
        all.push(("start.toy_y", start.toy_y, |s| s.toy_xy[1]));
    }
    all.push(("start.drawer_opening", start.drawer_opening, |s| s.drawer_opening));
    all.into_iter().filter(|(_, [lo, hi], _)| hi > lo).collect()
}

/// The read-out head and each arm episode's targets, each in units of its start range (`[-1, 1]`).
pub struct SceneAuxHead {
    pub vars: VarMap,
    /// Its weight in `L_tot`.
    pub weight: f32,
    head: Linear,
    /// Per arm episode, the normalised quantities of [`read_out`], in its order.
    targets: Vec<Vec<f32>>,
    outputs: usize,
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
    /// when an episode's start cannot be rebuilt, and when the task's start varies nothing).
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
        let quantities = read_out(task);
        anyhow::ensure!(
            !quantities.is_empty(),
            "task {}'s start draws nothing the scene aux loss could read out (the toy in hand, a fixed drawer \
             opening)",
            task.id
        );
        tracing::info!(read_out = ?quantities.iter().map(|q| q.0).collect::<Vec<_>>(), "scene aux loss");
        let targets = arm
            .episodes()
            .iter()
            .map(|e| {
                let start = (aux.scene_start)(&e.meta).map_err(|err| {
                    anyhow::anyhow!("{}: no scene start for the scene aux loss: {err:#}", e.path.display())
                })?;
                Ok(quantities.iter().map(|(_, range, value)| normalise(value(&start), *range)).collect())
            })
            .collect::<anyhow::Result<Vec<Vec<f32>>>>()?;
        let outputs = quantities.len();
        let width = cfg.cameras.len() * cfg.vision.feature_dim;
        let offset = (cfg.obs_horizon - 1) * cfg.obs_feature_dim();
        let vars = VarMap::new();
        // Named `toy` since it first read out the toy alone: the same name keeps those runs resumable.
        let head = linear(width, outputs, VarBuilder::from_varmap(&vars, DType::F32, device).pp("toy"))?;
        Ok(Self { vars, weight: aux.weight, head, targets, outputs, offset, width })
    }

    /// Mean squared error of the read-out from the arm's conditioning `cond` (`[B, obs_horizon * F]`) for the
    /// arm episodes `episodes` of the batch.
    pub fn loss(&self, cond: &Tensor, episodes: &[usize]) -> anyhow::Result<Tensor> {
        let features = cond.narrow(1, self.offset, self.width)?;
        let predicted = self.head.forward(&features)?;
        let flat: Vec<f32> = episodes.iter().flat_map(|&e| self.targets[e].iter().copied()).collect();
        let target = Tensor::from_vec(flat, (episodes.len(), self.outputs), cond.device())?;
        Ok((predicted - target)?.sqr()?.mean_all()?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_what_the_start_draws_is_read_out() {
        let names = |id: &str| read_out(&Task::load(id).unwrap()).iter().map(|q| q.0).collect::<Vec<_>>();
        assert_eq!(names("t1"), ["start.toy_x", "start.toy_y"]);
        assert_eq!(names("t2"), ["start.drawer_opening"]);
    }

    #[test]
    fn targets_span_the_start_range() {
        assert_eq!(normalise(-0.12, [-0.12, 0.12]), -1.0);
        assert_eq!(normalise(0.12, [-0.12, 0.12]), 1.0);
        assert!(normalise(0.0, [-0.12, 0.12]).abs() < 1e-6);
        assert_eq!(normalise(2.0, [2.0, 2.0]), 0.0);
    }
}
