use falcon_common::msg::{ArmState, BaseState, CameraFrame};

/// Everything the coordinator sees at one tick (paper Eq. 2: `I_t`, `s_t`, `p_text`).
#[derive(Debug, Clone)]
pub struct CoordinatorObservation {
    pub stamp_ns: u64,
    pub wrist: CameraFrame,
    pub body: CameraFrame,
    pub head: CameraFrame,
    pub arm: ArmState,
    pub base: BaseState,
}

/// The encoder's output before it is stamped and published.
#[derive(Debug, Clone, PartialEq)]
pub struct LatentParts {
    pub h: Vec<f32>,
    pub rho: Vec<f32>,
    pub progress: f32,
}

/// `f_CLIP(I_t, s_t, p_text)`: the frozen CLIP backbone, the trainable adapter and the phase/progress head.
pub trait LatentEncoder: Send {
    fn name(&self) -> String;
    /// Content hash of the coordinator checkpoint, carried in every `z_t`.
    fn model_hash(&self) -> String;
    /// Id of the task this encoder was built for ([`falcon_tasks::Task`]: its instruction and the ongoing and
    /// done prompts of its K phases, so `rho` has K entries).
    fn task_id(&self) -> String;
    fn encode(&mut self, obs: &CoordinatorObservation) -> anyhow::Result<LatentParts>;
}
