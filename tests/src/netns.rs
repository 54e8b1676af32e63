//! Linux network namespaces as stand-in hosts for multi-host tests.
//!
//! A [`Lab`] creates namespaces (one per "host") and veth pairs between them, with addresses from a private
//! test subnet (`10.77.N.0/24`) that exists only inside these namespaces: nothing is added to the host's own
//! namespace, its interfaces or its routes (each veth is created directly between two lab namespaces). Names
//! carry the test process's pid and a per-process counter, so parallel tests and parallel runs never collide,
//! and labs left behind by a killed test run (whose pid is gone) are swept on the next start. Dropping the lab
//! deletes its veths and namespaces, also when the test panics. [`lab_or_skip`] is how a test gets one: it
//! skips loudly where namespaces cannot be created, and fails instead under `CI=true`.

use std::fs::File;
use std::net::Ipv4Addr;
use std::os::fd::AsRawFd;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};

/// Every namespace this module creates starts with this (followed by the owning pid).
const PREFIX: &str = "falcon-lab-";

static LABS: AtomicU32 = AtomicU32::new(0);

/// Runs `ip ARGS`, returning its stderr as the error when it fails.
pub fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .stdin(Stdio::null())
        .output()
        .map_err(|e| format!("cannot run `ip` (iproute2 missing?): {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!("`ip {}` failed: {}", args.join(" "), String::from_utf8_lossy(&out.stderr).trim()))
    }
}

/// One veth pair between two lab namespaces: `a` gets `10.77.N.1`, `b` gets `10.77.N.2`.
#[derive(Debug, Clone)]
pub struct Link {
    pub a_ns: String,
    pub a_dev: String,
    pub a_addr: Ipv4Addr,
    pub b_ns: String,
    pub b_dev: String,
    pub b_addr: Ipv4Addr,
}

/// A set of namespaces and veths owned by one test; deleted on drop.
pub struct Lab {
    tag: String,
    id: String,
    namespaces: Vec<String>,
    links: Vec<Link>,
}

impl Lab {
    /// A new, empty lab. Fails (with the reason, for a skip message) where namespaces cannot be created:
    /// not root, no `ip`, EPERM in a restricted container.
    pub fn new() -> Result<Lab, String> {
        sweep_stale_labs();
        let n = LABS.fetch_add(1, Ordering::Relaxed);
        let pid = std::process::id();
        let mut lab = Lab {
            tag: format!("{PREFIX}{pid}-{n}"),
            id: format!("{pid:06x}{n:02x}"),
            namespaces: vec![],
            links: vec![],
        };
        // Probe: a namespace we can enter (setns) is everything the tests need.
        let probe = lab.namespace("probe")?;
        in_netns(&probe, || ()).map_err(|e| format!("cannot enter namespace {probe}: {e}"))?;
        Ok(lab)
    }

    /// Creates namespace `<lab>-<role>` with its loopback up; returns its name.
    pub fn namespace(&mut self, role: &str) -> Result<String, String> {
        let name = format!("{}-{role}", self.tag);
        ip(&["netns", "add", &name])?;
        self.namespaces.push(name.clone());
        ip(&["-n", &name, "link", "set", "lo", "up"])?;
        Ok(name)
    }

    /// A veth pair between namespaces `a` and `b` on subnet `10.77.{subnet}.0/24`, both ends up.
    pub fn link(&mut self, a: &str, b: &str, subnet: u8) -> Result<Link, String> {
        // Interface names are at most 15 bytes: "f" + 8 hex digits of lab id + 2 of link index + end = 12.
        let k = self.links.len();
        let (a_dev, b_dev) = (format!("f{}{k:02x}a", self.id), format!("f{}{k:02x}b", self.id));
        // Created directly between the two namespaces: the pair never appears in the host's namespace.
        ip(&["-n", a, "link", "add", &a_dev, "type", "veth", "peer", "name", &b_dev, "netns", b])?;
        let link = Link {
            a_ns: a.into(),
            a_dev,
            a_addr: Ipv4Addr::new(10, 77, subnet, 1),
            b_ns: b.into(),
            b_dev,
            b_addr: Ipv4Addr::new(10, 77, subnet, 2),
        };
        self.links.push(link.clone());
        for (ns, dev, addr) in [(a, &link.a_dev, link.a_addr), (b, &link.b_dev, link.b_addr)] {
            ip(&["-n", ns, "addr", "add", &format!("{addr}/24"), "dev", dev])?;
            ip(&["-n", ns, "link", "set", dev, "up"])?;
        }
        Ok(link)
    }

