use falcon_common::msg::{ArmState, CameraFrame, Latent, Pose};

/// One policy-tick observation of the arm side (paper: wrist + body images, end-effector pose, `z_t`).
#[derive(Debug, Clone)]
pub struct ArmObservation {
    pub tick: u64,
    pub stamp_ns: u64,
    pub wrist: Option<CameraFrame>,
    pub body: Option<CameraFrame>,
    pub state: ArmState,
    pub latent: Option<Latent>,
}

/// End-effector pose target in the arm base frame plus gripper opening.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmAction {
    pub pose: Pose,
    pub gripper: f32,
}
