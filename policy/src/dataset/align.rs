//! Approximate-time alignment of several streams on a fixed-rate tick grid (like ROS `message_filters`'
//! cache + latest-before policy): on each tick every stream contributes its latest message at or before the tick,
//! provided that message is no older than the skew budget.

/// One stream's messages for alignment: log times in non-decreasing order.
pub type StreamTimes<'a> = &'a [u64];

/// A tick on which every stream has a fresh enough message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AlignedTick {
    pub time_ns: u64,
    /// Index into each stream's messages (same order as the streams given).
    pub index: Vec<usize>,
    /// `time_ns - message log time` per stream.
    pub skew_ns: Vec<u64>,
}

/// The grid of one episode: `ticks[k]` is None where some stream's latest message was older than the budget.
#[derive(Debug, Clone, Default)]
pub struct Alignment {
    pub period_ns: u64,
    pub ticks: Vec<Option<AlignedTick>>,
}

impl Alignment {
    /// Ticks dropped because a stream's latest message was older than the skew budget.
    pub fn stale(&self) -> usize {
        self.ticks.iter().filter(|t| t.is_none()).count()
    }

    /// Contiguous runs of valid ticks, as ranges over the valid ticks in order (runs never straddle a stale tick).
    pub fn runs(&self) -> Vec<std::ops::Range<usize>> {
        let mut runs = Vec::new();
        let mut valid = 0;
        let mut start = None;
        for tick in &self.ticks {
            match (tick, start) {
                (Some(_), None) => {
                    start = Some(valid);
                    valid += 1;
                }
                (Some(_), Some(_)) => valid += 1,
                (None, Some(s)) => {
                    runs.push(s..valid);
                    start = None;
                }
                (None, None) => {}
            }
        }
        if let Some(s) = start {
            runs.push(s..valid);
        }
        runs
    }
}

/// Aligns `streams` on a grid of `rate_hz` that starts when the last stream delivers its first message (earlier
/// ticks would miss a stream and are skipped) and ends at the last message of any stream.
pub fn align(streams: &[StreamTimes<'_>], rate_hz: f64, max_skew_ns: u64) -> Alignment {
    assert!(rate_hz > 0.0 && rate_hz.is_finite(), "rate must be positive");
    let period_ns = (1e9 / rate_hz).round().max(1.0) as u64;
    if streams.is_empty() || streams.iter().any(|s| s.is_empty()) {
        return Alignment { period_ns, ticks: Vec::new() };
    }
    let start = streams.iter().map(|s| s[0]).max().expect("non-empty");
    let end = streams.iter().map(|s| *s.last().expect("non-empty")).max().expect("non-empty");
    let mut cursor = vec![0usize; streams.len()];
    let mut ticks = Vec::new();
    let mut t = start;
    while t <= end {
        let mut index = Vec::with_capacity(streams.len());
        let mut skew_ns = Vec::with_capacity(streams.len());
        let mut fresh = true;
        for (s, times) in streams.iter().enumerate() {
            while cursor[s] + 1 < times.len() && times[cursor[s] + 1] <= t {
                cursor[s] += 1;
            }
            let skew = t - times[cursor[s]];
            fresh &= skew <= max_skew_ns;
            index.push(cursor[s]);
            skew_ns.push(skew);
        }
        ticks.push(fresh.then_some(AlignedTick { time_ns: t, index, skew_ns }));
        t += period_ns;
    }
    Alignment { period_ns, ticks }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn latest_before_each_tick_within_the_budget() {
        let fast: Vec<u64> = (0..100).map(|i| i * 20 * MS).collect(); // 50 Hz from 0
        let cam: Vec<u64> = (0..30).map(|i| 35 * MS + i * 67 * MS).collect(); // 15 Hz from 35 ms
        let a = align(&[fast.as_slice(), cam.as_slice()], 10.0, 100 * MS);
        assert_eq!(a.period_ns, 100 * MS);
        let first = a.ticks[0].as_ref().unwrap();
        // The grid starts when the camera's first frame arrives.
        assert_eq!(first.time_ns, 35 * MS);
        assert_eq!(first.index, vec![1, 0]);
        assert_eq!(first.skew_ns, vec![15 * MS, 0]);
        for tick in a.ticks.iter().flatten() {
            for (s, times) in [&fast, &cam].iter().enumerate() {
                let i = tick.index[s];
                assert!(times[i] <= tick.time_ns);
                assert!(i + 1 == times.len() || times[i + 1] > tick.time_ns);
            }
        }
        assert_eq!(a.stale(), 0);
        assert_eq!(a.runs(), vec![0..a.ticks.len()]);
    }

    #[test]
    fn a_gap_longer_than_the_budget_splits_the_runs() {
        let mut s: Vec<u64> = (0..10).map(|i| i * 100 * MS).collect();
        s.extend((15..20).map(|i| i * 100 * MS)); // nothing from 1.0 s to 1.4 s
        let other: Vec<u64> = (0..200).map(|i| i * 10 * MS).collect();
        let a = align(&[s.as_slice(), other.as_slice()], 10.0, 150 * MS);
        assert_eq!(a.ticks.len(), 20);
        // Ticks 1.1 ..= 1.4 s see a message 200 ms old or older.
        assert_eq!(a.stale(), 4);
        assert_eq!(a.runs(), vec![0..11, 11..16]);
        assert!(align(&[s.as_slice(), &[]], 10.0, MS).ticks.is_empty());
    }
}
