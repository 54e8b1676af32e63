//! One policy-tick observation of a side: its own cameras, its own state, and `z_t` when one arrived.

use falcon_common::msg::{Camera, CameraFrame, Latent};

#[derive(Debug, Clone)]
pub struct Observation<S> {
    pub tick: u64,
    pub stamp_ns: u64,
    /// The side's cameras in the side's order; None until a camera's first frame.
    pub cameras: Vec<(Camera, Option<CameraFrame>)>,
    pub state: S,
    /// Absent before the coordinator's first `z_t` (and for baselines without one).
    pub latent: Option<Latent>,
}

impl<S> Observation<S> {
    pub fn camera(&self, camera: Camera) -> Option<&CameraFrame> {
        self.cameras.iter().find(|(c, _)| *c == camera).and_then(|(_, f)| f.as_ref())
    }
}
