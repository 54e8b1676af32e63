//! A user-space TCP relay the test controls: it accepts connections on one side (optionally inside a network
//! namespace), opens a matching connection on the other side (optionally inside another namespace) and copies
//! bytes both ways through an impairment: an added one-way delay, segment loss, or a cut.
//!
//! What "loss" means here. Zenoh runs over TCP, and TCP never loses bytes: a lost segment reaches the
//! application late, after the sender's retransmission timeout, and everything sent after it waits behind it
//! (head-of-line blocking). Dropping bytes in the relay would instead corrupt the stream, which a real lossy
//! link never does to a TCP connection. So the relay cuts each direction's bytes into MSS-sized segments and
//! gives every segment, independently, probability `loss` of being lost; a lost segment is released
//! `retransmit_timeout` later (and if the retransmission is lost too, the timeout doubles, as in TCP's
//! exponential backoff); order is kept, so later segments queue behind it. That is what 5 % packet loss looks
//! like to a program on TCP: no missing messages, but stalls of hundreds of milliseconds and bursts after them.
//! The default timeout is Linux's minimum RTO (200 ms): at 10 Hz there are too few segments in flight for fast
//! retransmit, so the RTO is what a real link would pay.
//!
//! A cut closes every relayed connection (both sides see a reset/EOF, as when a link drops long enough for TCP
//! or Zenoh's lease to give up) and refuses new ones until [`Relay::restore`].

use std::io::{Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::netns::in_netns;

/// Linux's TCP_RTO_MIN: the least a lost segment can cost.
pub const LINUX_MIN_RTO: Duration = Duration::from_millis(200);
/// Ethernet MSS for IPv4 with timestamps: the size of a segment the loss model drops.
const MSS: usize = 1448;

/// One side of the relay: an address, inside a network namespace or in the test's own.
#[derive(Debug, Clone)]
pub struct Side {
    pub netns: Option<String>,
    pub addr: SocketAddr,
}

impl Side {
    pub fn host(addr: SocketAddr) -> Self {
        Self { netns: None, addr }
    }

    pub fn netns(ns: &str, addr: SocketAddr) -> Self {
        Self { netns: Some(ns.to_string()), addr }
    }

    /// Runs `f` where this side's sockets must be created.
    fn within<T: Send>(&self, f: impl FnOnce() -> std::io::Result<T> + Send) -> std::io::Result<T> {
        match &self.netns {
            Some(ns) => in_netns(ns, f)?,
            None => f(),
        }
    }
}

/// How the relay treats the bytes it forwards, per direction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Impairment {
    /// Added one-way delay.
    pub delay: Duration,
    /// Probability that a segment is lost (and so retransmitted after `retransmit_timeout`).
    pub loss: f64,
    pub retransmit_timeout: Duration,
}

impl Impairment {
    pub const NONE: Impairment = Impairment { delay: Duration::ZERO, loss: 0.0, retransmit_timeout: LINUX_MIN_RTO };

    pub fn delay(delay: Duration) -> Self {
        Self { delay, ..Self::NONE }
    }

    pub fn lossy(loss: f64, delay: Duration) -> Self {
        assert!((0.0..1.0).contains(&loss), "loss probability {loss} outside [0, 1)");
        Self { delay, loss, ..Self::NONE }
    }
}

/// What the relay has done so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RelayStats {
    pub connections: u64,
    pub refused: u64,
    pub segments: u64,
    /// Segments that were "lost" and released after a retransmission timeout.
    pub retransmitted: u64,
    pub bytes: u64,
}

#[derive(Default)]
struct Counters {
    connections: AtomicU64,
    refused: AtomicU64,
    segments: AtomicU64,
    retransmitted: AtomicU64,
    bytes: AtomicU64,
}

struct Shared {
    impairment: Mutex<Impairment>,
    rng: Mutex<StdRng>,
    cut: AtomicBool,
    stop: AtomicBool,
    /// Both sockets of every live connection, to close them on a cut or on drop.
    open: Mutex<Vec<TcpStream>>,
    threads: Mutex<Vec<JoinHandle<()>>>,
    counters: Counters,
}

impl Shared {
    fn close_all(&self) {
        for s in self.open.lock().unwrap().drain(..) {
            let _ = s.shutdown(Shutdown::Both);
        }
    }

    /// When a segment arriving now may leave: after the delay, plus a retransmission timeout per loss.
    fn release_time(&self, now: Instant) -> Instant {
        let imp = *self.impairment.lock().unwrap();
        let mut at = now + imp.delay;
        let mut rto = imp.retransmit_timeout;
        let mut rng = self.rng.lock().unwrap();
        while imp.loss > 0.0 && rng.random::<f64>() < imp.loss {
            at += rto;
            rto *= 2;
            self.counters.retransmitted.fetch_add(1, Ordering::Relaxed);
        }
        at
    }
}

