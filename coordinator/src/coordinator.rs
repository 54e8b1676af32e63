//! The coordinator loop: gather the newest frames and states, encode, publish `z_t` at the latent rate.
//! When an input is stale it publishes nothing, so both agents fall into safe-stop rather than act on a
//! latent computed from old data.

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use falcon_common::cli::Runtime;
use falcon_common::config::SafetyConfig;
use falcon_common::msg::{ArmState, BaseState, Camera, CameraFrame, Latent};
use falcon_common::pace::Pacer;
use falcon_common::transport::Latest;

use crate::encoder::{CoordinatorObservation, LatentEncoder};

/// The coordinator's inputs that are stale at `now`: never received, or received more than their timeout ago
/// (`safety.camera_timeout_ms`, `safety.state_timeout_ms`). While any is, no `z_t` is published; the in-process
/// evaluation applies the same rule.
pub fn stale_inputs(
    now: u64,
    cameras: &[(Camera, Option<u64>)],
    arm: Option<u64>,
    base: Option<u64>,
    safety: &SafetyConfig,
) -> BTreeSet<String> {
    let fresh = |received: Option<u64>, timeout_ms: u64| {
        received.is_some_and(|t| now.saturating_sub(t) <= timeout_ms * 1_000_000)
    };
    let mut missing = BTreeSet::new();
    for (camera, received) in cameras {
        if !fresh(*received, safety.camera_timeout_ms) {
            missing.insert(format!("{} camera", camera.name()));
        }
    }
    if !fresh(arm, safety.state_timeout_ms) {
        missing.insert("arm state".to_string());
    }
    if !fresh(base, safety.state_timeout_ms) {
        missing.insert("base state".to_string());
    }
    missing
}

pub fn run(rt: Runtime, mut encoder: Box<dyn LatentEncoder>) -> anyhow::Result<()> {
    let node = &rt.node;
    let keys = node.keys().clone();
    let clock = node.clock().clone();
    let mut subscriptions = Vec::new();
    let mut cameras: Vec<(Camera, Latest<CameraFrame>)> = Vec::new();
    for camera in Camera::ALL {
        let (slot, sub) = node.subscribe_camera(camera, rt.config.cameras.get(camera))?;
        cameras.push((camera, slot));
        subscriptions.push(sub);
    }
    let (arm, s) = node.subscribe_latest::<ArmState>(keys.arm_state())?;
    subscriptions.push(s);
    let (base, s) = node.subscribe_latest::<BaseState>(keys.base_state())?;
    subscriptions.push(s);
    let latent_pub = node.publisher::<Latent>(keys.latent())?;
    tracing::info!(encoder = %encoder.name(), hash = %encoder.model_hash(), task = %encoder.task_id(), "coordinator up");

    let safety = &rt.config.safety;
    // On the simulator's clock (lockstep) the coordinator ticks once per latent period of simulated time, at
    // the step it enters it, so z_t is computed from the same frames whatever the host's speed; the agents wait
    // for that step's z_t (`falcon_agent::run`).
    let mut pacer = Pacer::new(&clock, rt.config.rates.latent_hz);
    let mut seq = 0u64;
    let mut missing_logged: BTreeSet<String> = BTreeSet::new();
    let mut last_status = Instant::now() - Duration::from_secs(1);
    let mut encode_ms = 0.0;
    let (task_id, model_hash) = (encoder.task_id(), encoder.model_hash());

    while let Some(now) = pacer.wait(&clock, &rt.shutdown) {
        let received: Vec<(Camera, Option<u64>)> = cameras.iter().map(|(c, slot)| (*c, slot.received_ns())).collect();
        let missing = stale_inputs(now, &received, arm.received_ns(), base.received_ns(), safety);
        if missing != missing_logged {
            if missing.is_empty() {
                tracing::info!("all inputs fresh: publishing z_t");
            } else {
                tracing::warn!(?missing, "inputs stale: not publishing z_t");
            }
            missing_logged = missing.clone();
        }
        if missing.is_empty() {
            let frame = |c: Camera| cameras.iter().find(|(k, _)| *k == c).and_then(|(_, s)| s.get()).map(|(f, _)| f);
            let (Some(wrist), Some(body), Some(head), Some((arm_state, _)), Some((base_state, _))) =
                (frame(Camera::Wrist), frame(Camera::Body), frame(Camera::Head), arm.get(), base.get())
            else {
                continue;
            };
            let obs = CoordinatorObservation { stamp_ns: now, wrist, body, head, arm: arm_state, base: base_state };
            let t0 = Instant::now();
            match encoder.encode(&obs) {
                Ok(parts) => {
                    encode_ms = t0.elapsed().as_secs_f64() * 1e3;
                    seq += 1;
                    let z = Latent {
                        seq,
                        stamp_ns: now,
                        task_id: task_id.clone(),
                        model_hash: model_hash.clone(),
                        h: parts.h,
                        rho: parts.rho,
                        progress: parts.progress,
                    };
                    if let Err(e) = latent_pub.put(&z) {
                        tracing::error!("not publishing z_t: {e:#}");
                    }
                }
                Err(e) => tracing::error!("encoder failed: {e:#}"),
            }
        }
        if last_status.elapsed() >= Duration::from_millis(200) {
            last_status = Instant::now();
            node.set_status(serde_json::json!({
                "published": seq,
                "missing": missing,
                "encode_ms": encode_ms,
                "loop": pacer.summary(),
            }));
        }
    }
    tracing::info!(published = seq, loop_stats = %pacer.summary(), "coordinator stopped");
    drop(subscriptions);
    Ok(())
}
