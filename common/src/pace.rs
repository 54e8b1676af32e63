//! When a program's loop ticks (the agents' sides, the coordinator, teleop senders). On the wall clock: a
//! fixed-rate loop. On the simulator's clock (lockstep): exactly
//! once per driver period of simulated time, as soon as the clock enters it — so a run's commands depend on
//! simulated time only, never on how fast the host is (the simulator waits for each answer).

use std::time::Duration;

use crate::cli::Shutdown;
use crate::rate::RateLoop;
use crate::Clock;

/// How long to sleep between looks at a simulated clock that has not advanced.
const SIM_POLL: Duration = Duration::from_micros(200);

pub enum Pacer {
    Wall(RateLoop),
    Sim { period_ns: u64, last_period: Option<u64>, ticks: u64 },
}

impl Pacer {
    pub fn new(clock: &Clock, hz: f64) -> Self {
        if clock.is_simulated() {
            Pacer::Sim { period_ns: (1e9 / hz).round() as u64, last_period: None, ticks: 0 }
        } else {
            Pacer::Wall(RateLoop::new(hz))
        }
    }

    /// Waits for the next tick and returns the clock's time then; None when shutdown was requested meanwhile.
    pub fn wait(&mut self, clock: &Clock, shutdown: &Shutdown) -> Option<u64> {
        match self {
            Pacer::Wall(rate) => {
                rate.wait();
                (!shutdown.requested()).then(|| clock.now_ns())
            }
            Pacer::Sim { period_ns, last_period, ticks } => loop {
                if shutdown.requested() {
                    return None;
                }
                let now = clock.now_ns();
                // A sim clock at 0 has not received its first tick yet.
                let period = now / *period_ns;
                if now > 0 && *last_period != Some(period) {
                    *last_period = Some(period);
                    *ticks += 1;
                    return Some(now);
                }
                std::thread::sleep(SIM_POLL);
            },
        }
    }

    pub fn summary(&self) -> String {
        match self {
            Pacer::Wall(rate) => rate.stats.summary(),
            Pacer::Sim { ticks, .. } => format!("{ticks} ticks on the simulator's clock"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::SimTime;

    #[test]
    fn on_sim_time_it_ticks_once_per_period_the_clock_enters() {
        let time = SimTime::default();
        let clock = Clock::Sim(time.clone());
        let shutdown = Shutdown::default();
        let mut pacer = Pacer::new(&clock, 50.0); // 20 ms periods
        let mut tick_at = |ns: u64| {
            time.advance_to(ns);
            pacer.wait(&clock, &shutdown).unwrap() / 20_000_000
        };
        assert_eq!(tick_at(1_000_000_000), 50);
        // 1.01 s is still period 50: the next tick comes only when 1.02 s enters period 51.
        time.advance_to(1_010_000_000);
        assert_eq!(tick_at(1_020_000_000), 51);
        // Periods the clock jumped over give one tick, not a burst.
        assert_eq!(tick_at(1_070_000_000), 53);
        // No new period: the pacer waits (until shutdown), it does not tick again.
        let stopper = {
            let shutdown = shutdown.clone();
            std::thread::spawn(move || {
                std::thread::sleep(Duration::from_millis(50));
                shutdown.request();
            })
        };
        assert_eq!(pacer.wait(&clock, &shutdown), None);
        stopper.join().unwrap();
    }
}
