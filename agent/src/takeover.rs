//! Take-over and hand-back of a policy-driven side by an operator (DESIGN.md, "Mixed autonomy and take-over").
//!
//! The operator's program (`falcon teleop --side ...`) sends [`OperatorInput`] at its loop rate. The side is the
//! operator's while the operator has engaged, holds its liveliness token and has been heard within
//! `safety.operator_timeout_ms`; the policy keeps computing meanwhile, so hand-back is immediate. When any of
//! the three stops holding, the side holds its pose for `safety.handback_hold_ms` and then its policy drives
//! again from there.

use std::sync::{Arc, Mutex};

use falcon_common::config::SafetyConfig;
use falcon_common::msg::{ControlHolder, OperatorEvent, OperatorInput};
use falcon_common::transport::{Alive, Node, Subscription};
use falcon_common::Role;

use crate::perception::Received;

/// The most operator messages kept between two driver ticks (a flood beyond it is dropped, oldest first).
const MAX_QUEUED: usize = 256;

/// A side's line to its operator: every [`OperatorInput`] received since the last tick, in order, and
/// whether the operator's program holds its liveliness token.
pub struct OperatorLink {
    queue: Arc<Mutex<Vec<Received<OperatorInput>>>>,
    alive: Alive,
    _subscriptions: Vec<Subscription>,
}

impl OperatorLink {
    pub fn subscribe(node: &Node, key: String, operator: Role) -> anyhow::Result<Self> {
        let queue: Arc<Mutex<Vec<Received<OperatorInput>>>> = Arc::default();
        let writer = Arc::clone(&queue);
        let clock = node.clock().clone();
        let inputs = node.subscribe::<OperatorInput, _>(key, move |msg| {
            let mut q = writer.lock().expect("operator queue");
            if q.len() >= MAX_QUEUED {
                q.remove(0);
            }
            q.push(Received { value: msg, received_ns: clock.now_ns() });
        })?;
        let (alive, watch) = node.watch_liveliness(operator)?;
        Ok(Self { queue, alive, _subscriptions: vec![inputs, watch] })
    }

    /// The messages since the last call, oldest first.
    pub fn take(&self) -> Vec<Received<OperatorInput>> {
        std::mem::take(&mut *self.queue.lock().expect("operator queue"))
    }

    pub fn alive(&self) -> bool {
        self.alive.get()
    }
}

/// One change of hands, for the log, `falcon status` and the episode stream.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Switch {
    pub to: ControlHolder,
    pub reason: &'static str,
}

/// Decides, tick by tick, whether the policy or the operator drives a side.
#[derive(Debug, Clone)]
pub struct Arbiter {
    holder: ControlHolder,
    engaged: bool,
    /// The operator run and message last taken.
    last: Option<(u64, u64)>,
    last_heard_ns: Option<u64>,
    handback_until_ns: u64,
    timeout_ns: u64,
    hold_ns: u64,
    switches: u64,
}

impl Arbiter {
    pub fn new(safety: &SafetyConfig) -> Self {
        Self {
            holder: ControlHolder::Policy,
            engaged: false,
            last: None,
            last_heard_ns: None,
            handback_until_ns: 0,
            timeout_ns: safety.operator_timeout_ms * 1_000_000,
            hold_ns: safety.handback_hold_ms * 1_000_000,
            switches: 0,
        }
    }

    pub fn holder(&self) -> ControlHolder {
        self.holder
    }

    /// Switches since the program started.
    pub fn switches(&self) -> u64 {
        self.switches
    }

