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

/// Shared simulated time. A tick slightly older than the current time (a replayed or reordered message) is
/// ignored; a jump forward is accepted as is (watchdogs then see everything as stale, which is safe). A tick more
/// than [`REWIND_NS`] in the past is a rewind (the simulator restarted or reset its clock) and is followed:
/// ignoring it would freeze this program's time until the simulator caught up, and with a frozen clock no
/// watchdog ages and no policy tick comes (see [`crate::safety::is_stale`] for how receipt times from before the
/// rewind are judged).
#[derive(Debug, Clone, Default)]
pub struct SimTime(Arc<AtomicU64>);

/// How far back a tick must lie to count as a rewind rather than a reordered message.
pub const REWIND_NS: u64 = 1_000_000_000;

impl SimTime {
    pub fn now_ns(&self) -> u64 {
        self.0.load(Ordering::Acquire)
    }

    /// Advances to `ns`, or rewinds to it when it is more than [`REWIND_NS`] in the past; returns false when
    /// `ns` was a slightly older tick and was ignored.
    pub fn advance_to(&self, ns: u64) -> bool {
        let mut current = self.0.load(Ordering::Acquire);
        loop {
            let rewind = current.saturating_sub(ns) > REWIND_NS;
            if ns < current && !rewind {
                return false;
            }
            match self.0.compare_exchange_weak(current, ns, Ordering::AcqRel, Ordering::Acquire) {
                Ok(_) => {
                    if rewind {
                        tracing::warn!(from_ns = current, to_ns = ns, "simulated clock rewound: following it");
                    }
                    return true;
                }
                Err(seen) => current = seen,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_time_ignores_reordered_ticks() {
        let t = SimTime::default();
        let clock = Clock::Sim(t.clone());
        assert!(t.advance_to(5_000));
        assert!(!t.advance_to(1_000));
        assert_eq!(clock.now_ns(), 5_000);
        // Up to REWIND_NS back is still a reordered tick.
        assert!(t.advance_to(10 * REWIND_NS));
        assert!(!t.advance_to(9 * REWIND_NS));
        assert_eq!(clock.now_ns(), 10 * REWIND_NS);
    }

    #[test]
    fn sim_time_follows_a_rewind_and_a_jump_forward() {
        let t = SimTime::default();
        assert!(t.advance_to(40 * REWIND_NS));
        // The simulator restarted from 10 s: time follows instead of freezing at 40 s.
        assert!(t.advance_to(10 * REWIND_NS));
        assert_eq!(t.now_ns(), 10 * REWIND_NS);
        assert!(t.advance_to(10 * REWIND_NS + 5));
        assert_eq!(t.now_ns(), 10 * REWIND_NS + 5);
        assert!(t.advance_to(70 * REWIND_NS));
        assert_eq!(t.now_ns(), 70 * REWIND_NS);
    }
}
