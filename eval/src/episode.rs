//! One episode with each side driven by its policy (or, to isolate one side, by the scripted expert).

use std::collections::VecDeque;

use falcon_agent_arm::{ArmAction, ArmObservation};
use falcon_agent_base::{BaseAction, BaseObservation};
use falcon_common::agent::Policy;
use falcon_common::config::FalconConfig;
use falcon_common::msg::{ArmTarget, Camera, CameraFrame, CommandSource};
use falcon_sim::collect::RigRenderer;
use falcon_sim::episode::{report, step_ns, ArmSide, EpisodeReport, BASE_EVERY, POLICY_EVERY};
use falcon_sim::experts::{ArmExpert, BaseExpert};
use falcon_sim::sim::{EpisodeSpec, SimWorld};

/// Who drives a side.
pub enum SideControl<'p, O, A> {
    /// The scripted expert (for evaluating the other side alone).
    Expert,
    Policy(&'p mut dyn Policy<O, A>),
}

/// A policy's receding horizon: the observation window, and the chunk being executed.
struct Horizon<O, A> {
    window: VecDeque<O>,
    chunk: Vec<A>,
    next: usize,
    inferences: usize,
}

impl<O: Clone, A: Clone> Horizon<O, A> {
    fn new() -> Self {
        Self { window: VecDeque::new(), chunk: Vec::new(), next: 0, inferences: 0 }
    }

    /// Push this tick's observation and return the action for this tick, re-planning when the executed part
    /// of the chunk (`n_execute`) is used up. The window is padded with the first observation at the start,
    /// as the dataset pads episode starts.
    fn act(&mut self, policy: &mut dyn Policy<O, A>, obs: O) -> anyhow::Result<A> {
        let h = policy.obs_horizon().max(1);
        while self.window.len() < h - 1 {
            self.window.push_back(obs.clone());
        }
        self.window.push_back(obs);
        while self.window.len() > h {
            self.window.pop_front();
        }
        if self.next >= self.chunk.len().min(policy.n_execute()) {
            let window: Vec<O> = self.window.iter().cloned().collect();
            self.chunk = policy.infer(&window)?;
            anyhow::ensure!(!self.chunk.is_empty(), "policy {} returned an empty chunk", policy.name());
            self.next = 0;
            self.inferences += 1;
        }
        self.next += 1;
        Ok(self.chunk[self.next - 1].clone())
    }
}

/// Latest frame of each camera.
#[derive(Default)]
struct Frames {
    wrist: Option<CameraFrame>,
    head: Option<CameraFrame>,
    body: Option<CameraFrame>,
}

impl Frames {
    fn update(&mut self, frames: Vec<CameraFrame>) {
        for f in frames {
            match f.camera {
                Camera::Wrist => self.wrist = Some(f),
                Camera::Head => self.head = Some(f),
                Camera::Body => self.body = Some(f),
            }
        }
    }
}

/// Runs one episode of `spec`; cameras render at their rates at `image_size`. Policies see no `z_t`
/// (the coordinator is not part of this loop).
pub fn run_episode(
    spec: &EpisodeSpec,
    config: &FalconConfig,
    image_size: u32,
    mut base: SideControl<BaseObservation, BaseAction>,
    mut arm: SideControl<ArmObservation, ArmAction>,
) -> anyhow::Result<EpisodeReport> {
    let mut world = SimWorld::new(spec, config.limits.base.clone())?;
    let mut rig = RigRenderer::new(image_size);
    let mut frames = Frames::default();
    let (mut base_expert, mut arm_expert) = (BaseExpert::new(), ArmExpert::new());
    let mut arm_side = ArmSide::new(config, &world)?;
    let (mut base_h, mut arm_h) = (Horizon::new(), Horizon::new());
    let mut a_quad = [0.0, 0.0, 0.0, 0.0, 0.30];
    let mut tick = 0u64;
    while !world.done() {
        let stamp_ns = step_ns(world.steps);
        frames.update(rig.render_due(&world, stamp_ns));
        let policy_tick = world.steps % POLICY_EVERY == 0;
        match &mut base {
            SideControl::Expert if world.steps % BASE_EVERY == 0 => a_quad = base_expert.act(&world),
            SideControl::Policy(p) if policy_tick => {
                let obs = BaseObservation {
                    tick,
                    stamp_ns,
                    head: frames.head.clone(),
                    body: frames.body.clone(),
                    state: world.base_state(tick, stamp_ns),
                    latent: None,
                };
                a_quad = base_h.act(&mut **p, obs)?;
                let pose = world.base_pose();
                tracing::trace!(tick, x = pose.x, y = pose.y, yaw = pose.yaw, ?a_quad, "base policy");
            }
            _ => {}
        }
        if policy_tick {
            let goal = match &mut arm {
                SideControl::Expert => arm_expert.act(&world),
                SideControl::Policy(p) => {
                    let obs = ArmObservation {
                        tick,
                        stamp_ns,
                        wrist: frames.wrist.clone(),
                        body: frames.body.clone(),
                        state: world.arm_state(tick, stamp_ns),
                        latent: None,
                    };
                    let a = arm_h.act(&mut **p, obs)?;
                    Some(ArmTarget {
                        seq: tick,
                        stamp_ns,
                        source: CommandSource::Policy,
                        pose: a.pose,
                        gripper: a.gripper,
                    })
                }
            };
            if let Some(target) = goal {
                arm_side.set_goal(&target);
            }
            tick += 1;
        }
        arm_side.drive(&mut world);
        world.step(a_quad);
    }
    Ok(report(&world, arm_side.joints.ik_failures))
}
