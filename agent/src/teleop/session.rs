//! A teleop input wired into an agent loop: quit and estop are handled here, the side's events go on to the
//! side's mapping.

use std::time::Instant;

use falcon_common::cli::Shutdown;
use falcon_common::msg::EStop;
use falcon_common::transport::{Node, Publisher};
use falcon_common::Role;

use super::input::{TeleopEvent, TeleopInput};

pub struct TeleopSession {
    input: Box<dyn TeleopInput>,
    started: Instant,
    estop: Publisher<EStop>,
    role: Role,
    estop_engaged: bool,
}

impl TeleopSession {
    pub fn new(node: &Node, input: Box<dyn TeleopInput>) -> anyhow::Result<Self> {
        tracing::info!(role = %node.role(), input = %input.describe(), "side under teleoperation");
        let estop = node.publisher::<EStop>(node.keys().estop())?;
        Ok(Self { input, started: Instant::now(), estop, role: node.role(), estop_engaged: false })
    }

    /// Whether this operator's last estop event engaged it.
    pub fn estop_engaged(&self) -> bool {
        self.estop_engaged
    }

    pub fn describe(&self) -> String {
        self.input.describe()
    }

    /// Polls the input: `quit` requests shutdown, estop events are published; the side's own events (keys,
    /// axes, channels) are returned for its mapping.
    pub fn poll(&mut self, now_ns: u64, shutdown: &Shutdown) -> anyhow::Result<Vec<TeleopEvent>> {
        let mut side_events = Vec::new();
        for event in self.input.poll(self.started.elapsed()) {
            match event {
                TeleopEvent::Quit => shutdown.request(),
                TeleopEvent::EStop(engaged) => {
                    let reason = if engaged { "operator engaged estop" } else { "operator released estop" };
                    let msg =
                        EStop { stamp_ns: now_ns, engaged, source: self.role.name().into(), reason: reason.into() };
                    self.estop.put(&msg)?;
                    self.estop_engaged = engaged;
                }
                other => side_events.push(other),
            }
        }
        Ok(side_events)
    }
}
