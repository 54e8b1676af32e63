//! A program's Zenoh node: typed publishers and subscribers over the codec, drop counters, a liveliness token
//! and an introspection queryable that reports every key the program declared.
//!
//! All declarations go through [`Node`], so the introspection report is the complete list of what a program
//! reads and writes: the isolation test relies on that.

use std::collections::BTreeMap;
use std::marker::PhantomData;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use anyhow::Context;
use serde::Serialize;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Wait;

use crate::clock::Clock;
use crate::codec::{self, DropReason, WireMessage};
use crate::config::{CameraSource, CameraSourceKind, FalconConfig, ZenohConfig, ZenohMode};
use crate::keys::{Keys, Role};
use crate::msg::{Camera, CameraFrame};

/// Per-key receive counters.
#[derive(Debug, Default)]
pub struct KeyCounters {
    pub received: AtomicU64,
    pub oversized: AtomicU64,
    pub malformed: AtomicU64,
    pub version: AtomicU64,
    pub invalid: AtomicU64,
}

impl KeyCounters {
    fn count_drop(&self, reason: DropReason) -> u64 {
        let counter = match reason {
            DropReason::Oversized => &self.oversized,
            DropReason::Malformed => &self.malformed,
            DropReason::Version => &self.version,
            DropReason::Invalid => &self.invalid,
        };
        counter.fetch_add(1, Ordering::Relaxed) + 1
    }

    pub fn dropped(&self) -> u64 {
        [&self.oversized, &self.malformed, &self.version, &self.invalid].iter().map(|c| c.load(Ordering::Relaxed)).sum()
    }
}

/// What a node reports about itself on its introspection key.
#[derive(Debug, Clone, Serialize, serde::Deserialize, PartialEq)]
pub struct Introspection {
    pub role: String,
    pub zid: String,
    pub subscriptions: Vec<String>,
    pub publications: Vec<String>,
    /// key -> [received, oversized, malformed, version, invalid]
    pub counters: BTreeMap<String, [u64; 5]>,
    /// Program-specific status (safety state, policy, ...).
    pub status: serde_json::Value,
}

#[derive(Debug, Default)]
struct Registry {
    subscriptions: Mutex<Vec<String>>,
    publications: Mutex<Vec<String>>,
    counters: Mutex<BTreeMap<String, Arc<KeyCounters>>>,
    status: Mutex<serde_json::Value>,
}

impl Registry {
    fn counters_for(&self, key: &str) -> Arc<KeyCounters> {
        self.counters.lock().unwrap().entry(key.to_string()).or_default().clone()
    }
}

/// One program's connection to the system.
pub struct Node {
    session: zenoh::Session,
    keys: Keys,
    role: Role,
    clock: Clock,
    registry: Arc<Registry>,
    // Options so that `drop` can undeclare them before it closes the session.
    alive: Option<zenoh::liveliness::LivelinessToken>,
    introspect: Option<zenoh::query::Queryable<()>>,
}

/// In `zenoh.config_file`, stands for the name of the program's [`Role`] (`agent-arm`, `sim`, ...): one FALCON
/// config then gives every program on a host its own Zenoh identity file (credentials or certificate).
pub const ROLE_PLACEHOLDER: &str = "{role}";

/// The json5 file `role` reads: `zenoh.config_file` with [`ROLE_PLACEHOLDER`] replaced by the role's name.
pub fn config_file_for(z: &ZenohConfig, role: Role) -> Option<std::path::PathBuf> {
    let path = z.config_file.as_ref()?;
    Some(path.to_string_lossy().replace(ROLE_PLACEHOLDER, role.name()).into())
}

