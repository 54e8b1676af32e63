//! Policy doubles shared by the evaluation tests.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

use falcon_agent::Policy;
use falcon_agent_base::{BaseAction, BaseObservation};
use falcon_common::msg::Camera;

/// Stands still, counting what it saw (the counters outlive the policy, which the runtime owns).
#[derive(Default, Clone)]
pub struct StandStill {
    pub calls: Arc<AtomicUsize>,
    pub frames_seen: Arc<AtomicUsize>,
}

impl Policy<BaseObservation, BaseAction> for StandStill {
    fn name(&self) -> String {
        "stand-still".into()
    }
    fn checkpoint_hash(&self) -> String {
        String::new()
    }
    fn obs_horizon(&self) -> usize {
        2
    }
    fn n_execute(&self) -> usize {
        8
    }
    fn infer(&mut self, window: &[BaseObservation]) -> anyhow::Result<Vec<BaseAction>> {
        assert_eq!(window.len(), 2);
        self.calls.fetch_add(1, Ordering::SeqCst);
        let seen = window.iter().filter(|o| o.camera(Camera::Head).is_some() && o.camera(Camera::Body).is_some());
        self.frames_seen.fetch_add(seen.count(), Ordering::SeqCst);
        Ok(vec![[0.0, 0.0, 0.0, 0.0, 0.30]; 16])
    }
}
