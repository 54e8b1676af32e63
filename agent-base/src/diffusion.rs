//! The base's diffusion policy behind the agent's `Policy` trait: head + body images and base proprio (and
//! `z_t` when the checkpoint takes it) in, `a_quad = [vx, vy, wz, pitch, height]` out.

use std::path::Path;

use falcon_common::agent::Policy;
use falcon_policy::dataset::spaces::base_proprio;
use falcon_policy::runtime::{Image, StepObs};
use falcon_policy::{PolicyRuntime, Side};

use crate::{BaseAction, BaseObservation};

pub struct BaseDiffusionPolicy {
    runtime: PolicyRuntime,
    name: String,
}

impl BaseDiffusionPolicy {
    pub fn load(dir: &Path) -> anyhow::Result<Self> {
        let runtime = PolicyRuntime::load(dir, Side::Base)?;
        Ok(Self { name: format!("diffusion:{}", dir.display()), runtime })
    }
}

impl Policy<BaseObservation, BaseAction> for BaseDiffusionPolicy {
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

    fn infer(&mut self, window: &[BaseObservation]) -> anyhow::Result<Vec<BaseAction>> {
        let latents: Vec<Option<Vec<f32>>> = window.iter().map(|o| o.latent.as_ref().map(|z| z.to_vector())).collect();
        let steps = window
            .iter()
            .zip(&latents)
            .map(|(o, z)| {
                Ok(StepObs {
                    images: vec![Image::from_frame(&o.head, "head")?, Image::from_frame(&o.body, "body")?],
                    proprio: base_proprio(&o.state).to_vec(),
                    latent: z.as_deref(),
                })
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        let rows = self.runtime.infer(&steps)?;
        Ok(rows.iter().map(|r| [r[0], r[1], r[2], r[3], r[4]]).collect())
    }
}