/// Builds the Zenoh session config from our config section (a json5 file first, explicit fields on top).
/// A config file that names [`ROLE_PLACEHOLDER`] needs the role: see [`zenoh_config_for`].
pub fn zenoh_config(z: &ZenohConfig) -> anyhow::Result<zenoh::Config> {
    if let Some(path) = &z.config_file {
        anyhow::ensure!(
            !path.to_string_lossy().contains(ROLE_PLACEHOLDER),
            "zenoh.config_file {}: names {ROLE_PLACEHOLDER}, which only a program's own role resolves",
            path.display()
        );
    }
    build_zenoh_config(z, z.config_file.as_deref())
}

/// [`zenoh_config`] for the program `role`, which reads the file [`config_file_for`] names.
pub fn zenoh_config_for(z: &ZenohConfig, role: Role) -> anyhow::Result<zenoh::Config> {
    build_zenoh_config(z, config_file_for(z, role).as_deref())
}

fn build_zenoh_config(z: &ZenohConfig, file: Option<&std::path::Path>) -> anyhow::Result<zenoh::Config> {
    let mut c = match file {
        Some(path) => {
            zenoh::Config::from_file(path).map_err(|e| anyhow::anyhow!("zenoh.config_file {}: {e}", path.display()))?
        }
        None => zenoh::Config::default(),
    };
    let mode = match z.mode {
        ZenohMode::Peer => "peer",
        ZenohMode::Client => "client",
        ZenohMode::Router => "router",
    };
    let set = |c: &mut zenoh::Config, key: &str, value: String| {
        c.insert_json5(key, &value).map_err(|e| anyhow::anyhow!("zenoh setting {key} = {value}: {e}"))
    };
    set(&mut c, "mode", format!("{mode:?}"))?;
    if !z.listen.is_empty() {
        set(&mut c, "listen/endpoints", serde_json::to_string(&z.listen)?)?;
    }
    if !z.connect.is_empty() {
        set(&mut c, "connect/endpoints", serde_json::to_string(&z.connect)?)?;
    }
    set(&mut c, "scouting/multicast/enabled", z.multicast_scouting.to_string())?;
    Ok(c)
}

impl Node {
    pub fn open(config: &FalconConfig, role: Role, clock: Clock) -> anyhow::Result<Node> {
        let keys = Keys::new(&config.robot)?;
        let session = zenoh::open(zenoh_config_for(&config.zenoh, role)?)
            .wait()
            .map_err(|e| anyhow::anyhow!("opening the Zenoh session: {e}"))?;
        let registry = Arc::new(Registry::default());
        let alive = session
            .liveliness()
            .declare_token(keys.alive(role))
            .wait()
            .map_err(|e| anyhow::anyhow!("declaring liveliness token: {e}"))?;
        let introspect = {
            let registry = registry.clone();
            let zid = session.zid().to_string();
            let own_key = keys.introspect(role);
            session
                .declare_queryable(keys.introspect(role))
                .callback(move |query| {
                    let report = introspection(&registry, role, &zid);
                    let bytes = serde_json::to_vec(&report).unwrap_or_default();
                    if let Err(e) = query.reply(own_key.clone(), bytes).wait() {
                        tracing::debug!("introspection reply failed: {e}");
                    }
                })
                .wait()
                .map_err(|e| anyhow::anyhow!("declaring introspection queryable: {e}"))?
        };
        tracing::info!(role = %role, zid = %session.zid(), robot = %config.robot, "node up");
        Ok(Node { session, keys, role, clock, registry, alive: Some(alive), introspect: Some(introspect) })
    }

    pub fn keys(&self) -> &Keys {
        &self.keys
    }

    pub fn role(&self) -> Role {
        self.role
    }

    pub fn clock(&self) -> &Clock {
        &self.clock
    }

    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// Replaces the program-specific part of the introspection report.
    pub fn set_status(&self, status: serde_json::Value) {
        *self.registry.status.lock().unwrap() = status;
    }

    pub fn report(&self) -> Introspection {
        introspection(&self.registry, self.role, &self.session.zid().to_string())
    }

    /// Total messages dropped by the decoder on every key of this node.
    pub fn dropped(&self) -> u64 {
        self.registry.counters.lock().unwrap().values().map(|c| c.dropped()).sum()
    }

