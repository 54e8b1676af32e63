//! Receding-horizon execution of action chunks.
//!
//! A policy predicts `horizon` actions from an observation taken at tick `t0`; the agent executes up to
//! `n_execute` of them, one per control tick, then asks for a new chunk. When inference takes longer than a
//! tick, the actions whose time already passed are skipped so the executed action always belongs to the
//! current tick (latency-aware alignment), and the new chunk replaces the old one without a jump back in time.
//!
//! A new chunk is planned from the observation of the tick that used up the old one, so its first action is
//! for a tick the old chunk already served: that action is *superseded*, not late. Only an action for a tick
//! that went without one (inference slower than a tick, or a missed tick) counts as *skipped late*.
//!
//! Before the first action of a run (or after [`ChunkQueue::clear`], when the side held), no chunk covers the
//! ticks the first inference takes: those ticks count as *warm-up*, apart from the policy falling behind.

use std::collections::VecDeque;

#[derive(Debug, Clone)]
pub struct ChunkQueue<A> {
    /// (tick the action is meant for, action)
    actions: VecDeque<(u64, A)>,
    n_execute: usize,
    executed_since_refill: usize,
    /// The last tick an action was executed for.
    last_executed: Option<u64>,
    /// Actions dropped because their tick passed without an action: the policy fell behind.
    pub skipped_late: u64,
    /// Actions dropped because the previous chunk already served their tick (normal re-planning).
    pub superseded: u64,
    /// Ticks without an action once the side had started acting (the chunk ran out).
    pub underruns: u64,
    /// Ticks without an action before the first one since the start (or a clear): the first inference.
    pub warmup: u64,
}

impl<A: Clone> ChunkQueue<A> {
    pub fn new(n_execute: usize) -> Self {
        Self {
            actions: VecDeque::new(),
            n_execute: n_execute.max(1),
            executed_since_refill: 0,
            last_executed: None,
            skipped_late: 0,
            superseded: 0,
            underruns: 0,
            warmup: 0,
        }
    }

    /// Installs a chunk predicted from the observation at `observed_tick`, now that it is `now_tick`.
    /// Actions meant for ticks before `now_tick` are dropped; at most `n_execute` from the observation are kept.
    pub fn install(&mut self, chunk: Vec<A>, observed_tick: u64, now_tick: u64) {
        self.actions.clear();
        let late = now_tick.saturating_sub(observed_tick) as usize;
        let keep_until = self.n_execute.max(late + 1).min(chunk.len());
        for (i, a) in chunk.into_iter().enumerate().take(keep_until) {
            let tick = observed_tick + i as u64;
            if tick < now_tick {
                match self.last_executed {
                    Some(served) if tick <= served => self.superseded += 1,
                    Some(_) => self.skipped_late += 1,
                    // A warm-up tick: counted by `pop`, which found no action for it.
                    None => {}
                }
                continue;
            }
            self.actions.push_back((tick, a));
        }
        self.executed_since_refill = 0;
    }

    /// The action for `now_tick`, dropping any that are overdue. `None` when the chunk ran out.
    pub fn pop(&mut self, now_tick: u64) -> Option<A> {
        while let Some((tick, _)) = self.actions.front() {
            if *tick < now_tick {
                self.actions.pop_front();
                if self.last_executed.is_some() {
                    self.skipped_late += 1;
                }
            } else {
                break;
            }
        }
        match self.actions.front() {
            Some((tick, _)) if *tick == now_tick => {
                self.executed_since_refill += 1;
                self.last_executed = Some(now_tick);
                self.actions.pop_front().map(|(_, a)| a)
            }
            _ => {
                if self.last_executed.is_some() {
                    self.underruns += 1;
                } else {
                    self.warmup += 1;
                }
                None
            }
        }
    }

    /// True when a new chunk should be requested (the executed part is used up).
    pub fn needs_refill(&self) -> bool {
        self.actions.is_empty() || self.executed_since_refill >= self.n_execute
    }

    pub fn clear(&mut self) {
        self.actions.clear();
        self.executed_since_refill = 0;
        self.last_executed = None;
    }

    pub fn len(&self) -> usize {
        self.actions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn on_time_chunk_executes_n_actions_in_order() {
        let mut q = ChunkQueue::new(8);
        q.install((0..16).collect(), 10, 10);
        let got: Vec<_> = (10..18).map(|t| q.pop(t).unwrap()).collect();
        assert_eq!(got, (0..8).collect::<Vec<_>>());
        assert!(q.needs_refill());
        assert_eq!(q.pop(18), None);
    }

    #[test]
    fn late_chunk_skips_the_past_and_stays_aligned() {
        let mut q = ChunkQueue::new(8);
        q.install(vec![-1], 9, 9);
        assert_eq!(q.pop(9), Some(-1));
        // Inference took 3 ticks: actions 0..3 belong to the past, and ticks 10..13 had none.
        q.install((0..16).collect(), 10, 13);
        assert_eq!(q.skipped_late, 3);
        assert_eq!(q.pop(13), Some(3));
        assert_eq!(q.pop(15), Some(5), "a missed tick skips its action, it does not replay it");
        assert_eq!(q.skipped_late, 4);
        assert_eq!((q.superseded, q.warmup), (0, 0));
    }

    #[test]
    fn the_ticks_before_the_first_action_are_warm_up_not_late() {
        let mut q = ChunkQueue::new(8);
        // The first inference, observed at tick 10, is back at tick 12: ticks 10 and 11 went without an action.
        assert_eq!((q.pop(10), q.pop(11)), (None, None));
        q.install((0..16).collect(), 10, 12);
        assert_eq!(q.pop(12), Some(2));
        assert_eq!((q.warmup, q.skipped_late, q.underruns, q.superseded), (2, 0, 0, 0));
        // Once acting, a tick without an action is an underrun and a late chunk's past actions are late.
        for t in 13..18 {
            assert!(q.pop(t).is_some());
        }
        assert_eq!(q.pop(18), None);
        q.install((0..16).collect(), 17, 19);
        assert_eq!((q.warmup, q.skipped_late, q.underruns, q.superseded), (2, 1, 1, 1));
        // After a hold (clear) the side starts again: warm-up once more.
        q.clear();
        assert_eq!(q.pop(30), None);
        assert_eq!((q.warmup, q.underruns), (3, 1));
    }

    #[test]
    fn replanning_from_the_last_served_tick_supersedes_rather_than_skips() {
        let mut q = ChunkQueue::new(8);
        q.install((0..16).collect(), 0, 0);
        for t in 0..8 {
            assert_eq!(q.pop(t), Some(t as i32));
        }
        // Planned from tick 7's observation (tick 7 was served above), landing before tick 8.
        assert!(q.needs_refill());
        q.install((100..116).collect(), 7, 8);
        assert_eq!(q.pop(8), Some(101), "no tick goes without an action");
        assert_eq!((q.superseded, q.skipped_late, q.underruns), (1, 0, 0));
        // Planned from tick 14 but landing at tick 16: tick 15 had no action, so its action is late.
        for t in 9..15 {
            assert!(q.pop(t).is_some());
        }
        assert_eq!(q.pop(15), None);
        q.install((200..216).collect(), 14, 16);
        assert_eq!((q.superseded, q.skipped_late, q.underruns), (2, 1, 1));
        assert_eq!(q.pop(16), Some(202));
    }
}
