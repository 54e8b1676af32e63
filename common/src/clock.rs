//! Time sources. Stamps and watchdogs read a [`Clock`]: wall time on a robot, simulated time from the `clock`
//! key in lockstep simulation (the simulator publishes [`ClockTick`](crate::msg::ClockTick)s).

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{SystemTime, UNIX_EPOCH};

/// A source of nanosecond timestamps. Cheap to clone; shared by every loop of a program.
#[derive(Debug, Clone)]
pub enum Clock {
    Wall,
    /// Simulated time, advanced by whoever holds the [`SimTime`] (the `clock` subscription).
    Sim(SimTime),
}

impl Clock {
    pub fn now_ns(&self) -> u64 {
        match self {
            Clock::Wall => wall_ns(),
            Clock::Sim(t) => t.now_ns(),
        }
    }

    pub fn is_simulated(&self) -> bool {
        matches!(self, Clock::Sim(_))
    }
}

pub fn wall_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0)
}

/// Shared simulated time. Monotonic: a tick older than the current time (a replayed or reordered message) is
/// ignored, and a jump forward is accepted as is (watchdogs then see everything as stale, which is safe).
#[derive(Debug, Clone, Default)]
pub struct SimTime(Arc<AtomicU64>);

impl SimTime {
    pub fn now_ns(&self) -> u64 {
        self.0.load(Ordering::Acquire)
    }

    /// Advances to `ns`; returns false when `ns` is in the past and was ignored.
    pub fn advance_to(&self, ns: u64) -> bool {
        self.0.fetch_max(ns, Ordering::AcqRel) <= ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_time_never_runs_backwards() {
        let t = SimTime::default();
        let clock = Clock::Sim(t.clone());
        assert!(t.advance_to(5_000));
        assert!(!t.advance_to(1_000));
        assert_eq!(clock.now_ns(), 5_000);
    }
}