    pub fn publisher<T: WireMessage>(&self, key: String) -> anyhow::Result<Publisher<T>> {
        let large = T::MAX_BYTES > 64 << 10;
        let priority = match T::KIND {
            codec::MessageKind::EStop => Priority::RealTime,
            codec::MessageKind::Latent | codec::MessageKind::BaseCommand | codec::MessageKind::ArmTarget => {
                Priority::InteractiveHigh
            }
            _ => Priority::Data,
        };
        // Streams (states, cameras, commands) are superseded by their next message: a stale one is better
        // dropped than queued. Episode control is rare and every message counts (the last result of a run). On a
        // simulated clock nothing is shed: time waits for the slowest program anyway, and a frame or state
        // dropped by a loaded host would make a lockstep run differ from its in-process replay.
        let congestion = match T::KIND {
            codec::MessageKind::Episode => CongestionControl::Block,
            _ if self.clock().is_simulated() => CongestionControl::Block,
            _ => CongestionControl::Drop,
        };
        let inner = self
            .session
            .declare_publisher(key.clone())
            .congestion_control(congestion)
            .priority(priority)
            // Small control messages skip batching: latency matters more than throughput for them.
            .express(!large)
            .wait()
            .map_err(|e| anyhow::anyhow!("declaring publisher on {key}: {e}"))?;
        self.registry.publications.lock().unwrap().push(key.clone());
        Ok(Publisher { inner, key, _ty: PhantomData })
    }

    /// Subscribes with a callback that only ever sees decoded, validated messages. Everything else is
    /// counted per key and reason, and logged on the first occurrence and every 1000th after.
    pub fn subscribe<T, F>(&self, key: String, on_message: F) -> anyhow::Result<Subscription>
    where
        T: WireMessage,
        F: Fn(T) + Send + Sync + 'static,
    {
        self.subscribe_decoded(key, codec::decode::<T>, on_message)
    }