    /// Takes the operator's messages received since the last tick (in arrival order) and whether its
    /// liveliness token is held. Returns the switch this tick made, if any, and the events the operator's
    /// mapping applies this tick (only while the operator holds the side).
    pub fn update(
        &mut self,
        now_ns: u64,
        operator_alive: bool,
        inputs: Vec<Received<OperatorInput>>,
    ) -> (Option<Switch>, Vec<OperatorEvent>) {
        let mut events = Vec::new();
        for input in inputs {
            // A repeated or older message of the same operator run changes nothing.
            let (session, seq) = (input.value.session, input.value.seq);
            if self.last.is_some_and(|(s, n)| s == session && seq <= n) {
                continue;
            }
            self.last = Some((session, seq));
            self.last_heard_ns = Some(input.received_ns);
            self.engaged = input.value.engaged;
            if self.engaged {
                events.extend(input.value.events);
            }
        }
        let heard = self.last_heard_ns.is_some_and(|t| now_ns.saturating_sub(t) <= self.timeout_ns);
        let holds = self.engaged && operator_alive && heard;
        let switch = match self.holder {
            ControlHolder::Policy | ControlHolder::HandingBack if holds => {
                Some(Switch { to: ControlHolder::Operator, reason: "operator took over" })
            }
            ControlHolder::Operator if !holds => {
                self.handback_until_ns = now_ns + self.hold_ns;
                let reason = if !operator_alive {
                    "operator lost (its liveliness token is gone)"
                } else if !heard {
                    "operator silent past safety.operator_timeout_ms"
                } else {
                    "operator released"
                };
                Some(Switch { to: ControlHolder::HandingBack, reason })
            }
            ControlHolder::HandingBack if now_ns >= self.handback_until_ns => {
                Some(Switch { to: ControlHolder::Policy, reason: "hold over: the policy drives again" })
            }
            _ => None,
        };
        if let Some(s) = &switch {
            self.holder = s.to;
            self.switches += 1;
            // A silent operator loses its engagement: it must engage again to take the side back.
            if s.to == ControlHolder::HandingBack {
                self.engaged = false;
            }
        }
        if self.holder != ControlHolder::Operator {
            events.clear();
        }
        (switch, events)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn input(seq: u64, engaged: bool, at_ms: u64, events: Vec<OperatorEvent>) -> Received<OperatorInput> {
        let value = OperatorInput { session: 1, seq, stamp_ns: at_ms * MS, engaged, events };
        Received { value, received_ns: at_ms * MS }
    }

    fn arbiter() -> Arbiter {
        Arbiter::new(&SafetyConfig { operator_timeout_ms: 500, handback_hold_ms: 300, ..SafetyConfig::default() })
    }

    #[test]
    fn engage_takes_over_and_release_hands_back_after_the_hold() {
        let mut a = arbiter();
        let (s, ev) = a.update(0, true, vec![input(1, false, 0, vec![OperatorEvent::Key('w')])]);
        assert_eq!((s, ev.len(), a.holder()), (None, 0, ControlHolder::Policy), "watching only");
        let (s, ev) = a.update(20 * MS, true, vec![input(2, true, 20, vec![OperatorEvent::Key('w')])]);
        assert_eq!(s.unwrap().to, ControlHolder::Operator);
        assert_eq!(ev, vec![OperatorEvent::Key('w')]);
        let (s, _) = a.update(40 * MS, true, vec![input(3, false, 40, vec![])]);
        assert_eq!(s.unwrap(), Switch { to: ControlHolder::HandingBack, reason: "operator released" });
        let (s, _) = a.update(339 * MS, true, vec![input(4, false, 339, vec![])]);
        assert!(s.is_none(), "still holding");
        let (s, _) = a.update(340 * MS, true, vec![]);
        assert_eq!(s.unwrap().to, ControlHolder::Policy);
        assert_eq!(a.switches(), 3);
    }

    #[test]
    fn a_lost_or_silent_operator_loses_the_side() {
        let mut a = arbiter();
        a.update(0, true, vec![input(1, true, 0, vec![])]);
        assert_eq!(a.holder(), ControlHolder::Operator);
        let (s, _) = a.update(10 * MS, false, vec![]);
        assert_eq!(s.unwrap().reason, "operator lost (its liveliness token is gone)");

        let mut a = arbiter();
        a.update(0, true, vec![input(1, true, 0, vec![])]);
        assert!(a.update(500 * MS, true, vec![]).0.is_none(), "timeout is inclusive");
        let (s, _) = a.update(501 * MS, true, vec![]);
        assert_eq!(s.unwrap().reason, "operator silent past safety.operator_timeout_ms");
        // Heard again but not re-engaged: the policy gets the side back after the hold.
        a.update(600 * MS, true, vec![input(2, false, 600, vec![])]);
        assert_eq!(a.update(900 * MS, true, vec![]).0.unwrap().to, ControlHolder::Policy);
    }

    #[test]
    fn repeated_messages_change_nothing_and_events_go_only_to_a_holding_operator() {
        let mut a = arbiter();
        a.update(0, true, vec![input(5, true, 0, vec![OperatorEvent::Key('a')])]);
        let (_, ev) = a.update(10 * MS, true, vec![input(5, false, 10, vec![OperatorEvent::Key('b')])]);
        assert!(ev.is_empty());
        assert_eq!(a.holder(), ControlHolder::Operator, "a replayed seq does not release");
        let (_, ev) = a.update(20 * MS, true, vec![input(6, true, 20, vec![OperatorEvent::Key('c')])]);
        assert_eq!(ev, vec![OperatorEvent::Key('c')]);
        // A restarted operator numbers from 1 again: its first message counts at once.
        let mut restarted = input(1, true, 30, vec![OperatorEvent::Key('d')]);
        restarted.value.session = 2;
        assert_eq!(a.update(30 * MS, true, vec![restarted]).1, vec![OperatorEvent::Key('d')]);
    }
}
