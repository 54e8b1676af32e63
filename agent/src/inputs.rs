//! An agent's Zenoh inputs: `z_t`, its own cameras, its own state and estop — nothing else — and the snapshot
//! of them the control loop works from.

use falcon_common::config::CameraSources;
use falcon_common::msg::{Camera, CameraFrame, EStop, Latent};
use falcon_common::transport::{Latest, Node, Subscription};
use falcon_common::WireMessage;

use crate::perception::{Perception, Received};

/// What an agent subscribes to: `z_t`, its own cameras, its own state, and estop. Nothing else.
pub struct AgentInputs<S> {
    pub latent: Latest<Latent>,
    pub cameras: Vec<(Camera, Latest<CameraFrame>)>,
    pub state: Latest<S>,
    pub estop: Latest<EStop>,
    _subscriptions: Vec<Subscription>,
}

impl<S: WireMessage + Clone> AgentInputs<S> {
    /// Subscribes `cameras` from where `sources` says each comes from (native keys unless configured).
    pub fn subscribe(
        node: &Node,
        cameras: &[Camera],
        sources: &CameraSources,
        state_key: String,
    ) -> anyhow::Result<Self> {
        let keys = node.keys().clone();
        let (latent, s1) = node.subscribe_latest::<Latent>(keys.latent())?;
        let (state, s2) = node.subscribe_latest::<S>(state_key)?;
        let (estop, s3) = node.subscribe_latest::<EStop>(keys.estop())?;
        let mut subscriptions = vec![s1, s2, s3];
        let mut slots = Vec::new();
        for &camera in cameras {
            let (slot, sub) = node.subscribe_camera(camera, sources.get(camera))?;
            slots.push((camera, slot));
            subscriptions.push(sub);
        }
        Ok(Self { latent, cameras: slots, state, estop, _subscriptions: subscriptions })
    }

    /// What the side perceives now: the latest of each input with its receipt time on the local clock.
    pub fn perceive(&self) -> Perception<S> {
        Perception {
            state: received(self.state.get()),
            cameras: self.cameras.iter().map(|(c, slot)| (*c, received(slot.get()))).collect(),
            latent: received(self.latent.get()),
            estop: self.estop.get().is_some_and(|(e, _)| e.engaged),
        }
    }

    /// The newest `z_t`'s sequence number and how many arrived (for status).
    pub fn latent_progress(&self) -> (Option<u64>, u64) {
        (self.latent.get().map(|(z, _)| z.seq), self.latent.updates())
    }
}

fn received<T>(slot: Option<(T, u64)>) -> Option<Received<T>> {
    slot.map(|(value, received_ns)| Received { value, received_ns })
}
