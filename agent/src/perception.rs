//! A snapshot of what one side perceives (own state, own cameras, `z_t`, estop), and the one rule that turns
//! staleness and estop into stop reasons. The Zenoh loop builds it from subscriptions; in-process evaluation
//! builds it from the simulator; both stop for the same reasons.

use std::collections::BTreeSet;

use falcon_common::config::SafetyConfig;
use falcon_common::msg::{Camera, CameraFrame, Latent};
use falcon_common::safety::{is_stale, StopReason};

use crate::observation::Observation;

/// A value and when it was received, on the program's clock.
#[derive(Debug, Clone)]
pub struct Received<T> {
    pub value: T,
    pub received_ns: u64,
}

impl<T> Received<T> {
    pub fn now(value: T, now_ns: u64) -> Self {
        Self { value, received_ns: now_ns }
    }
}

/// What drives a side.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Driving {
    /// The side's policy, which needs fresh perception (and `z_t` when it is conditioned on it).
    Policy { needs_latent: bool },
    /// A human: own state and perception are the operator's concern, estop is not.
    Teleop,
}

#[derive(Debug, Clone)]
pub struct Perception<S> {
    pub state: Option<Received<S>>,
    /// The side's cameras, in the side's order.
    pub cameras: Vec<(Camera, Option<Received<CameraFrame>>)>,
    pub latent: Option<Received<Latent>>,
    pub estop: bool,
}

impl<S: Clone> Perception<S> {
    /// Why the side must hold now. A policy stops for stale state, cameras, and `z_t` (when the config
    /// requires it or the policy is conditioned on it); a teleoperated side only for estop.
    pub fn stop_reasons(&self, now_ns: u64, safety: &SafetyConfig, driving: Driving) -> BTreeSet<StopReason> {
        let stale = |received: Option<u64>, timeout_ms: u64| is_stale(received, now_ns, timeout_ms);
        let mut reasons = BTreeSet::new();
        if self.estop {
            reasons.insert(StopReason::EStop);
        }
        let Driving::Policy { needs_latent } = driving else { return reasons };
        if stale(self.state.as_ref().map(|s| s.received_ns), safety.state_timeout_ms) {
            reasons.insert(StopReason::StateStale);
        }
        if (safety.require_latent || needs_latent)
            && stale(self.latent.as_ref().map(|z| z.received_ns), safety.latent_timeout_ms)
        {
            reasons.insert(StopReason::LatentStale);
        }
        for (camera, frame) in &self.cameras {
            if stale(frame.as_ref().map(|f| f.received_ns), safety.camera_timeout_ms) {
                reasons.insert(StopReason::CameraStale((*camera).into()));
            }
        }
        reasons
    }

    /// The policy's observation for `tick`, taken at `now_ns`; None before the first state.
    pub fn observation(&self, tick: u64, now_ns: u64) -> Option<Observation<S>> {
        let state = self.state.as_ref()?.value.clone();
        Some(Observation {
            tick,
            stamp_ns: now_ns,
            cameras: self.cameras.iter().map(|(c, f)| (*c, f.as_ref().map(|f| f.value.clone()))).collect(),
            state,
            latent: self.latent.as_ref().map(|z| z.value.clone()),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn perception(latent: bool) -> Perception<u32> {
        Perception {
            state: Some(Received::now(1, 1_000)),
            cameras: vec![],
            latent: latent.then(|| {
                let z = Latent {
                    seq: 1,
                    stamp_ns: 1_000,
                    task_id: "t1".into(),
                    model_hash: "test".into(),
                    h: vec![0.0; 4],
                    rho: vec![1.0],
                    progress: 0.0,
                };
                Received::now(z, 1_000)
            }),
            estop: false,
        }
    }

    #[test]
    fn a_policy_conditioned_on_z_t_stops_without_it_even_when_the_config_does_not_require_it() {
        let safety = SafetyConfig { require_latent: false, ..SafetyConfig::default() };
        let without = perception(false);
        assert!(without.stop_reasons(1_000, &safety, Driving::Policy { needs_latent: false }).is_empty());
        let reasons = without.stop_reasons(1_000, &safety, Driving::Policy { needs_latent: true });
        assert!(reasons.contains(&StopReason::LatentStale), "{reasons:?}");
        assert!(perception(true).stop_reasons(1_000, &safety, Driving::Policy { needs_latent: true }).is_empty());
    }

    #[test]
    fn a_teleoperated_side_stops_for_estop_only() {
        let safety = SafetyConfig::default();
        let mut p = perception(false);
        p.state = None;
        assert!(p.stop_reasons(5_000_000_000, &safety, Driving::Teleop).is_empty());
        p.estop = true;
        assert_eq!(p.stop_reasons(0, &safety, Driving::Teleop), [StopReason::EStop].into());
        let policy = p.stop_reasons(5_000_000_000, &safety, Driving::Policy { needs_latent: false });
        assert!(policy.contains(&StopReason::StateStale) && policy.contains(&StopReason::EStop));
    }
}
