//! The arm's diffusion policy behind the agent's `Policy` trait: wrist + body images, end-effector pose and
//! gripper (and `z_t` when the checkpoint takes it) in, end-effector targets out.

use std::path::Path;

use falcon_common::agent::Policy;
use falcon_policy::dataset::spaces::{arm_proprio, pose_from_vector};
use falcon_policy::runtime::{Image, StepObs};
use falcon_policy::{PolicyRuntime, Side};

use crate::{ArmAction, ArmObservation};

pub struct ArmDiffusionPolicy {
    runtime: PolicyRuntime,
    name: String,
}

impl ArmDiffusionPolicy {
    pub fn load(dir: &Path) -> anyhow::Result<Self> {
        let runtime = PolicyRuntime::load(dir, Side::Arm)?;
        Ok(Self { name: format!("diffusion:{}", dir.display()), runtime })
    }
}

impl Policy<ArmObservation, ArmAction> for ArmDiffusionPolicy {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn checkpoint_hash(&self) -> String {
        self.runtime.hash().to_string()
    }

    fn obs_horizon(&self) -> usize {
        self.runtime.obs_horizon()
    }

    fn n_execute(&self) -> usize {
        self.runtime.n_action_steps()
    }

    fn infer(&mut self, window: &[ArmObservation]) -> anyhow::Result<Vec<ArmAction>> {
        let latents: Vec<Option<Vec<f32>>> = window.iter().map(|o| o.latent.as_ref().map(|z| z.to_vector())).collect();
        let steps = window
            .iter()
            .zip(&latents)
            .map(|(o, z)| {
                Ok(StepObs {
                    images: vec![Image::from_frame(&o.wrist, "wrist")?, Image::from_frame(&o.body, "body")?],
                    proprio: arm_proprio(&o.state).to_vec(),
                    latent: z.as_deref(),
                })
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        let rows = self.runtime.infer(&steps)?;
        Ok(rows
            .iter()
            .map(|r| {
                let (pose, gripper) = pose_from_vector(r);
                ArmAction { pose, gripper }
            })
            .collect())
    }
}
