//! The running system served to Foxglove over its WebSocket protocol (the `foxglove` crate's server): every
//! data key of the robot is one channel, ROS 2 CDR with its `ros2msg` schema, the encoding recordings use, so
//! Foxglove shows the cameras and plots `z_t`, `rho_t`, `p_t` and the commands live. Behind `falcon view`.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use anyhow::Context as _;
use falcon_common::ros2;
use falcon_common::transport::{Node, Subscription};

use crate::writer::ros_topic;

/// Messages forwarded, and refused because they did not decode as their key's kind.
#[derive(Debug, Default)]
pub struct LiveViewCounters {
    pub forwarded: AtomicU64,
    pub dropped_invalid: AtomicU64,
}

/// A running live view; dropping it stops the server.
pub struct LiveView {
    server: Option<foxglove::WebSocketServerHandle>,
    port: u16,
    channels: usize,
    counters: Arc<LiveViewCounters>,
    _subscriptions: Vec<Subscription>,
    /// The server and the channels reach their context only through weak references: it lives here.
    _context: Arc<foxglove::Context>,
}

impl LiveView {
    /// Serves `node`'s robot on `host:port` (port 0: any free port, see [`port`](Self::port)).
    pub fn start(node: &Node, host: &str, port: u16) -> anyhow::Result<Self> {
        let context = foxglove::Context::new();
        let keys = node.keys().clone();
        let counters = Arc::new(LiveViewCounters::default());
        let mut subscriptions = Vec::new();
        for key in keys.data_keys() {
            let kind = keys.kind_of(&key).expect("a data key has a kind");
            let schema = ros2::schema(kind).into_bytes();
            let channel = foxglove::ChannelBuilder::new(ros_topic(&key))
                .context(&context)
                .message_encoding(ros2::MESSAGE_ENCODING)
                .schema(foxglove::Schema::new(ros2::ros_type(kind), ros2::SCHEMA_ENCODING, schema))
                .build_raw()
                .with_context(|| format!("a Foxglove channel for {key}"))?;
            let counters = counters.clone();
            subscriptions.push(node.subscribe_raw(key, move |key, bytes| match ros2::wire_to_cdr(kind, bytes) {
                Ok((cdr, _)) => {
                    // Counted before it is sent, so a client that has it also sees it counted.
                    counters.forwarded.fetch_add(1, Ordering::Relaxed);
                    channel.log(&cdr);
                }
                Err(e) => {
                    let n = counters.dropped_invalid.fetch_add(1, Ordering::Relaxed) + 1;
                    if n == 1 || n % 1000 == 0 {
                        tracing::warn!(key, dropped = n, "live view dropping message: {e}");
                    }
                }
            })?);
        }
        let server = foxglove::WebSocketServer::new()
            .name("FALCON")
            .context(&context)
            .bind(host, port)
            .start_blocking()
            .with_context(|| format!("starting the Foxglove WebSocket server on {host}:{port}"))?;
        let port = server.port();
        let channels = subscriptions.len();
        Ok(Self { server: Some(server), port, channels, counters, _subscriptions: subscriptions, _context: context })
    }

    /// The port the server listens on.
    pub fn port(&self) -> u16 {
        self.port
    }

    /// Channels advertised (one per data key).
    pub fn channels(&self) -> usize {
        self.channels
    }

    pub fn counters(&self) -> &LiveViewCounters {
        &self.counters
    }
}

impl Drop for LiveView {
    fn drop(&mut self) {
        if let Some(server) = self.server.take() {
            server.stop().wait_blocking();
        }
    }
}
