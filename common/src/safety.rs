//! Watchdogs and the safe-stop state machine every driver keeps (DESIGN.md, safety behaviour).

use std::collections::BTreeSet;
use std::fmt;

use crate::keys::Role;
use crate::msg::Camera;

/// Whether an input received at `received_ns` (program clock) is too old at `now_ns`: never received, older
/// than `timeout_ms`, or received more than `timeout_ms` *after* `now_ns`. The last case is a clock that went
/// back (a wall-clock step, a rewound simulator): the receipt time is from before the jump, so its true age is
/// unknown and it must not count as fresh until a new message arrives. A receipt a little in the future (a
/// message that arrived between the loop reading the clock and checking) is within the timeout and fresh.
pub fn is_stale(received_ns: Option<u64>, now_ns: u64, timeout_ms: u64) -> bool {
    match received_ns {
        Some(t) => now_ns.abs_diff(t) > timeout_ms * 1_000_000,
        None => true,
    }
}

/// Tracks when something was last heard from, on the program's clock.
#[derive(Debug, Clone)]
pub struct Freshness {
    timeout_ns: u64,
    last_ns: Option<u64>,
}

impl Freshness {
    pub fn new(timeout_ms: u64) -> Self {
        Self { timeout_ns: timeout_ms * 1_000_000, last_ns: None }
    }

    pub fn mark(&mut self, now_ns: u64) {
        self.last_ns = Some(now_ns);
    }

    pub fn age_ns(&self, now_ns: u64) -> Option<u64> {
        self.last_ns.map(|t| now_ns.saturating_sub(t))
    }

    /// Never heard from counts as stale.
    pub fn is_fresh(&self, now_ns: u64) -> bool {
        !is_stale(self.last_ns, now_ns, self.timeout_ns / 1_000_000)
    }
}

/// Why a driver is holding instead of following its policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize)]
pub enum StopReason {
    EStop,
    LatentStale,
    CameraStale(CameraId),
    StateStale,
    /// The policy (or teleop source) has produced nothing yet or failed.
    NoCommand,
    /// The operator let go (or was lost): the side holds its pose before its policy drives again.
    HandingBack,
}

/// [`Camera`] with an ordering, so reasons can live in a sorted set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize)]
pub enum CameraId {
    Wrist,
    Body,
    Head,
}

impl From<Camera> for CameraId {
    fn from(c: Camera) -> Self {
        match c {
            Camera::Wrist => CameraId::Wrist,
            Camera::Body => CameraId::Body,
            Camera::Head => CameraId::Head,
        }
    }
}

impl fmt::Display for StopReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            StopReason::EStop => write!(f, "estop engaged"),
            StopReason::LatentStale => write!(f, "z_t stale"),
            StopReason::CameraStale(c) => write!(f, "{c:?} camera stale"),
            StopReason::StateStale => write!(f, "own state stale"),
            StopReason::NoCommand => write!(f, "no command from the policy"),
            StopReason::HandingBack => write!(f, "handing back to the policy"),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum SafetyState {
    Running,
    SafeStop,
}

/// Holds the set of active stop reasons and logs each change once, not every tick.
#[derive(Debug)]
pub struct SafetyMonitor {
    role: Role,
    active: BTreeSet<StopReason>,
    started: bool,
    pub transitions: u64,
}

impl SafetyMonitor {
    pub fn new(role: Role) -> Self {
        Self { role, active: BTreeSet::new(), started: false, transitions: 0 }
    }

    pub fn update(&mut self, now_active: BTreeSet<StopReason>) -> SafetyState {
        for added in now_active.difference(&self.active) {
            tracing::warn!(role = %self.role, "safe-stop: {added}");
        }
        for cleared in self.active.difference(&now_active) {
            tracing::info!(role = %self.role, "cleared: {cleared}");
        }
        let was_stopped = !self.active.is_empty() || !self.started;
        let stopped = !now_active.is_empty();
        if was_stopped != stopped || !self.started {
            self.transitions += 1;
            if stopped {
                tracing::warn!(role = %self.role, "holding (safe-stop)");
            } else {
                tracing::info!(role = %self.role, "running");
            }
        }
        self.started = true;
        self.active = now_active;
        self.state()
    }

    pub fn state(&self) -> SafetyState {
        if self.active.is_empty() {
            SafetyState::Running
        } else {
            SafetyState::SafeStop
        }
    }

    pub fn reasons(&self) -> impl Iterator<Item = &StopReason> {
        self.active.iter()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn never_heard_is_stale_and_timeout_is_inclusive() {
        let mut f = Freshness::new(300);
        assert!(!f.is_fresh(0));
        f.mark(1_000);
        assert!(f.is_fresh(1_000 + 300_000_000));
        assert!(!f.is_fresh(1_000 + 300_000_001));
    }

    #[test]
    fn a_receipt_from_before_a_backward_clock_jump_is_stale() {
        let received = 40_000_000_000;
        // Just received, or arrived while the loop read its clock: fresh.
        assert!(!is_stale(Some(received), received, 300));
        assert!(!is_stale(Some(received), received - 1_000_000, 300));
        // The clock went back 30 s: the old receipt must not look fresh for the next 30 s.
        assert!(is_stale(Some(received), received - 30_000_000_000, 300));
        // ... and forward 30 s: stale as well.
        assert!(is_stale(Some(received), received + 30_000_000_000, 300));
        assert!(is_stale(None, received, 300));
        let mut f = Freshness::new(300);
        f.mark(received);
        assert!(!f.is_fresh(received - 30_000_000_000));
    }

    #[test]
    fn monitor_counts_transitions_not_ticks() {
        let mut m = SafetyMonitor::new(Role::AgentBase);
        let stale: BTreeSet<_> = [StopReason::LatentStale].into();
        for _ in 0..10 {
            assert_eq!(m.update(stale.clone()), SafetyState::SafeStop);
        }
        for _ in 0..10 {
            assert_eq!(m.update(BTreeSet::new()), SafetyState::Running);
        }
        assert_eq!(m.transitions, 2);
    }
}