/// A running relay; stops and closes every connection when dropped.
pub struct Relay {
    listen_addr: SocketAddr,
    shared: Arc<Shared>,
    acceptor: Option<JoinHandle<()>>,
}

impl Relay {
    /// Listens on `listen` and relays every accepted connection to `upstream`.
    pub fn start(listen: Side, upstream: Side, impairment: Impairment, seed: u64) -> std::io::Result<Relay> {
        let listener = listen.within(|| {
            let l = TcpListener::bind(listen.addr)?;
            l.set_nonblocking(true)?;
            Ok(l)
        })?;
        let listen_addr = listener.local_addr()?;
        let shared = Arc::new(Shared {
            impairment: Mutex::new(impairment),
            rng: Mutex::new(StdRng::seed_from_u64(seed)),
            cut: AtomicBool::new(false),
            stop: AtomicBool::new(false),
            open: Mutex::default(),
            threads: Mutex::default(),
            counters: Counters::default(),
        });
        let s = shared.clone();
        let acceptor = std::thread::Builder::new()
            .name("relay-accept".into())
            .spawn(move || accept_loop(listener, upstream, s))?;
        Ok(Relay { listen_addr, shared, acceptor: Some(acceptor) })
    }

    /// The address clients connect to (useful when `listen` asked for port 0).
    pub fn addr(&self) -> SocketAddr {
        self.listen_addr
    }

    /// Changes the impairment for every segment from now on.
    pub fn set(&self, impairment: Impairment) {
        *self.shared.impairment.lock().unwrap() = impairment;
    }

    /// Closes every relayed connection and refuses new ones.
    pub fn cut(&self) {
        self.shared.cut.store(true, Ordering::SeqCst);
        self.shared.close_all();
    }

    /// Accepts connections again after a [`cut`](Self::cut).
    pub fn restore(&self) {
        self.shared.cut.store(false, Ordering::SeqCst);
    }

    pub fn stats(&self) -> RelayStats {
        let c = &self.shared.counters;
        let get = |a: &AtomicU64| a.load(Ordering::Relaxed);
        RelayStats {
            connections: get(&c.connections),
            refused: get(&c.refused),
            segments: get(&c.segments),
            retransmitted: get(&c.retransmitted),
            bytes: get(&c.bytes),
        }
    }
}

impl Drop for Relay {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        if let Some(a) = self.acceptor.take() {
            let _ = a.join();
        }
        self.shared.close_all();
        let threads: Vec<_> = self.shared.threads.lock().unwrap().drain(..).collect();
        for t in threads {
            let _ = t.join();
        }
    }
}

fn accept_loop(listener: TcpListener, upstream: Side, shared: Arc<Shared>) {
    while !shared.stop.load(Ordering::SeqCst) {
        let downstream = match listener.accept() {
            Ok((s, _)) => s,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(5));
                continue;
            }
            Err(_) => {
                std::thread::sleep(Duration::from_millis(5));
                continue;
            }
        };
        if shared.cut.load(Ordering::SeqCst) {
            shared.counters.refused.fetch_add(1, Ordering::Relaxed);
            let _ = downstream.shutdown(Shutdown::Both);
            continue;
        }
        let up = upstream.within(|| TcpStream::connect_timeout(&upstream.addr, Duration::from_secs(2)));
        let Ok(up) = up else {
            // The far side is unreachable: the client sees its connection close, as it would on a real link.
            shared.counters.refused.fetch_add(1, Ordering::Relaxed);
            let _ = downstream.shutdown(Shutdown::Both);
            continue;
        };
        if let Err(e) = relay_connection(downstream, up, &shared) {
            eprintln!("relay: cannot relay a connection: {e}");
        }
    }
}

fn relay_connection(down: TcpStream, up: TcpStream, shared: &Arc<Shared>) -> std::io::Result<()> {
    down.set_nonblocking(false)?;
    for s in [&down, &up] {
        s.set_nodelay(true)?;
    }
    shared.counters.connections.fetch_add(1, Ordering::Relaxed);
    {
        let mut open = shared.open.lock().unwrap();
        open.push(down.try_clone()?);
        open.push(up.try_clone()?);
    }
    let mut threads = shared.threads.lock().unwrap();
    for (from, to) in [(down.try_clone()?, up.try_clone()?), (up, down)] {
        let (tx, rx) = mpsc::channel::<(Instant, Vec<u8>)>();
        let s = shared.clone();
        threads.push(std::thread::spawn(move || read_segments(from, tx, &s)));
        threads.push(std::thread::spawn(move || write_segments(to, rx)));
    }
    Ok(())
}

