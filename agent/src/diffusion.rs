//! A side's diffusion policy behind the [`Policy`] trait: the side's camera images, its proprioception and
//! (when the checkpoint takes it) `z_t` in, the side's actions out.

use std::marker::PhantomData;
use std::path::Path;

use falcon_policy::runtime::{Image, StepObs};
use falcon_policy::PolicyRuntime;

use crate::observation::Observation;
use crate::policy::Policy;
use crate::side::Side;

pub struct DiffusionPolicy<S> {
    runtime: PolicyRuntime,
    name: String,
    _side: PhantomData<fn() -> S>,
}

impl<S: Side> DiffusionPolicy<S> {
    /// Loads a checkpoint written by `falcon train-policy` for this side; a checkpoint of the other side, or a
    /// changed or mismatched one, is refused naming what is wrong.
    pub fn load(dir: &Path) -> anyhow::Result<Self> {
        let runtime = PolicyRuntime::load(dir, S::POLICY_SIDE)?;
        Ok(Self { name: format!("diffusion:{}", dir.display()), runtime, _side: PhantomData })
    }
}

impl<S: Side> Policy<Observation<S::State>, S::Action> for DiffusionPolicy<S> {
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

    fn needs_latent(&self) -> bool {
        self.runtime.uses_latent()
    }

    fn infer(&mut self, window: &[Observation<S::State>]) -> anyhow::Result<Vec<S::Action>> {
        if let Some(expected) = self.runtime.coordinator_hash() {
            // A z_t from another coordinator model means something else: never act on it.
            if let Some(z) = window.iter().filter_map(|o| o.latent.as_ref()).find(|z| z.model_hash != expected) {
                anyhow::bail!(
                    "z_t comes from coordinator model {}, but this policy was trained with coordinator model {expected}: \
                     run the coordinator checkpoint trained together with this policy",
                    z.model_hash
                );
            }
        }
        let latents: Vec<Option<Vec<f32>>> = window.iter().map(|o| o.latent.as_ref().map(|z| z.to_vector())).collect();
        let steps = window
            .iter()
            .zip(&latents)
            .map(|(o, z)| {
                let images = S::CAMERAS
                    .iter()
                    .map(|&camera| {
                        let frame =
                            o.camera(camera).ok_or_else(|| anyhow::anyhow!("no `{}` frame yet", camera.name()))?;
                        Ok(Image { width: frame.width, height: frame.height, rgb8: &frame.rgb8 })
                    })
                    .collect::<anyhow::Result<Vec<_>>>()?;
                Ok(StepObs { images, proprio: S::proprio(&o.state), latent: z.as_deref() })
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        let rows = self.runtime.infer(&steps)?;
        Ok(rows.iter().map(|r| S::action_from_row(r)).collect())
    }

    fn new_episode(&mut self) {
        self.runtime.restart_noise();
    }
}
