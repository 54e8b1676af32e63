//! `falcon up` on 127.0.0.1 (real child processes of the built `falcon` binary), and the shipped deployment
//! profiles and systemd units.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use falcon_common::config::{FalconConfig, ZenohMode};
use falcon_common::Role;

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

fn profiles() -> PathBuf {
    workspace().join("deploy/profiles")
}

/// A profile of our own in a temp dir: a router on a free loopback port and clients of it.
fn test_profile(name: &str) -> (PathBuf, String) {
    let dir = std::env::temp_dir().join(format!("falcon-up-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let robot = format!("up-{name}-{}", std::process::id());
    let json5 = |f: &str| profiles().join("local").join(f).display().to_string();
    std::fs::write(
        dir.join("router.toml"),
        format!(
            "robot = \"{robot}\"\n[zenoh]\nmode = \"router\"\nlisten = [\"tcp/127.0.0.1:{port}\"]\nconfig_file = \"{}\"\n",
            json5("router.json5")
        ),
    )
    .unwrap();
    std::fs::write(
        dir.join("falcon.toml"),
        format!(
            "robot = \"{robot}\"\n[zenoh]\nmode = \"client\"\nconnect = [\"tcp/127.0.0.1:{port}\"]\nconfig_file = \"{}\"\n\
             [safety]\nrequire_latent = false\n",
            json5("client.json5")
        ),
    )
    .unwrap();
    (dir, robot)
}

/// A profile like `local`: its own copies of local's json5 templates, and TOMLs that read their Zenoh files
/// from the profile's credentials/ (`{role}` for the programs), so `falcon up` writes them.
fn credentials_profile(name: &str) -> (PathBuf, String, u16) {
    let (dir, robot) = test_profile(name);
    for f in ["router.json5", "client.json5"] {
        std::fs::copy(profiles().join("local").join(f), dir.join(f)).unwrap();
    }
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let creds = dir.join("credentials");
    std::fs::write(
        dir.join("router.toml"),
        format!(
            "robot = \"{robot}\"\n[zenoh]\nmode = \"router\"\nlisten = [\"tcp/127.0.0.1:{port}\"]\nconfig_file = \"{}\"\n",
            creds.join("router.json5").display()
        ),
    )
    .unwrap();
    std::fs::write(
        dir.join("falcon.toml"),
        format!(
            "robot = \"{robot}\"\n[zenoh]\nmode = \"client\"\nconnect = [\"tcp/127.0.0.1:{port}\"]\nconfig_file = \"{}\"\n\
             [safety]\nrequire_latent = false\n",
            creds.join("{role}.json5").display()
        ),
    )
    .unwrap();
    (dir, robot, port)
}

/// `falcon up ARGS` with both output streams collected line by line as they come.
struct Up {
    child: Child,
    stdout: Arc<Mutex<Vec<String>>>,
    stderr: Arc<Mutex<Vec<String>>>,
}

impl Up {
    fn start(args: &[&str]) -> Up {
        let mut child = Command::new(env!("CARGO_BIN_EXE_falcon"))
            .arg("up")
            .args(args)
            .env_remove("RUST_LOG")
            .env_remove("FALCON_CONFIG")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let collect = |stream: Box<dyn std::io::Read + Send>| {
            let lines: Arc<Mutex<Vec<String>>> = Arc::default();
            let sink = lines.clone();
            std::thread::spawn(move || {
                for line in BufReader::new(stream).lines().map_while(Result::ok) {
                    sink.lock().unwrap().push(line);
                }
            });
            lines
        };
        let stdout = collect(Box::new(child.stdout.take().unwrap()));
        let stderr = collect(Box::new(child.stderr.take().unwrap()));
        Up { child, stdout, stderr }
    }

    fn all(&self) -> String {
        let (o, e) = (self.stdout.lock().unwrap().join("\n"), self.stderr.lock().unwrap().join("\n"));
        format!("stdout:\n{o}\nstderr:\n{e}")
    }

    /// Waits until some line of either stream satisfies `pred` (checks at least once).
    fn wait_line(&self, timeout: Duration, pred: impl Fn(&str) -> bool) -> bool {
        let start = Instant::now();
        loop {
            if [&self.stdout, &self.stderr].iter().any(|l| l.lock().unwrap().iter().any(|s| pred(s))) {
                return true;
            }
            if start.elapsed() >= timeout {
                return false;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// The pid `falcon up` reported for each role it started.
    fn pids(&self) -> Vec<(String, u32)> {
        self.stderr
            .lock()
            .unwrap()
            .iter()
            .filter_map(|l| {
                let rest = l.split_once("| started ")?.1;
                let (role, rest) = rest.split_once(" (pid ")?;
                Some((role.to_string(), rest.split_once(')')?.0.parse().ok()?))
            })
            .collect()
    }

    fn wait_exit(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        let start = Instant::now();
        while start.elapsed() < timeout {
            if let Some(status) = self.child.try_wait().unwrap() {
                std::thread::sleep(Duration::from_millis(100)); // the readers drain the pipes
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }
}

impl Drop for Up {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn alive(pid: u32) -> bool {
    // A zombie still has a /proc entry; `falcon up` reaps its children, so a stopped one has none.
    Path::new(&format!("/proc/{pid}")).exists()
}

#[test]
fn up_runs_the_roles_prefixes_their_logs_and_stops_all_on_sigterm() {
    let (dir, _) = test_profile("sigterm");
    let script = dir.join("base.teleop");
    std::fs::write(&script, "0.0 vx=0.1\n").unwrap();
    let base_args = format!("agent-base=--control teleop --input script:{}", script.display());
    let mut up = Up::start(&[
        "--profile",
        dir.to_str().unwrap(),
        "--roles",
        "sim,agent-base,router",
        "--role-args",
        "sim=run --no-cameras --episodes 100",
        "--role-args",
        &base_args,
    ]);
    // Each child's own log lines arrive behind its role's name.
    for role in ["router", "sim", "agent-base"] {
        let label = format!("{role:>10} | ");
        let seen = up.wait_line(Duration::from_secs(30), |l| l.starts_with(&label) && !l.contains("| started "));
        assert!(seen, "no log line from {role}:\n{}", up.all());
    }
    let pids = up.pids();
    assert_eq!(
        pids.iter().map(|(r, _)| r.as_str()).collect::<Vec<_>>(),
        ["router", "sim", "agent-base"],
        "router first"
    );
    assert!(pids.iter().all(|(_, pid)| alive(*pid)), "a role is not running:\n{}", up.all());

    let _ = Command::new("kill").args(["-TERM", &up.child.id().to_string()]).status();
    let status = up.wait_exit(Duration::from_secs(30)).expect("falcon up did not stop on SIGTERM");
    assert!(status.success(), "falcon up exited with {status}:\n{}", up.all());
    for (role, pid) in &pids {
        assert!(!alive(*pid), "{role} (pid {pid}) still runs after falcon up stopped");
    }
    assert!(up.wait_line(Duration::ZERO, |l| l.contains("every role stopped cleanly")), "{}", up.all());
    let _ = std::fs::remove_dir_all(&dir);
}

/// A raw Zenoh session with one role's generated identity, connected to the profile's router.
fn session_as(profile: &Path, role: &str, port: u16) -> zenoh::Session {
    use zenoh::Wait;
    let path = profile.join("credentials").join(format!("{role}.json5"));
    let mut config = zenoh::Config::from_file(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    config.insert_json5("connect/endpoints", &format!(r#"["tcp/127.0.0.1:{port}"]"#)).unwrap();
    zenoh::open(config).wait().unwrap_or_else(|e| panic!("{role} could not connect: {e}"))
}

/// Counts what a raw subscriber receives.
fn count_on(session: &zenoh::Session, key: String) -> (zenoh::pubsub::Subscriber<()>, Arc<Mutex<usize>>) {
    use zenoh::Wait;
    let count: Arc<Mutex<usize>> = Arc::default();
    let sink = count.clone();
    let sub = session.declare_subscriber(key).callback(move |_| *sink.lock().unwrap() += 1).wait().unwrap();
    (sub, count)
}

#[test]
fn up_gives_each_role_its_own_identity_and_the_router_enforces_it() {
    let (dir, robot, port) = credentials_profile("identities");
    let mut up = Up::start(&[
        "--profile",
        dir.to_str().unwrap(),
        "--roles",
        "router,sim",
        "--role-args",
        "sim=run --no-cameras --episodes 100",
    ]);
    let label = format!("{:>6} | ", "sim");
    let seen = up.wait_line(Duration::from_secs(30), |l| l.starts_with(&label) && l.contains("simulator up"));
    assert!(seen, "the simulator did not come up with its own identity:\n{}", up.all());
    assert!(up.all().contains("new per-role Zenoh credentials"), "{}", up.all());
    use std::os::unix::fs::PermissionsExt;
    let mode = std::fs::metadata(dir.join("credentials/users.txt")).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o600, "the router's password dictionary is readable by others");

    // The simulator publishes both sides' states; each agent's identity may read only its own side's.
    let keys = falcon_common::Keys::new(&robot).unwrap();
    let arm = session_as(&dir, "agent-arm", port);
    let base = session_as(&dir, "agent-base", port);
    let (_a, arm_reads_arm) = count_on(&arm, keys.arm_state());
    let (_b, base_reads_base) = count_on(&base, keys.base_state());
    let (_c, arm_spies_base) = count_on(&arm, keys.base_state());
    let (_d, base_spies_arm) = count_on(&base, keys.arm_state());
    let n = |c: &Arc<Mutex<usize>>| *c.lock().unwrap();
    let start = Instant::now();
    while (n(&arm_reads_arm) < 5 || n(&base_reads_base) < 5) && start.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(20));
    }
    // As long again for a leak to show as the permitted messages took to arrive.
    std::thread::sleep(start.elapsed().max(Duration::from_millis(300)));
    assert!(
        n(&arm_reads_arm) >= 5 && n(&base_reads_base) >= 5,
        "states did not arrive (arm {}, base {}):\n{}",
        n(&arm_reads_arm),
        n(&base_reads_base),
        up.all()
    );
    assert_eq!(n(&arm_spies_base), 0, "agent-arm's identity received the base state");
    assert_eq!(n(&base_spies_arm), 0, "agent-base's identity received the arm state");

    let users = std::fs::read_to_string(dir.join("credentials/users.txt")).unwrap();
    let _ = Command::new("kill").args(["-TERM", &up.child.id().to_string()]).status();
    let status = up.wait_exit(Duration::from_secs(30)).expect("falcon up did not stop on SIGTERM");
    assert!(status.success(), "falcon up exited with {status}:\n{}", up.all());
    // A second start keeps the passwords: a program still holding them keeps working.
    let mut again = Up::start(&["--profile", dir.to_str().unwrap(), "--roles", "router"]);
    assert!(again.wait_line(Duration::from_secs(30), |l| l.contains("| started router")), "{}", again.all());
    let _ = Command::new("kill").args(["-TERM", &again.child.id().to_string()]).status();
    again.wait_exit(Duration::from_secs(30)).expect("falcon up did not stop on SIGTERM");
    assert!(!again.all().contains("new per-role Zenoh credentials"), "{}", again.all());
    assert_eq!(std::fs::read_to_string(dir.join("credentials/users.txt")).unwrap(), users);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_role_that_dies_stops_the_others_and_up_fails_naming_it() {
    let (dir, _) = test_profile("dies");
    // No policy checkpoint: the arm agent refuses to start.
    let mut up = Up::start(&["--profile", dir.to_str().unwrap(), "--roles", "router,agent-arm"]);
    let status = up.wait_exit(Duration::from_secs(30)).expect("falcon up kept running after a role died");
    assert!(!status.success(), "{}", up.all());
    let out = up.all();
    assert!(out.contains("agent-arm exited unexpectedly"), "{out}");
    assert!(out.contains("agent-arm | falcon-agent-arm: no arm policy"), "the child's own error, prefixed:\n{out}");
    let pids = up.pids();
    assert_eq!(pids.len(), 2, "{out}");
    for (role, pid) in &pids {
        assert!(!alive(*pid), "{role} (pid {pid}) left running:\n{out}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_requests_are_refused_by_name_before_anything_starts() {
    let (dir, _) = test_profile("refuse");
    let profile = dir.to_str().unwrap();
    for (args, expect) in [
        (vec!["--roles", "router,armm"], "unknown role `armm`"),
        (vec!["--roles", "router,sim,router"], "role `router` is given twice"),
        (vec!["--roles", "router", "--role-args", "sim=run"], "--role-args for `sim`, which is not in --roles"),
        (vec!["--roles", "sim", "--role-args", "sim"], "expected ROLE=ARGS"),
        (vec!["--roles", "sim", "--config", "/nonexistent/falcon.toml"], "role sim"),
    ] {
        let mut full = vec!["--profile", profile];
        full.extend(args.iter().copied());
        let mut up = Up::start(&full);
        let status = up.wait_exit(Duration::from_secs(10)).expect("falcon up hung on a bad request");
        assert!(!status.success() && up.all().contains(expect), "{args:?}: {status}\n{}", up.all());
        assert!(up.pids().is_empty(), "{args:?} started something:\n{}", up.all());
    }
    let mut up = Up::start(&["--profile", "no-such-profile", "--roles", "sim"]);
    up.wait_exit(Duration::from_secs(10)).unwrap();
    assert!(up.all().contains("--profile `no-such-profile`"), "{}", up.all());
    let _ = std::fs::remove_dir_all(&dir);
}

/// Paths in the profiles are relative to the repository (install) root.
fn from_root(path: &Path) -> PathBuf {
    if path.is_relative() {
        workspace().join(path)
    } else {
        path.to_path_buf()
    }
}

#[test]
fn every_shipped_profile_parses_and_its_tomls_point_at_its_json5() {
    // `local` reads its Zenoh files from its (git-ignored) credentials/: generate them from its templates.
    let local_credentials = tempfile::tempdir().unwrap();
    let templates = falcon_deploy::credentials::Templates::from_profile(&profiles().join("local")).unwrap();
    falcon_deploy::credentials::write(local_credentials.path(), &templates, false).unwrap();
    let locate = |file: &Path| match file.strip_prefix("deploy/profiles/local/credentials") {
        Ok(rest) => local_credentials.path().join(rest),
        Err(_) => from_root(file),
    };
    let mut json5 = 0;
    let mut tomls = 0;
    for profile in ["local", "workstation-robot"] {
        let dir = profiles().join(profile);
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            match path.extension().and_then(|e| e.to_str()) {
                Some("json5") => {
                    zenoh::Config::from_file(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                    json5 += 1;
                }
                Some("toml") => {
                    let mut config = FalconConfig::load(&path).unwrap_or_else(|e| panic!("{e}"));
                    let file = config.zenoh.config_file.clone().expect("every profile toml names its json5");
                    assert!(file.starts_with(format!("deploy/profiles/{profile}")), "{}: {file:?}", path.display());
                    let is_router = path.file_name().unwrap() == "router.toml";
                    // The router's node runs as `tool`; every program role must find its own file.
                    let programs = falcon_deploy::certs::program_roles();
                    let roles: &[Role] = if is_router { &[Role::Tool] } else { &programs };
                    config.zenoh.config_file = Some(locate(&file));
                    for &role in roles {
                        let own_file = falcon_common::transport::config_file_for(&config.zenoh, role).unwrap();
                        let zenoh = falcon_common::transport::zenoh_config_for(&config.zenoh, role)
                            .unwrap_or_else(|e| panic!("{} as {role}: {e:#}", path.display()));
                        // The toml's mode wins over the json5's; they must agree so the json5 stands alone too.
                        let json5_mode = zenoh::Config::from_file(&own_file).unwrap().get_json("mode").unwrap();
                        let mode = match config.zenoh.mode {
                            ZenohMode::Router => "\"router\"",
                            ZenohMode::Client => "\"client\"",
                            ZenohMode::Peer => "\"peer\"",
                        };
                        assert_eq!(json5_mode, mode, "{}", path.display());
                        assert_eq!(zenoh.get_json("mode").unwrap(), mode);
                        if profile == "local" {
                            // One machine: every role authenticates as itself (the router checks the dictionary).
                            let auth = zenoh.get_json("transport/auth/usrpwd").unwrap();
                            let expected =
                                if is_router { "dictionary_file".to_string() } else { format!("\"{role}\"") };
                            assert!(auth.contains(&expected), "{} as {role}: {auth}", path.display());
                        }
                    }
                    assert_eq!(is_router, config.zenoh.mode == ZenohMode::Router, "{}", path.display());
                    tomls += 1;
                }
                _ => {}
            }
        }
    }
    assert_eq!((json5, tomls), (4, 4), "every profile has a router and a client json5 and toml");
}

#[test]
fn systemd_units_run_real_roles_with_the_shipped_env_file() {
    let dir = profiles().join("systemd");
    let env = std::fs::read_to_string(dir.join("falcon.env")).unwrap();
    let var = |name: &str| {
        env.lines().find_map(|l| l.strip_prefix(&format!("{name}="))).unwrap_or_else(|| panic!("{name} unset"))
    };
    // The configs the env file names exist in the tree (installed under /opt/falcon) and parse.
    for name in ["FALCON_CONFIG", "FALCON_ROUTER_CONFIG"] {
        let path = var(name).strip_prefix("/opt/falcon/").expect("under the install root");
        FalconConfig::load(&workspace().join(path)).unwrap_or_else(|e| panic!("{name}: {e}"));
    }
    let mut units = 0;
    for role in ["router", "coordinator", "agent-arm", "agent-base", "record"] {
        let unit = std::fs::read_to_string(dir.join(format!("falcon-{role}.service"))).unwrap();
        assert!(unit.contains("EnvironmentFile=/etc/falcon/falcon.env"), "falcon-{role}");
        assert!(unit.contains("WorkingDirectory=/opt/falcon"), "falcon-{role}");
        let exec = unit.lines().find_map(|l| l.strip_prefix("ExecStart=")).expect("ExecStart");
        // Run the unit's command line with the env file's values (paths mapped into this tree), asking each
        // program to print its effective config: the subcommand and every option must be accepted.
        let mut words: Vec<String> = Vec::new();
        for w in exec.split_whitespace().skip(1) {
            let value = match w.strip_prefix("${").and_then(|w| w.strip_suffix('}')).or_else(|| w.strip_prefix('$')) {
                Some(name) => var(name).to_string(),
                None => w.to_string(),
            };
            let value = value.replace("/opt/falcon/", &format!("{}/", workspace().display()));
            // systemd splits `$VAR` at whitespace and keeps `${VAR}` one word; none of ours has inner spaces.
            words.extend(value.split_whitespace().map(String::from));
        }
        let at = words.iter().position(|w| w == role).unwrap_or_else(|| panic!("falcon-{role} runs `{exec}`"));
        let is_program = at == 0;
        words.insert(if is_program { 1 } else { 0 }, "--print-config".into());
        let out = Command::new(env!("CARGO_BIN_EXE_falcon"))
            .args(&words)
            .current_dir(workspace())
            .env("FALCON_CONFIG", workspace().join(var("FALCON_CONFIG").strip_prefix("/opt/falcon/").unwrap()))
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success() && stdout.contains("robot = "),
            "falcon-{role}: falcon {}\n{stdout}\n{}",
            words.join(" "),
            String::from_utf8_lossy(&out.stderr)
        );
        let mode = if role == "router" { "mode = \"router\"" } else { "mode = \"client\"" };
        assert!(stdout.contains(mode), "falcon-{role} runs with the wrong config:\n{stdout}");
        units += 1;
    }
    assert_eq!(units, 5);
}
