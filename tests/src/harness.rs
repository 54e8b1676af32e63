use std::net::TcpListener;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use falcon_common::config::{FalconConfig, ZenohMode};
use falcon_common::msg::{ArmTarget, BaseCommand, Latent};
use falcon_common::transport::{Introspection, Node, Subscription};
use falcon_common::{Clock, Role};

/// The directory cargo put this workspace's binaries in (the test executable lives in its `deps/`).
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("current exe");
    let deps = exe.parent().expect("deps dir");
    let dir = if deps.ends_with("deps") { deps.parent().unwrap() } else { deps };
    dir.to_path_buf()
}

pub fn binary(name: &str) -> PathBuf {
    let path = bin_dir().join(name);
    assert!(
        path.exists(),
        "{} is missing: run the tests with `cargo test --workspace` (or nextest) so every binary is built",
        path.display()
    );
    path
}

pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// A unique robot namespace per test, so tests sharing a machine never hear each other.
pub fn robot_name(test: &str) -> String {
    format!("{test}-{}", std::process::id())
}

/// A spawned program, killed (SIGKILL) when dropped; its output goes to a log file.
pub struct Proc {
    pub name: String,
    child: Child,
    pub log: PathBuf,
}

impl Proc {
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// Sends SIGTERM and waits for a graceful exit; returns the exit code.
    pub fn terminate(&mut self, timeout: Duration) -> Option<i32> {
        let _ = Command::new("kill").arg("-TERM").arg(self.child.id().to_string()).status();
        let start = Instant::now();
        while start.elapsed() < timeout {
            if let Ok(Some(status)) = self.child.try_wait() {
                return status.code();
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }

    pub fn is_running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    pub fn log_tail(&self) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        lines[lines.len().saturating_sub(30)..].join("\n")
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!("---- {} ({}) ----\n{}", self.name, self.log.display(), self.log_tail());
        }
        self.kill();
    }
}

/// A test's little deployment: a router (hosted by the observer), a robot namespace, and the programs.
pub struct Cluster {
    pub robot: String,
    pub port: u16,
    pub dir: PathBuf,
    pub observer: Observer,
    spawned: u32,
}

impl Cluster {
    pub fn new(test: &str) -> Self {
        let robot = robot_name(test);
        let port = free_port();
        let dir = std::env::temp_dir().join(format!("falcon-tests/{robot}"));
        std::fs::create_dir_all(&dir).unwrap();
        let observer = Observer::router(&robot, port);
        Self { robot, port, dir, observer, spawned: 0 }
    }

    pub fn endpoint(&self) -> String {
        format!("tcp/127.0.0.1:{}", self.port)
    }

    /// Starts `binary` on this robot's namespace, connected to the router, with extra arguments.
    pub fn spawn(&mut self, binary_name: &str, extra: &[&str]) -> Proc {
        self.spawn_program(binary_name, None, extra)
    }

    /// [`Cluster::spawn`] for a program the `falcon` binary runs by name (`falcon <program> ...`), or any
    /// binary with a leading subcommand.
    pub fn spawn_program(&mut self, binary_name: &str, program: Option<&str>, extra: &[&str]) -> Proc {
        self.spawned += 1;
        let label = program.unwrap_or(binary_name);
        let log = self.dir.join(format!("{:02}-{label}.log", self.spawned));
        let out = std::fs::File::create(&log).unwrap();
        let path = binary(binary_name);
        let child = Command::new(path)
            .args(program)
            .args(["--robot", &self.robot, "--connect", &self.endpoint(), "--log", "info,zenoh=warn"])
            .args(extra)
            .env_remove("RUST_LOG")
            .stdin(Stdio::null())
            .stdout(out.try_clone().unwrap())
            .stderr(out)
            .spawn()
            .unwrap_or_else(|e| panic!("spawning {label}: {e}"));
        Proc { name: label.to_string(), child, log }
    }

    pub fn write_file(&self, name: &str, text: &str) -> PathBuf {
        let path = self.dir.join(name);
        std::fs::write(&path, text).unwrap();
        path
    }
}

type Log<T> = Arc<Mutex<Vec<(Instant, T)>>>;

/// Watches what the drivers send and what `z_t` carries, with arrival times.
pub struct Observer {
    pub node: Node,
    pub base_cmds: Log<BaseCommand>,
    pub arm_targets: Log<ArmTarget>,
    pub latents: Log<Latent>,
    _subs: Vec<Subscription>,
}

fn record<T: falcon_common::WireMessage>(node: &Node, key: String) -> (Log<T>, Subscription) {
    let log: Log<T> = Arc::default();
    let writer = log.clone();
    let sub = node.subscribe(key, move |m: T| writer.lock().unwrap().push((Instant::now(), m))).unwrap();
    (log, sub)
}

impl Observer {
    pub fn router(robot: &str, port: u16) -> Self {
        let mut config = FalconConfig { robot: robot.to_string(), ..FalconConfig::default() };
        config.zenoh.mode = ZenohMode::Router;
        config.zenoh.listen = vec![format!("tcp/127.0.0.1:{port}")];
        let node = Node::open(&config, Role::Tool, Clock::Wall).expect("opening the test router");
        let keys = node.keys().clone();
        let (base_cmds, s1) = record(&node, keys.base_cmd());
        let (arm_targets, s2) = record(&node, keys.arm_target());
        let (latents, s3) = record(&node, keys.latent());
        Self { node, base_cmds, arm_targets, latents, _subs: vec![s1, s2, s3] }
    }

    pub fn introspect(&self) -> Vec<Introspection> {
        self.node.query_introspection(Duration::from_secs(2)).unwrap()
    }

    pub fn report(&self, role: Role) -> Option<Introspection> {
        self.introspect().into_iter().find(|r| r.role == role.name())
    }
}

/// Polls `check` until it returns Some or the timeout passes.
pub fn wait_for<T>(timeout: Duration, mut check: impl FnMut() -> Option<T>) -> Option<T> {
    let start = Instant::now();
    while start.elapsed() < timeout {
        if let Some(v) = check() {
            return Some(v);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    None
}

/// First message after `since` that satisfies `pred`, with its arrival time.
pub fn first_after<T: Clone>(log: &Log<T>, since: Instant, pred: impl Fn(&T) -> bool) -> Option<(Instant, T)> {
    log.lock().unwrap().iter().find(|(t, m)| *t >= since && pred(m)).cloned()
}

impl Proc {
    /// The child's process id (for /proc sampling and signals).
    pub fn pid(&self) -> u32 {
        self.child.id()
    }
}

/// Starts a prepared command (e.g. one wrapped in `ip netns exec`) as a [`Proc`] whose stdout and stderr go
/// to `log`, killed when dropped like every other test program.
pub fn spawn_logged(name: &str, mut command: Command, log: PathBuf) -> Proc {
    let out = std::fs::File::create(&log).unwrap_or_else(|e| panic!("creating {}: {e}", log.display()));
    let child = command
        .env_remove("RUST_LOG")
        .stdin(Stdio::null())
        .stdout(out.try_clone().unwrap())
        .stderr(out)
        .spawn()
        .unwrap_or_else(|e| panic!("spawning {name}: {e}"));
    Proc { name: name.to_string(), child, log }
}
