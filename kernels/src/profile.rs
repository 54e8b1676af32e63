//! Shape recording for per-op profiles: while recording is on, every kernel call notes its op name and input
//! shapes, so a benchmark can replay one training step's ops one by one (composed and fused) and say where the
//! time goes.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;

/// One recorded kernel call.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OpCall {
    pub op: &'static str,
    pub shapes: Vec<Vec<usize>>,
    /// Scalar parameters that change the op (groups, padding, stride), in the op's own order.
    pub params: Vec<usize>,
}

static RECORDING: AtomicBool = AtomicBool::new(false);
static CALLS: Mutex<Vec<OpCall>> = Mutex::new(Vec::new());

/// Start recording (clears what was recorded before).
pub fn start() {
    CALLS.lock().unwrap_or_else(|e| e.into_inner()).clear();
    RECORDING.store(true, Ordering::Relaxed);
}

/// Stop recording and return the calls in order.
pub fn stop() -> Vec<OpCall> {
    RECORDING.store(false, Ordering::Relaxed);
    std::mem::take(&mut *CALLS.lock().unwrap_or_else(|e| e.into_inner()))
}

/// Note one call (cheap when not recording).
pub fn record(op: &'static str, shapes: &[&[usize]], params: &[usize]) {
    if RECORDING.load(Ordering::Relaxed) {
        let call = OpCall { op, shapes: shapes.iter().map(|s| s.to_vec()).collect(), params: params.to_vec() };
        CALLS.lock().unwrap_or_else(|e| e.into_inner()).push(call);
    }
}
