//! Fixed-rate loops that keep a schedule (no drift) and record how late each tick woke up.

use std::time::{Duration, Instant};

/// Wake-up lateness statistics of a loop, in microseconds.
#[derive(Debug, Clone, Default)]
pub struct JitterStats {
    samples_us: Vec<u32>,
    pub overruns: u64,
    pub ticks: u64,
}

const MAX_JITTER_SAMPLES: usize = 100_000;

impl JitterStats {
    pub fn record(&mut self, late: Duration) {
        self.ticks += 1;
        // Keep memory bounded on long runs: a ring of the most recent samples.
        let us = late.as_micros().min(u32::MAX as u128) as u32;
        if self.samples_us.len() < MAX_JITTER_SAMPLES {
            self.samples_us.push(us);
        } else {
            let i = (self.ticks as usize) % MAX_JITTER_SAMPLES;
            self.samples_us[i] = us;
        }
    }

    /// Percentile in microseconds (`q` in [0, 1]); 0 when nothing was recorded.
    pub fn percentile_us(&self, q: f64) -> u32 {
        percentile(&self.samples_us, q)
    }

    pub fn summary(&self) -> String {
        format!(
            "ticks {} overruns {} jitter p50 {} us p99 {} us max {} us",
            self.ticks,
            self.overruns,
            self.percentile_us(0.5),
            self.percentile_us(0.99),
            self.percentile_us(1.0)
        )
    }
}

/// Percentile of unsorted samples by nearest rank.
pub fn percentile<T: Copy + Ord + Default>(samples: &[T], q: f64) -> T {
    if samples.is_empty() {
        return T::default();
    }
    let mut sorted = samples.to_vec();
    sorted.sort_unstable();
    let rank = ((q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64).round()) as usize;
    sorted[rank]
}

/// A loop at a fixed period. Ticks are scheduled on an absolute timeline; after an overrun of more than one
/// period the schedule restarts from now instead of bursting to catch up.
#[derive(Debug)]
pub struct RateLoop {
    period: Duration,
    next: Instant,
    pub stats: JitterStats,
}

impl RateLoop {
    pub fn new(hz: f64) -> Self {
        let period = Duration::from_secs_f64(1.0 / hz);
        Self { period, next: Instant::now() + period, stats: JitterStats::default() }
    }

    pub fn period(&self) -> Duration {
        self.period
    }

    /// Schedules the next tick one period from now, after a deliberate pause (not an overrun).
    pub fn restart(&mut self) {
        self.next = Instant::now() + self.period;
    }

    /// Sleeps until the next tick and records the lateness.
    pub fn wait(&mut self) {
        let now = Instant::now();
        if self.next > now {
            std::thread::sleep(self.next - now);
        }
        let woke = Instant::now();
        let late = woke.saturating_duration_since(self.next);
        self.stats.record(late);
        self.next += self.period;
        if woke > self.next {
            self.stats.overruns += 1;
            self.next = woke + self.period;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentile_by_nearest_rank() {
        let v: Vec<u32> = (1..=100).collect();
        assert_eq!(percentile(&v, 0.5), 51);
        assert_eq!(percentile(&v, 1.0), 100);
        assert_eq!(percentile::<u32>(&[], 0.5), 0);
    }

    #[test]
    fn loop_keeps_its_schedule() {
        let mut rate = RateLoop::new(200.0);
        let start = Instant::now();
        for _ in 0..20 {
            rate.wait();
        }
        // 20 ticks at 5 ms: the absolute schedule means at least 100 ms passed.
        assert!(start.elapsed() >= Duration::from_millis(95));
        assert_eq!(rate.stats.ticks, 20);
    }
}
