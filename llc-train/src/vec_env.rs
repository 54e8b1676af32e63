//! Many environments stepped together, split over worker threads (one chunk per core): the rollout's
//! physics is where PPO's time goes on a CPU.

use falcon_common::config::LlcSection;
use falcon_common::msg::LEG_JOINTS;

use crate::env::{EnvConfig, LocomotionEnv, StepOut};

pub struct VecEnv {
    envs: Vec<LocomotionEnv>,
    threads: usize,
}

impl VecEnv {
    /// `count` environments, the i-th seeded `seed * 1_000_003 + i`, stepped on `threads` threads.
    pub fn new(
        count: usize,
        threads: usize,
        config: &EnvConfig,
        llc: &LlcSection,
        robot: &falcon_robot::RobotModel,
        seed: u64,
    ) -> anyhow::Result<Self> {
        anyhow::ensure!(count > 0, "at least one environment");
        let envs = (0..count)
            .map(|i| LocomotionEnv::new(config.clone(), llc.clone(), robot, seed.wrapping_mul(1_000_003) + i as u64))
            .collect::<anyhow::Result<Vec<_>>>()?;
        Ok(Self { envs, threads: threads.max(1) })
    }

    pub fn len(&self) -> usize {
        self.envs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    pub fn obs_dim(&self) -> usize {
        self.envs[0].obs_dim()
    }

    pub fn critic_dim(&self) -> usize {
        self.envs[0].critic_dim()
    }

    pub fn envs(&self) -> &[LocomotionEnv] {
        &self.envs
    }

    /// Actor and critic observations of every environment, row-major `[count, dim]`.
    pub fn observe(&self) -> (Vec<f32>, Vec<f32>) {
        let (mut actor, mut critic) = (Vec::new(), Vec::new());
        for env in &self.envs {
            let start = actor.len();
            env.observe(&mut actor);
            critic.extend_from_slice(&actor[start..]);
            env.observe_privileged(&mut critic);
        }
        (actor, critic)
    }

    /// Steps every environment with its row of `actions` (`[count, 12]`), in parallel.
    pub fn step(&mut self, actions: &[f32]) -> anyhow::Result<Vec<StepOut>> {
        anyhow::ensure!(actions.len() == self.envs.len() * LEG_JOINTS, "one action of 12 per environment");
        let per = self.envs.len().div_ceil(self.threads);
        let results: Vec<anyhow::Result<Vec<StepOut>>> = std::thread::scope(|scope| {
            let handles: Vec<_> = self
                .envs
                .chunks_mut(per)
                .zip(actions.chunks(per * LEG_JOINTS))
                .map(|(envs, acts)| {
                    scope.spawn(move || {
                        envs.iter_mut()
                            .zip(acts.chunks(LEG_JOINTS))
                            .map(|(env, a)| {
                                let a: [f32; LEG_JOINTS] = a.try_into().expect("chunks of 12");
                                env.step(&a)
                            })
                            .collect::<anyhow::Result<Vec<_>>>()
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().unwrap_or_else(|_| Err(anyhow::anyhow!("env thread panicked"))))
                .collect()
        });
        let mut out = Vec::with_capacity(self.envs.len());
        for r in results {
            out.extend(r?);
        }
        Ok(out)
    }
}