    /// Like [`subscribe`](Self::subscribe) with another decoder, for payloads from outside FALCON (ROS 2
    /// images): the same per-key drop counters and logging.
    pub fn subscribe_decoded<T, D, F>(&self, key: String, decode: D, on_message: F) -> anyhow::Result<Subscription>
    where
        D: Fn(&[u8]) -> Result<T, codec::DecodeError> + Send + Sync + 'static,
        F: Fn(T) + Send + Sync + 'static,
    {
        let counters = self.registry.counters_for(&key);
        let label = key.clone();
        let inner = self
            .session
            .declare_subscriber(key.clone())
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                counters.received.fetch_add(1, Ordering::Relaxed);
                match decode(&bytes) {
                    Ok(msg) => on_message(msg),
                    Err(e) => {
                        let n = counters.count_drop(e.drop_reason());
                        if n == 1 || n.is_multiple_of(1000) {
                            tracing::warn!(key = %label, dropped = n, "dropping message: {e}");
                        }
                    }
                }
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("declaring subscriber on {key}: {e}"))?;
        self.registry.subscriptions.lock().unwrap().push(key);
        Ok(Subscription { _inner: inner })
    }

    /// Subscribes with a callback that sees every sample's key and raw bytes, undecoded (tools such as the
    /// recorder that store wire bytes and validate them themselves). Arrivals are counted per key.
    pub fn subscribe_raw<F>(&self, key: String, on_bytes: F) -> anyhow::Result<Subscription>
    where
        F: Fn(&str, &[u8]) + Send + Sync + 'static,
    {
        let counters = self.registry.counters_for(&key);
        let inner = self
            .session
            .declare_subscriber(key.clone())
            .callback(move |sample| {
                counters.received.fetch_add(1, Ordering::Relaxed);
                on_bytes(sample.key_expr().as_str(), &sample.payload().to_bytes());
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("declaring subscriber on {key}: {e}"))?;
        self.registry.subscriptions.lock().unwrap().push(key);
        Ok(Subscription { _inner: inner })
    }

    /// Subscribes into a [`Latest`] slot that keeps the newest message and its local receipt time.
    pub fn subscribe_latest<T: WireMessage + Clone>(&self, key: String) -> anyhow::Result<(Latest<T>, Subscription)> {
        let slot = Latest::new();
        let writer = slot.clone();
        let clock = self.clock.clone();
        let sub = self.subscribe(key, move |msg: T| writer.put(msg, clock.now_ns()))?;
        Ok((slot, sub))
    }

    /// Subscribes one camera where the config says its frames come from: the native key, or a ROS 2 Image
    /// topic bridged onto Zenoh (converted to RGB8, numbered in arrival order since ROS 2 headers carry no seq).
    pub fn subscribe_camera(
        &self,
        camera: Camera,
        source: &CameraSource,
    ) -> anyhow::Result<(Latest<CameraFrame>, Subscription)> {
        let key = source.zenoh_key(&self.keys, camera);
        if source.source == CameraSourceKind::Native {
            return self.subscribe_latest::<CameraFrame>(key);
        }
        tracing::info!(camera = camera.name(), key = %key, "camera from a ROS 2 sensor_msgs/Image topic");
        let slot = Latest::new();
        let writer = slot.clone();
        let clock = self.clock.clone();
        let seq = AtomicU64::new(0);
        let decode = move |bytes: &[u8]| crate::msg::decode_ros_image(bytes, camera).map_err(codec::DecodeError::from);
        let sub = self.subscribe_decoded(key, decode, move |mut frame: CameraFrame| {
            frame.seq = seq.fetch_add(1, Ordering::Relaxed) + 1;
            writer.put(frame, clock.now_ns());
        })?;
        Ok((slot, sub))
    }

    /// Watches another program's liveliness token: the returned flag is true while `role` holds it (its
    /// process runs and reaches the router), and turns false when the token goes (exit, crash, lost link).
    pub fn watch_liveliness(&self, role: Role) -> anyhow::Result<(Alive, Subscription)> {
        let alive = Alive::default();
        let flag = alive.0.clone();
        let key = self.keys.alive(role);
        let inner = self
            .session
            .liveliness()
            .declare_subscriber(key.clone())
            .history(true)
            .callback(move |sample| {
                let up = sample.kind() == zenoh::sample::SampleKind::Put;
                flag.store(up, Ordering::Relaxed);
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("watching liveliness of {key}: {e}"))?;
        // Not listed with the data subscriptions: a liveliness key carries no messages.
        Ok((alive, Subscription { _inner: inner }))
    }

    /// Queries every program's introspection report on this robot (used by tests and status tools).
    pub fn query_introspection(&self, timeout: std::time::Duration) -> anyhow::Result<Vec<Introspection>> {
        let replies = self
            .session
            .get(self.keys.introspect_any())
            // Every program replies on its own key; keep all replies (no consolidation).
            .consolidation(zenoh::query::ConsolidationMode::None)
            .timeout(timeout)
            .wait()
            .map_err(|e| anyhow::anyhow!("introspection query: {e}"))?;
        let mut out = Vec::new();
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result() {
                let report: Introspection = serde_json::from_slice(&sample.payload().to_bytes())
                    .context("introspection reply is not valid JSON")?;
                out.push(report);
            }
        }
        Ok(out)
    }
}

/// Every program's exit path: a process that ends right after its last `put` (the simulator's final episode
/// result) must not take that message with it. Closing the session drains its transmit queues onto the link
/// before it says goodbye to the router, so the router has the message before the process is gone. Done
/// here rather than left to the session's own drop so that it happens even if a clone of the session lives on.
impl Drop for Node {
    fn drop(&mut self) {
        // Leaving on purpose: others see the token go now rather than at the lease's end.
        if let Some(token) = self.alive.take() {
            if let Err(e) = token.undeclare().wait() {
                tracing::debug!("undeclaring the liveliness token: {e}");
            }
        }
        drop(self.introspect.take());
        // Bounded by Zenoh's close timeout (10 s), and each queued batch by the link's keep-alive period.
        if let Err(e) = self.session.close().wait() {
            tracing::warn!(role = %self.role, "closing the Zenoh session: {e}");
        }
    }
}

