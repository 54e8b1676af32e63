//! An encoder double that derives `z_t` from the states, deterministic and cheap, so the integration tests can
//! exercise the real coordinator loop.

use falcon_common::msg::LATENT_DIM;
use falcon_coordinator::{CoordinatorObservation, LatentEncoder, LatentParts};

pub struct StateEncoder {
    phases: usize,
    task: String,
}

impl StateEncoder {
    /// `phases=K` (default: the task's own phase count, as the real encoder's `rho` has).
    pub fn parse(spec: &str, task: &falcon_tasks::Task) -> anyhow::Result<Self> {
        let mut phases = task.phases.len();
        for part in spec.split(',').filter(|p| !p.is_empty()) {
            match part.split_once('=') {
                Some(("phases", v)) => phases = v.parse()?,
                _ => anyhow::bail!("encoder double: unknown setting `{part}`"),
            }
        }
        anyhow::ensure!((1..=16).contains(&phases), "encoder double: phases must be 1..=16");
        Ok(Self { phases, task: task.id.clone() })
    }
}

impl LatentEncoder for StateEncoder {
    fn name(&self) -> String {
        "test-double:state".into()
    }
    fn model_hash(&self) -> String {
        "test-double".into()
    }
    fn task_id(&self) -> String {
        self.task.clone()
    }
    fn encode(&mut self, obs: &CoordinatorObservation) -> anyhow::Result<LatentParts> {
        let mut h = vec![0.0; LATENT_DIM];
        h[..3].copy_from_slice(&obs.base.velocity);
        h[3..6].copy_from_slice(&obs.arm.ee_pose.position);
        h[6] = obs.body.rgb8.first().copied().unwrap_or(0) as f32 / 255.0;
        let rho = vec![1.0 / self.phases as f32; self.phases];
        Ok(LatentParts { h, rho, progress: 0.0 })
    }
}