/// Reads one direction, cuts it into segments and schedules each one's release (in order).
fn read_segments(mut from: TcpStream, tx: mpsc::Sender<(Instant, Vec<u8>)>, shared: &Shared) {
    let mut buf = vec![0u8; 64 << 10];
    let mut last = Instant::now();
    loop {
        let n = match from.read(&mut buf) {
            Ok(0) | Err(_) => break,
            Ok(n) => n,
        };
        let now = Instant::now();
        shared.counters.bytes.fetch_add(n as u64, Ordering::Relaxed);
        for segment in buf[..n].chunks(MSS) {
            shared.counters.segments.fetch_add(1, Ordering::Relaxed);
            // In-order delivery: nothing overtakes a segment waiting for its retransmission.
            last = shared.release_time(now).max(last);
            if tx.send((last, segment.to_vec())).is_err() {
                return;
            }
        }
    }
    // End of stream: dropping `tx` lets the writer drain what is queued, then pass the close on.
}

/// Writes one direction's segments when each is due.
fn write_segments(mut to: TcpStream, rx: mpsc::Receiver<(Instant, Vec<u8>)>) {
    for (at, bytes) in rx {
        let now = Instant::now();
        if at > now {
            std::thread::sleep(at - now);
        }
        if to.write_all(&bytes).is_err() {
            let _ = to.shutdown(Shutdown::Both);
            return;
        }
    }
    let _ = to.shutdown(Shutdown::Write);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An echo server on 127.0.0.1 and a relay in front of it.
    fn echo_relay(impairment: Impairment) -> (Relay, JoinHandle<()>) {
        let server = TcpListener::bind("127.0.0.1:0").unwrap();
        let server_addr = server.local_addr().unwrap();
        let echo = std::thread::spawn(move || {
            for stream in server.incoming().take(4) {
                let Ok(mut s) = stream else { return };
                std::thread::spawn(move || {
                    let mut r = s.try_clone().unwrap();
                    let _ = std::io::copy(&mut r, &mut s);
                });
            }
        });
        let relay =
            Relay::start(Side::host("127.0.0.1:0".parse().unwrap()), Side::host(server_addr), impairment, 1).unwrap();
        (relay, echo)
    }

    fn round_trip(s: &mut TcpStream, msg: &[u8]) -> Duration {
        let t0 = Instant::now();
        s.write_all(msg).unwrap();
        let mut back = vec![0u8; msg.len()];
        s.read_exact(&mut back).unwrap();
        assert_eq!(back, msg);
        t0.elapsed()
    }

    #[test]
    fn delay_applies_per_direction_and_bytes_arrive_intact() {
        let (relay, _echo) = echo_relay(Impairment::delay(Duration::from_millis(30)));
        let mut s = TcpStream::connect(relay.addr()).unwrap();
        let rtt = round_trip(&mut s, b"hello through the relay");
        // 30 ms each way: at least 60 ms, and not absurdly more.
        assert!(rtt >= Duration::from_millis(60) && rtt < Duration::from_secs(2), "{rtt:?}");
        relay.set(Impairment::NONE);
        let rtt = round_trip(&mut s, &[7u8; 100_000]);
        assert!(rtt < Duration::from_millis(500), "{rtt:?}");
        assert_eq!(relay.stats().connections, 1);
    }

    #[test]
    fn loss_stalls_segments_without_losing_bytes() {
        let (relay, _echo) = echo_relay(Impairment::lossy(0.2, Duration::ZERO));
        let mut s = TcpStream::connect(relay.addr()).unwrap();
        let payload: Vec<u8> = (0..20 * MSS).map(|i| (i % 251) as u8).collect();
        let rtt = round_trip(&mut s, &payload);
        let stats = relay.stats();
        assert!(stats.retransmitted > 0, "{stats:?}");
        // At least one retransmission timeout was paid, and every byte came back in order (checked above).
        assert!(rtt >= LINUX_MIN_RTO, "{rtt:?}");
    }

    #[test]
    fn cut_closes_connections_and_refuses_until_restored() {
        let (relay, _echo) = echo_relay(Impairment::NONE);
        let mut s = TcpStream::connect(relay.addr()).unwrap();
        round_trip(&mut s, b"before");
        relay.cut();
        let mut buf = [0u8; 8];
        s.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
        assert!(matches!(s.read(&mut buf), Ok(0) | Err(_)), "connection survived the cut");
        let mut refused = TcpStream::connect(relay.addr()).unwrap();
        refused.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
        assert!(matches!(refused.read(&mut buf), Ok(0) | Err(_)), "a new connection got through the cut");
        relay.restore();
        let mut s = TcpStream::connect(relay.addr()).unwrap();
        round_trip(&mut s, b"after");
        assert!(relay.stats().refused >= 1);
    }
}
