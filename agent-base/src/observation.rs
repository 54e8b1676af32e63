use falcon_common::msg::{BaseState, CameraFrame, Latent};

/// One policy-tick observation of the base side (paper: head + body images, base proprio, `z_t`).
#[derive(Debug, Clone)]
pub struct BaseObservation {
    pub tick: u64,
    pub stamp_ns: u64,
    pub head: Option<CameraFrame>,
    pub body: Option<CameraFrame>,
    pub state: BaseState,
    /// Absent for the no-coordinator baselines and while `z_t` is not required.
    pub latent: Option<Latent>,
}

/// `a_quad = [vx, vy, wz, pitch, height]`.
pub type BaseAction = [f32; 5];