    /// `ip link set DEV up|down` on one end of a link (in its namespace): the cable is pulled or plugged back.
    pub fn set_up(&self, ns: &str, dev: &str, up: bool) -> Result<(), String> {
        ip(&["-n", ns, "link", "set", dev, if up { "up" } else { "down" }])
    }

    /// A command that runs `program` inside namespace `ns` (`ip netns exec` execs it: same pid, so killing the
    /// child kills the program).
    pub fn command(&self, ns: &str, program: &std::path::Path) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", ns]).arg(program);
        c
    }

    pub fn namespaces(&self) -> &[String] {
        &self.namespaces
    }
}

impl Drop for Lab {
    fn drop(&mut self) {
        // Deleting a namespace destroys the veth ends inside it (and so their peers); delete the links first
        // anyway so nothing lingers while a program inside is still exiting.
        for link in self.links.drain(..) {
            let _ = ip(&["-n", &link.a_ns, "link", "del", &link.a_dev]);
        }
        for ns in self.namespaces.drain(..).rev() {
            if let Err(e) = ip(&["netns", "del", &ns]) {
                eprintln!("netns cleanup: {e}");
            }
        }
    }
}

/// Whether the tests run under CI (`CI=true`, as GitHub Actions and most CI services set it), where a test
/// that cannot run its precondition must fail instead of passing.
pub fn under_ci() -> bool {
    std::env::var("CI").is_ok_and(|v| v.eq_ignore_ascii_case("true") || v == "1")
}

/// A new lab for `test`, or `None` after a loud SKIPPED line where namespaces cannot be created. Under
/// `CI=true` that is a failure: a multi-host test that silently passes without running proves nothing.
pub fn lab_or_skip(test: &str) -> Option<Lab> {
    match Lab::new() {
        Ok(lab) => Some(lab),
        Err(reason) => {
            let why = format!("network namespaces are not available here ({reason}); run as root with iproute2");
            assert!(!under_ci(), "{test}: {why}. CI=true, so this fails instead of skipping");
            let rule = "!".repeat(100);
            eprintln!("{rule}\nSKIPPED {test}: {why}\n{rule}");
            None
        }
    }
}

/// Deletes lab namespaces whose owning test process no longer exists (a run killed before its drop ran).
fn sweep_stale_labs() {
    let Ok(entries) = std::fs::read_dir("/run/netns") else { return };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().to_string();
        let Some(rest) = name.strip_prefix(PREFIX) else { continue };
        let Some(pid) = rest.split('-').next().and_then(|p| p.parse::<u32>().ok()) else { continue };
        if pid != std::process::id() && !std::path::Path::new(&format!("/proc/{pid}")).exists() {
            let _ = ip(&["netns", "del", &name]);
        }
    }
}

/// Runs `f` on a fresh thread that has entered network namespace `ns`: sockets `f` creates live in `ns` and
/// keep working from any thread afterwards. The calling thread's own namespace never changes.
pub fn in_netns<T: Send>(ns: &str, f: impl FnOnce() -> T + Send) -> std::io::Result<T> {
    let handle = File::open(format!("/run/netns/{ns}"))?;
    std::thread::scope(|s| {
        s.spawn(move || {
            // SAFETY: setns only switches this (scoped, soon finished) thread's network namespace; the fd is open.
            if unsafe { libc::setns(handle.as_raw_fd(), libc::CLONE_NEWNET) } != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(f())
        })
        .join()
        .map_err(|_| std::io::Error::other("closure panicked inside the namespace"))?
    })
}