fn introspection(registry: &Registry, role: Role, zid: &str) -> Introspection {
    let counters = registry
        .counters
        .lock()
        .unwrap()
        .iter()
        .map(|(k, c)| {
            let get = |a: &AtomicU64| a.load(Ordering::Relaxed);
            (k.clone(), [get(&c.received), get(&c.oversized), get(&c.malformed), get(&c.version), get(&c.invalid)])
        })
        .collect();
    Introspection {
        role: role.name().to_string(),
        zid: zid.to_string(),
        subscriptions: registry.subscriptions.lock().unwrap().clone(),
        publications: registry.publications.lock().unwrap().clone(),
        counters,
        status: registry.status.lock().unwrap().clone(),
    }
}

/// A typed publisher: encodes (and so validates) every message it sends.
pub struct Publisher<T> {
    inner: zenoh::pubsub::Publisher<'static>,
    key: String,
    _ty: PhantomData<fn(T)>,
}

impl<T> Publisher<T> {
    /// Whether a full transmission queue drops this stream's messages (a wall-clock stream) rather than
    /// waiting (episode control, and everything on a simulated clock).
    pub fn drops_when_congested(&self) -> bool {
        self.inner.congestion_control() == CongestionControl::Drop
    }
}

impl<T: WireMessage> Publisher<T> {
    pub fn put(&self, msg: &T) -> anyhow::Result<()> {
        let bytes = codec::encode(msg).with_context(|| format!("encoding for {}", self.key))?;
        self.inner.put(bytes).wait().map_err(|e| anyhow::anyhow!("publishing on {}: {e}", self.key))
    }

    pub fn key(&self) -> &str {
        &self.key
    }
}

/// Keeps a subscription declared; dropping it undeclares.
pub struct Subscription {
    _inner: zenoh::pubsub::Subscriber<()>,
}

/// Whether a watched program holds its liveliness token ([`Node::watch_liveliness`]).
#[derive(Debug, Clone, Default)]
pub struct Alive(Arc<std::sync::atomic::AtomicBool>);

impl Alive {
    pub fn get(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
}

/// The newest message on a key and when it arrived (local clock), shared between a callback and a loop.
#[derive(Debug)]
pub struct Latest<T> {
    inner: Arc<Mutex<Option<(T, u64)>>>,
    updates: Arc<AtomicU64>,
}

impl<T> Clone for Latest<T> {
    fn clone(&self) -> Self {
        Self { inner: self.inner.clone(), updates: self.updates.clone() }
    }
}

impl<T: Clone> Latest<T> {
    pub fn new() -> Self {
        Self { inner: Arc::new(Mutex::new(None)), updates: Arc::new(AtomicU64::new(0)) }
    }

    pub fn put(&self, msg: T, received_ns: u64) {
        *self.inner.lock().unwrap() = Some((msg, received_ns));
        self.updates.fetch_add(1, Ordering::Relaxed);
    }

    /// Forgets the message held (what arrives next is newer than this call); the update count stays.
    pub fn clear(&self) {
        *self.inner.lock().unwrap() = None;
    }

    /// The newest message and its receipt time.
    pub fn get(&self) -> Option<(T, u64)> {
        self.inner.lock().unwrap().clone()
    }

    pub fn received_ns(&self) -> Option<u64> {
        self.inner.lock().unwrap().as_ref().map(|(_, t)| *t)
    }

    /// How many messages have arrived so far.
    pub fn updates(&self) -> u64 {
        self.updates.load(Ordering::Relaxed)
    }
}

impl<T: Clone> Default for Latest<T> {
    fn default() -> Self {
        Self::new()
    }
}
