//! An agent's Zenoh inputs: `z_t`, its own cameras, its own state, estop and episode control — nothing
//! else — and the snapshot of them the control loop works from.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use falcon_common::config::CameraSources;
use falcon_common::msg::{Camera, CameraFrame, EStop, EpisodeControl, Latent};
use falcon_common::transport::{Latest, Node, Subscription};
use falcon_common::WireMessage;

use crate::perception::{Perception, Received};

/// What an agent subscribes to: `z_t`, its own cameras, its own state, estop, and the episode key (where a
/// simulator or an evaluator says the robot was put back to a new start). Nothing else.
pub struct AgentInputs<S> {
    pub latent: Latest<Latent>,
    pub cameras: Vec<(Camera, Latest<CameraFrame>)>,
    pub state: Latest<S>,
    pub estop: Latest<EStop>,
    resets: Arc<AtomicU64>,
    _subscriptions: Vec<Subscription>,
}

impl<S: WireMessage + Clone + Send + 'static> AgentInputs<S> {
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
        let resets = Arc::new(AtomicU64::new(0));
        let forget = EpisodeInputs { latent: latent.clone(), cameras: slots.clone(), state: state.clone() };
        let counter = Arc::clone(&resets);
        subscriptions.push(node.subscribe::<EpisodeControl, _>(keys.episode(), move |msg| {
            if let EpisodeControl::Reset { episode_id, .. } = msg {
                // Emptied here, in the callback, so whatever the slots hold afterwards arrived after the
                // reset: the side never seeds its new episode from the last one's state or frames.
                forget.clear();
                counter.fetch_add(1, Ordering::SeqCst);
                tracing::info!(episode_id, "episode reset: inputs forgotten");
            }
        })?);
        Ok(Self { latent, cameras: slots, state, estop, resets, _subscriptions: subscriptions })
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

    /// Whether a `z_t` stamped at or after `stamp_ns` has arrived.
    pub fn has_latent_since(&self, stamp_ns: u64) -> bool {
        self.latent.get().is_some_and(|(z, _)| z.stamp_ns >= stamp_ns)
    }

    /// The newest `z_t`'s sequence number and how many arrived (for status).
    pub fn latent_progress(&self) -> (Option<u64>, u64) {
        (self.latent.get().map(|(z, _)| z.seq), self.latent.updates())
    }

    /// Episode resets received so far; the loop resets the side when this moves.
    pub fn resets(&self) -> u64 {
        self.resets.load(Ordering::SeqCst)
    }
}

/// The inputs that belong to one episode: the state, the cameras and `z_t` (estop outlives episodes).
struct EpisodeInputs<S> {
    latent: Latest<Latent>,
    cameras: Vec<(Camera, Latest<CameraFrame>)>,
    state: Latest<S>,
}

impl<S: Clone> EpisodeInputs<S> {
    fn clear(&self) {
        self.state.clear();
        self.latent.clear();
        for (_, slot) in &self.cameras {
            slot.clear();
        }
    }
}

fn received<T>(slot: Option<(T, u64)>) -> Option<Received<T>> {
    slot.map(|(value, received_ns)| Received { value, received_ns })
}
