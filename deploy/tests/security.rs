//! TLS with mutual authentication, per-role user/password identities (the one-machine flavour), and the
//! router's access control, all on 127.0.0.1 with free ports.
//!
//! Each test issues fresh identities into a temporary directory (a CA and per-role certificates, or per-role
//! passwords), starts a Zenoh router with the generated config (in-process, or `falcon router` as a process),
//! and connects clients with the generated client configs. The access-control tests run once per flavour:
//! the rules are the same, only how the router learns a link's role differs. Every negative check runs next
//! to a positive control on the same router (legitimate traffic must arrive), so a test cannot pass because
//! nothing works at all.

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use falcon_common::config::{FalconConfig, ZenohMode};
use falcon_common::msg::{EStop, Latent, LATENT_DIM};
use falcon_common::transport::Node;
use falcon_common::{Clock, Keys, Role};
use falcon_deploy::certs::{self, known_identities, CertsArgs};
use falcon_deploy::credentials::{self, Templates};
use falcon_deploy::security::{self, AclScope};
use serde_json::{json, Value};
use zenoh::Wait;

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// A unique robot namespace per test, so concurrent tests never hear each other.
fn robot_name(test: &str) -> String {
    format!("{test}-{}", std::process::id())
}

fn robot(test: &str) -> Keys {
    Keys::new(&robot_name(test)).unwrap()
}

fn issue_certs(dir: &Path) {
    certs::issue(&CertsArgs::for_dir(dir)).expect("issuing certificates");
}

fn open(config: zenoh::Config) -> zenoh::Result<zenoh::Session> {
    zenoh::open(config).wait()
}

/// How the router learns each link's role.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Flavour {
    /// mTLS, the certificate's Common Name (`falcon certs`).
    Tls,
    /// Zenoh user/password on plain TCP, the user name (`falcon credentials`, the `local` profile).
    UsrPwd,
}

fn read_json5(path: &Path) -> Value {
    json5::from_str(&std::fs::read_to_string(path).unwrap()).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A router with the generated secure config listening on `tls/127.0.0.1:PORT` or `tcp/127.0.0.1:PORT` (plus,
/// with `plain_tcp`, on `tcp/127.0.0.1:TCP_PORT`, to model a misconfigured TLS deployment), and its
/// identities' directory.
struct Lab {
    dir: tempfile::TempDir,
    flavour: Flavour,
    port: u16,
    /// The plain TCP listener's port, when asked for.
    tcp_port: Option<u16>,
    keys: Keys,
    _router: zenoh::Session,
}

impl Lab {
    fn start(test: &str, plain_tcp: bool) -> Lab {
        Lab::start_as(test, Flavour::Tls, plain_tcp)
    }

    fn start_as(test: &str, flavour: Flavour, plain_tcp: bool) -> Lab {
        let dir = tempfile::tempdir().unwrap();
        match flavour {
            Flavour::Tls => issue_certs(dir.path()),
            Flavour::UsrPwd => {
                credentials::write(dir.path(), &Templates::local(), false).expect("writing credentials");
            }
        }
        // A free port can be taken by another test between `free_port` and the router's bind: try fresh ones.
        let mut last_error = String::new();
        for _ in 0..5 {
            let (port, tcp_port) = (free_port(), plain_tcp.then(free_port));
            let mut value = match flavour {
                Flavour::Tls => security::router_config(
                    dir.path(),
                    &[format!("127.0.0.1:{port}")],
                    &[],
                    &known_identities(),
                    &AclScope::AllRobots,
                )
                .unwrap(),
                Flavour::UsrPwd => {
                    let mut v = read_json5(&dir.path().join(credentials::ROUTER_FILE));
                    v["listen"]["endpoints"] = json!([format!("tcp/127.0.0.1:{port}")]);
                    v
                }
            };
            if let Some(p) = tcp_port {
                value["listen"]["endpoints"].as_array_mut().unwrap().push(json!(format!("tcp/127.0.0.1:{p}")));
            }
            match open(security::to_zenoh_config(&value).unwrap()) {
                Ok(router) => return Lab { dir, flavour, port, tcp_port, keys: robot(test), _router: router },
                Err(e) if e.to_string().contains("Address already in use") => last_error = e.to_string(),
                Err(e) => panic!("opening the secure router: {e}"),
            }
        }
        panic!("opening the secure router: no free port in 5 tries ({last_error})")
    }

    fn client_value(&self, role: &str) -> Value {
        let mut v = match self.flavour {
            Flavour::Tls => {
                security::client_config(self.dir.path(), role, &[format!("127.0.0.1:{}", self.port)]).unwrap()
            }
            Flavour::UsrPwd => {
                let role = certs::role_of(role).unwrap_or_else(|| panic!("`{role}` is not a program role"));
                let mut v = read_json5(&credentials::client_file(self.dir.path(), role));
                v["connect"]["endpoints"] = json!([format!("tcp/127.0.0.1:{}", self.port)]);
                v["connect"]["timeout_ms"] = json!(3000);
                v
            }
        };
        v["transport"]["unicast"] = json!({ "open_timeout": 3000 });
        v
    }

    fn client(&self, role: &str) -> zenoh::Session {
        let session = open(security::to_zenoh_config(&self.client_value(role)).unwrap())
            .unwrap_or_else(|e| panic!("{role} could not connect ({:?}): {e}", self.flavour));
        // Declarations travel to the router asynchronously: let them settle before traffic starts.
        std::thread::sleep(Duration::from_millis(100));
        session
    }
}

/// Every payload a subscriber received.
#[derive(Clone, Default)]
struct Inbox(Arc<Mutex<Vec<Vec<u8>>>>);

impl Inbox {
    fn count(&self, payload: &[u8]) -> usize {
        self.0.lock().unwrap().iter().filter(|p| p.as_slice() == payload).count()
    }

    fn total(&self) -> usize {
        self.0.lock().unwrap().len()
    }
}

fn subscribe(session: &zenoh::Session, key: &str) -> (zenoh::pubsub::Subscriber<()>, Inbox) {
    let inbox = Inbox::default();
    let sink = inbox.clone();
    let sub = session
        .declare_subscriber(key.to_string())
        .callback(move |s| sink.0.lock().unwrap().push(s.payload().to_bytes().to_vec()))
        .wait()
        .unwrap();
    std::thread::sleep(Duration::from_millis(100));
    (sub, inbox)
}

/// Puts every `(session, key, payload)` every 20 ms until `done()` (or 10 s), then 300 ms more so a
/// message that would leak has had at least as long to arrive as the ones that did. Returns `done()`.
fn keep_putting(puts: &[(&zenoh::Session, String, &[u8])], done: impl Fn() -> bool) -> bool {
    let start = Instant::now();
    let mut finished_at = None;
    loop {
        for (session, key, payload) in puts {
            session.put(key.clone(), payload.to_vec()).wait().unwrap();
        }
        std::thread::sleep(Duration::from_millis(20));
        match finished_at {
            None if done() => finished_at = Some(Instant::now()),
            Some(t) if t.elapsed() > Duration::from_millis(300) => return true,
            None if start.elapsed() > Duration::from_secs(10) => return false,
            _ => {}
        }
    }
}

const ENOUGH: usize = 5;

#[test]
fn only_the_coordinator_may_publish_the_latent_and_only_each_side_its_commands() {
    only_the_coordinator_and_each_side_publish(&Lab::start("acl-put", false));
}

#[test]
fn with_per_role_passwords_only_the_coordinator_and_each_side_publish() {
    only_the_coordinator_and_each_side_publish(&Lab::start_as("acl-put-usrpwd", Flavour::UsrPwd, false));
}

fn only_the_coordinator_and_each_side_publish(lab: &Lab) {
    let k = &lab.keys;
    let coordinator = lab.client("coordinator");
    let agent_arm = lab.client("agent-arm");
    let agent_base = lab.client("agent-base");
    let sim = lab.client("sim");

    let (_s1, arm_latent) = subscribe(&agent_arm, &k.latent());
    let (_s0, base_latent) = subscribe(&agent_base, &k.latent());
    let (_s2, sim_arm_cmd) = subscribe(&sim, &k.arm_joint_cmd());
    let (_s3, sim_base_cmd) = subscribe(&sim, &k.base_cmd());
    let puts = [
        (&coordinator, k.latent(), b"latent from coordinator".as_slice()),
        (&agent_base, k.latent(), b"latent from agent-base"),
        (&agent_arm, k.latent(), b"latent from agent-arm"),
        (&sim, k.latent(), b"latent from sim"),
        (&agent_arm, k.arm_joint_cmd(), b"arm cmd from agent-arm"),
        (&agent_base, k.arm_joint_cmd(), b"arm cmd from agent-base"),
        (&coordinator, k.arm_joint_cmd(), b"arm cmd from coordinator"),
        (&agent_base, k.base_cmd(), b"base cmd from agent-base"),
        (&agent_arm, k.base_cmd(), b"base cmd from agent-arm"),
    ];
    let arrived = keep_putting(&puts, || {
        arm_latent.count(b"latent from coordinator") >= ENOUGH
            && sim_arm_cmd.count(b"arm cmd from agent-arm") >= ENOUGH
            && sim_base_cmd.count(b"base cmd from agent-base") >= ENOUGH
    });
    assert!(
        arrived,
        "legitimate traffic did not arrive (latent {}, arm {}, base {})",
        arm_latent.total(),
        sim_arm_cmd.total(),
        sim_base_cmd.total()
    );
    assert_eq!(arm_latent.count(b"latent from agent-base"), 0, "agent-base published z_t");
    // (The arm agent's own put reaches its own subscriber inside its session, so the base side listens.)
    assert_eq!(base_latent.count(b"latent from agent-arm"), 0, "agent-arm published z_t");
    assert!(base_latent.count(b"latent from coordinator") >= 1, "z_t did not reach agent-base");
    assert_eq!(arm_latent.count(b"latent from sim"), 0, "sim published z_t");
    assert_eq!(sim_arm_cmd.count(b"arm cmd from agent-base"), 0, "agent-base commanded the arm");
    assert_eq!(sim_arm_cmd.count(b"arm cmd from coordinator"), 0, "the coordinator commanded the arm");
    assert_eq!(sim_base_cmd.count(b"base cmd from agent-arm"), 0, "agent-arm commanded the base");
}

#[test]
fn a_valid_certificate_does_not_let_a_role_read_keys_it_does_not_own() {
    no_role_reads_keys_it_does_not_own(&Lab::start("acl-sub", false));
}

#[test]
fn a_valid_password_does_not_let_a_role_read_keys_it_does_not_own() {
    no_role_reads_keys_it_does_not_own(&Lab::start_as("acl-sub-usrpwd", Flavour::UsrPwd, false));
}

fn no_role_reads_keys_it_does_not_own(lab: &Lab) {
    let k = &lab.keys;
    let coordinator = lab.client("coordinator");
    let agent_arm = lab.client("agent-arm");
    let agent_base = lab.client("agent-base");
    let sim = lab.client("sim");

    // Legitimate readers.
    let (_a, sim_arm_cmd) = subscribe(&sim, &k.arm_joint_cmd());
    let (_b, arm_state) = subscribe(&agent_arm, &k.arm_state());
    let (_c, arm_latent) = subscribe(&agent_arm, &k.latent());
    // Readers the ACL must starve: the base agent spying on the arm side, the simulator on z_t.
    let (_d, base_spies_cmd) = subscribe(&agent_base, &k.arm_joint_cmd());
    let (_e, base_spies_state) = subscribe(&agent_base, &k.arm_state());
    let (_f, sim_spies_latent) = subscribe(&sim, &k.latent());
    let puts = [
        (&agent_arm, k.arm_joint_cmd(), b"arm cmd".as_slice()),
        (&sim, k.arm_state(), b"arm state"),
        (&coordinator, k.latent(), b"latent"),
    ];
    let arrived = keep_putting(&puts, || {
        sim_arm_cmd.total() >= ENOUGH && arm_state.total() >= ENOUGH && arm_latent.total() >= ENOUGH
    });
    assert!(arrived, "legitimate readers got {} / {} / {}", sim_arm_cmd.total(), arm_state.total(), arm_latent.total());
    assert_eq!(base_spies_cmd.total(), 0, "agent-base read the arm commands");
    assert_eq!(base_spies_state.total(), 0, "agent-base read the arm state");
    assert_eq!(sim_spies_latent.total(), 0, "sim read z_t");
}

#[test]
fn the_arm_side_hears_nothing_of_the_base_side_and_the_reverse() {
    arm_and_base_sides_are_isolated(&Lab::start("sides", false));
}

#[test]
fn on_one_machine_the_arm_side_hears_nothing_of_the_base_side_and_the_reverse() {
    arm_and_base_sides_are_isolated(&Lab::start_as("sides-usrpwd", Flavour::UsrPwd, false));
}

/// What the router delivers: each side's sessions subscribe to the other side's keys while the other side's
/// identities publish them, next to the keys' legitimate readers, which must receive them.
fn arm_and_base_sides_are_isolated(lab: &Lab) {
    let k = &lab.keys;
    let agent_arm = lab.client("agent-arm");
    let agent_base = lab.client("agent-base");
    let sim = lab.client("sim");
    let recorder = lab.client("recorder");
    let base_side = [
        (&agent_base, k.base_cmd()),
        (&agent_base, k.base_joint_cmd()),
        (&sim, k.base_state()),
        (&sim, k.camera(falcon_common::msg::Camera::Head)),
    ];
    let arm_side = [
        (&agent_arm, k.arm_target()),
        (&agent_arm, k.arm_joint_cmd()),
        (&sim, k.arm_state()),
        (&sim, k.camera(falcon_common::msg::Camera::Wrist)),
    ];
    // (spy, the key, its publisher, a legitimate reader of it)
    let mut watched = Vec::new();
    for (spy, spy_name, keys) in [(&agent_arm, "agent-arm", &base_side), (&agent_base, "agent-base", &arm_side)] {
        for (publisher, key) in keys.iter() {
            let (spy_sub, spy_inbox) = subscribe(spy, key);
            let (reader_sub, reader_inbox) = subscribe(&recorder, key);
            watched.push((spy_name, key.clone(), *publisher, spy_sub, spy_inbox, reader_sub, reader_inbox));
        }
    }
    // The readers the programs really are, besides the recorder.
    let (_a, sim_hears_base) = subscribe(&sim, &k.base_cmd());
    let (_b, base_hears_state) = subscribe(&agent_base, &k.base_state());
    let (_c, sim_hears_arm) = subscribe(&sim, &k.arm_joint_cmd());
    let (_d, arm_hears_state) = subscribe(&agent_arm, &k.arm_state());
    let puts: Vec<(&zenoh::Session, String, &[u8])> =
        watched.iter().map(|(_, key, publisher, ..)| (*publisher, key.clone(), b"side data".as_slice())).collect();
    let arrived = keep_putting(&puts, || {
        watched.iter().all(|w| w.6.total() >= ENOUGH)
            && [&sim_hears_base, &base_hears_state, &sim_hears_arm, &arm_hears_state]
                .iter()
                .all(|i| i.total() >= ENOUGH)
    });
    let counts: Vec<String> = watched.iter().map(|w| format!("{} {}", w.1, w.6.total())).collect();
    assert!(arrived, "legitimate readers did not get the traffic ({:?}): {}", lab.flavour, counts.join(", "));
    for (spy_name, key, _, _, spy_inbox, ..) in &watched {
        assert_eq!(spy_inbox.total(), 0, "{spy_name} received {key} ({:?})", lab.flavour);
    }
}

#[test]
fn clients_without_their_own_password_cannot_connect() {
    let lab = Lab::start_as("usrpwd-auth", Flavour::UsrPwd, false);
    // Positive control: the generated config connects.
    drop(lab.client("agent-arm"));
    let refused = |value: Value, what: &str| {
        let result = open(security::to_zenoh_config(&value).unwrap());
        assert!(result.is_err(), "{what} connected");
    };
    let mut anonymous = lab.client_value("agent-arm");
    anonymous["transport"].as_object_mut().unwrap().remove("auth");
    refused(anonymous, "a client without credentials");
    let mut wrong = lab.client_value("agent-arm");
    wrong["transport"]["auth"]["usrpwd"]["password"] = json!("not-the-password");
    refused(wrong, "a wrong password");
    // One role's name with another's password: the passwords are per role, not one shared secret.
    let mut borrowed = lab.client_value("agent-arm");
    borrowed["transport"]["auth"]["usrpwd"]["password"] =
        lab.client_value("agent-base")["transport"]["auth"]["usrpwd"]["password"].clone();
    refused(borrowed, "agent-arm with agent-base's password");
    let mut unknown = lab.client_value("agent-arm");
    unknown["transport"]["auth"]["usrpwd"]["user"] = json!("intruder");
    refused(unknown, "an unknown user");
}

#[test]
fn clients_without_a_certificate_of_this_ca_cannot_connect() {
    let lab = Lab::start("mtls", false);
    // Positive control: the same settings with a valid certificate connect.
    drop(lab.client("agent-arm"));

    // No client certificate (still trusting the router's CA, so only the missing identity can fail it).
    let mut anonymous = lab.client_value("agent-arm");
    let tls = anonymous["transport"]["link"]["tls"].as_object_mut().unwrap();
    tls.remove("connect_certificate");
    tls.remove("connect_private_key");
    tls.insert("enable_mtls".into(), json!(false));
    let err = open(security::to_zenoh_config(&anonymous).unwrap()).err();
    assert!(err.is_some(), "a client without a certificate connected");

    // A well-formed `agent-arm` certificate from another CA.
    let foreign = tempfile::tempdir().unwrap();
    issue_certs(foreign.path());
    let mut forged = lab.client_value("agent-arm");
    let f = |name: &str| foreign.path().join(name).to_string_lossy().into_owned();
    forged["transport"]["link"]["tls"]["connect_certificate"] = json!(f("agent-arm.pem"));
    forged["transport"]["link"]["tls"]["connect_private_key"] = json!(f("agent-arm-key.pem"));
    let err = open(security::to_zenoh_config(&forged).unwrap()).err();
    assert!(err.is_some(), "a certificate from another CA was accepted");

    // Plain TCP to the TLS port.
    let mut plain = zenoh::Config::default();
    plain.insert_json5("mode", r#""client""#).unwrap();
    plain.insert_json5("connect/endpoints", &format!(r#"["tcp/127.0.0.1:{}"]"#, lab.port)).unwrap();
    plain.insert_json5("scouting/multicast/enabled", "false").unwrap();
    plain.insert_json5("transport/unicast/open_timeout", "3000").unwrap();
    assert!(open(plain).is_err(), "plain tcp reached the TLS listener");
}

#[test]
fn a_transport_without_a_certificate_identity_gets_nothing_from_the_router() {
    // A router that (by mistake) also listens on plain TCP: the ACL still denies by default.
    let lab = Lab::start("default-deny", true);
    let tcp_port = lab.tcp_port.expect("a plain TCP listener");
    let k = &lab.keys;
    let coordinator = lab.client("coordinator");
    let agent_arm = lab.client("agent-arm");
    let mut config = zenoh::Config::default();
    config.insert_json5("mode", r#""client""#).unwrap();
    config.insert_json5("connect/endpoints", &format!(r#"["tcp/127.0.0.1:{tcp_port}"]"#)).unwrap();
    config.insert_json5("scouting/multicast/enabled", "false").unwrap();
    let anonymous = open(config).expect("the plain tcp listener accepts the session");
    assert!(anonymous.info().routers_zid().wait().next().is_some(), "anonymous client is not connected");
    std::thread::sleep(Duration::from_millis(100));

    let (_a, arm_latent) = subscribe(&agent_arm, &k.latent());
    let (_b, anonymous_latent) = subscribe(&anonymous, &k.latent());
    let puts = [(&coordinator, k.latent(), b"latent".as_slice()), (&anonymous, k.latent(), b"anonymous latent")];
    assert!(keep_putting(&puts, || arm_latent.count(b"latent") >= ENOUGH), "z_t did not reach agent-arm");
    assert_eq!(arm_latent.count(b"anonymous latent"), 0, "an unauthenticated put reached agent-arm");
    // (Its own puts reach its own subscriber inside its session; the coordinator's must not.)
    assert_eq!(anonymous_latent.count(b"latent"), 0, "an unauthenticated client read z_t");
}

fn node_config(dir: &Path, robot: &str, role: &str) -> FalconConfig {
    let zenoh = falcon_common::config::ZenohConfig {
        mode: ZenohMode::Client,
        config_file: Some(dir.join("zenoh").join(format!("{role}.json5"))),
        ..Default::default()
    };
    FalconConfig { robot: robot.to_string(), zenoh, ..Default::default() }
}

fn wait_for(limit: Duration, mut ok: impl FnMut() -> bool) -> bool {
    let start = Instant::now();
    while start.elapsed() < limit {
        if ok() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    ok()
}

#[test]
fn falcon_nodes_keep_their_plumbing_through_the_secure_router() {
    // The written files, as a deployment uses them: router.json5 for the router, ROLE.json5 through
    // `zenoh.config_file` for each program's Node.
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let mut args = CertsArgs::for_dir(dir.path());
    args.zenoh.router_listen = vec![format!("127.0.0.1:{port}")];
    args.zenoh.router_connect = vec![format!("127.0.0.1:{port}")];
    certs::issue(&args).unwrap();
    security::write_zenoh_configs(dir.path(), &args.roles, &args.zenoh, false).unwrap();
    let _router = open(zenoh::Config::from_file(dir.path().join("zenoh/router.json5")).unwrap()).unwrap();
    let name = robot_name("nodes");
    nodes_keep_their_plumbing(&name, |role| {
        Node::open(&node_config(dir.path(), &name, role.name()), role, Clock::Wall).unwrap()
    });
}

#[test]
fn falcon_nodes_keep_their_plumbing_with_per_role_passwords() {
    // As the `local` profile runs: one FALCON config for every program, `zenoh.config_file` naming
    // `{role}`, so each Node authenticates as its own role.
    let dir = tempfile::tempdir().unwrap();
    credentials::write(dir.path(), &Templates::local(), false).unwrap();
    let port = free_port();
    let mut router = read_json5(&dir.path().join(credentials::ROUTER_FILE));
    router["listen"]["endpoints"] = json!([format!("tcp/127.0.0.1:{port}")]);
    let _router = open(security::to_zenoh_config(&router).unwrap()).unwrap();
    let name = robot_name("nodes-usrpwd");
    let zenoh = falcon_common::config::ZenohConfig {
        mode: ZenohMode::Client,
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        config_file: Some(dir.path().join("{role}.json5")),
        ..Default::default()
    };
    let config = FalconConfig { robot: name.clone(), zenoh, ..Default::default() };
    nodes_keep_their_plumbing(&name, |role| Node::open(&config, role, Clock::Wall).unwrap());
}

/// `falcon status`, liveliness and typed traffic between the nodes `node` opens, through a secured router.
fn nodes_keep_their_plumbing(name: &str, node: impl Fn(Role) -> Node) {
    let keys = Keys::new(name).unwrap();
    let coordinator = node(Role::Coordinator);
    let agent_arm = node(Role::AgentArm);
    let agent_base = node(Role::AgentBase);
    let _sim = node(Role::Simulator);
    let _recorder = node(Role::Recorder);
    let tool = node(Role::Tool);

    // `falcon status`: every program answers its introspection query.
    let expected = ["agent-arm", "agent-base", "coordinator", "recorder", "sim"];
    let mut seen = Vec::new();
    let all_answered = wait_for(Duration::from_secs(10), || {
        let reports = tool.query_introspection(Duration::from_millis(500)).unwrap();
        seen = reports.iter().map(|r| r.role.clone()).collect();
        expected.iter().all(|role| seen.contains(&role.to_string()))
    });
    assert!(all_answered, "introspection answered only by {seen:?}");

    // Liveliness tokens are visible to an observer.
    let alive = wait_for(Duration::from_secs(5), || {
        let replies =
            tool.session().liveliness().get(keys.alive_any()).timeout(Duration::from_millis(500)).wait().unwrap();
        let mut tokens = Vec::new();
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result() {
                tokens.push(sample.key_expr().to_string());
            }
        }
        [Role::Coordinator, Role::AgentArm, Role::AgentBase].iter().all(|&r| tokens.contains(&keys.alive(r)))
    });
    assert!(alive, "liveliness tokens not visible");

    // Typed traffic: z_t to both agents, estop from the operator tool to both agents.
    let (arm_latent, _s1) = agent_arm.subscribe_latest::<Latent>(keys.latent()).unwrap();
    let (base_latent, _s2) = agent_base.subscribe_latest::<Latent>(keys.latent()).unwrap();
    let (arm_estop, _s3) = agent_arm.subscribe_latest::<EStop>(keys.estop()).unwrap();
    let (base_estop, _s4) = agent_base.subscribe_latest::<EStop>(keys.estop()).unwrap();
    let latent_pub = coordinator.publisher::<Latent>(keys.latent()).unwrap();
    let estop_pub = tool.publisher::<EStop>(keys.estop()).unwrap();
    let latent = Latent {
        seq: 1,
        stamp_ns: 1,
        task_id: "t1".into(),
        model_hash: "test".into(),
        h: vec![0.0; LATENT_DIM],
        rho: vec![1.0],
        progress: 0.0,
    };
    let estop = EStop { stamp_ns: 1, engaged: true, source: "test".into(), reason: "security test".into() };
    let delivered = wait_for(Duration::from_secs(10), || {
        latent_pub.put(&latent).unwrap();
        estop_pub.put(&estop).unwrap();
        // Several, not one: a declared publisher that is never told of its subscribers sends only its first.
        [arm_latent.updates(), base_latent.updates(), arm_estop.updates(), base_estop.updates()]
            .iter()
            .all(|&n| n >= ENOUGH as u64)
    });
    assert!(
        delivered,
        "latent {}/{} estop {}/{}",
        arm_latent.updates(),
        base_latent.updates(),
        arm_estop.updates(),
        base_estop.updates()
    );
}

/// Kills the child when dropped, so a failing assertion never leaves a router running.
struct Reaper(Child);

impl Drop for Reaper {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn falcon(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_falcon")).args(args).output().expect("running falcon")
}

fn common_name(pem_path: &Path) -> (String, String) {
    let text = std::fs::read(pem_path).unwrap();
    let (_, pem) = x509_parser::pem::parse_x509_pem(&text).unwrap();
    let cert = pem.parse_x509().unwrap();
    let cn = |name: &x509_parser::x509::X509Name| {
        name.iter_common_name().next().and_then(|c| c.as_str().ok()).unwrap_or_default().to_string()
    };
    (cn(cert.subject()), cn(cert.issuer()))
}

fn subject_alt_names(pem_path: &Path) -> Vec<String> {
    use x509_parser::extensions::GeneralName;
    let text = std::fs::read(pem_path).unwrap();
    let (_, pem) = x509_parser::pem::parse_x509_pem(&text).unwrap();
    let cert = pem.parse_x509().unwrap();
    let san = cert.subject_alternative_name().unwrap().expect("a SAN extension");
    san.value
        .general_names
        .iter()
        .map(|n| match n {
            GeneralName::DNSName(d) => d.to_string(),
            GeneralName::IPAddress(b) if b.len() == 4 => std::net::Ipv4Addr::new(b[0], b[1], b[2], b[3]).to_string(),
            other => format!("{other:?}"),
        })
        .collect()
}

fn mode(path: &Path) -> u32 {
    use std::os::unix::fs::PermissionsExt;
    std::fs::metadata(path).unwrap().permissions().mode() & 0o777
}

#[test]
fn falcon_certs_issues_refuses_to_overwrite_and_rotates_one_role() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().to_str().unwrap();
    let first = falcon(&["certs", "--out", out, "--san", "robot.local,10.0.0.2", "--zenoh-configs"]);
    assert!(first.status.success(), "{}", String::from_utf8_lossy(&first.stderr));
    for identity in known_identities() {
        let (cn, issuer) = common_name(&dir.path().join(format!("{identity}.pem")));
        assert_eq!(cn, identity);
        assert_eq!(issuer, "FALCON deployment CA");
        assert_eq!(mode(&dir.path().join(format!("{identity}-key.pem"))), 0o600, "{identity} key mode");
        let json5 = dir.path().join("zenoh").join(format!("{identity}.json5"));
        zenoh::Config::from_file(&json5).unwrap_or_else(|e| panic!("{}: {e}", json5.display()));
    }
    assert_eq!(mode(&dir.path().join("ca-key.pem")), 0o600);
    let mut names = subject_alt_names(&dir.path().join("router.pem"));
    names.sort();
    assert_eq!(names, ["10.0.0.2", "127.0.0.1", "localhost", "robot.local"]);

    let again = falcon(&["certs", "--out", out]);
    assert!(!again.status.success(), "overwrote existing certificates");
    assert!(String::from_utf8_lossy(&again.stderr).contains("--force"), "{}", String::from_utf8_lossy(&again.stderr));

    // Rotation: re-issue one leaf under the same CA; nothing else changes.
    let read = |name: &str| std::fs::read(dir.path().join(name)).unwrap();
    let (ca, arm, coordinator) = (read("ca.pem"), read("agent-arm.pem"), read("coordinator.pem"));
    let rotate = falcon(&["certs", "--out", out, "--roles", "agent-arm", "--force"]);
    assert!(rotate.status.success(), "{}", String::from_utf8_lossy(&rotate.stderr));
    assert_eq!(read("ca.pem"), ca, "rotation replaced the CA");
    assert_eq!(read("coordinator.pem"), coordinator, "rotation touched another role");
    assert_ne!(read("agent-arm.pem"), arm, "agent-arm was not re-issued");
    assert_eq!(common_name(&dir.path().join("agent-arm.pem")).0, "agent-arm");

    // A new CA must re-issue every leaf in the directory, or the others would silently stop being trusted.
    let partial = falcon(&["certs", "--out", out, "--roles", "agent-arm", "--new-ca", "--force"]);
    assert!(!partial.status.success(), "a new CA left the other leaves signed by the old one");
    assert!(String::from_utf8_lossy(&partial.stderr).contains("--new-ca"));
    assert_eq!(read("ca.pem"), ca, "a refused --new-ca still replaced the CA");
    let renewed = falcon(&["certs", "--out", out, "--new-ca", "--force"]);
    assert!(renewed.status.success(), "{}", String::from_utf8_lossy(&renewed.stderr));
    assert_ne!(read("ca.pem"), ca, "--new-ca kept the old CA");

    for (args, field) in [
        (vec!["--roles", "agent-leg"], "--roles"),
        (vec!["--san", "not a name"], "--san"),
        (vec!["--days", "0"], "--days"),
        (vec!["--zenoh-configs", "--router-connect", "tcp/robot:7447"], "--router-connect"),
    ] {
        let bad_dir = tempfile::tempdir().unwrap();
        let mut argv = vec!["certs", "--out", bad_dir.path().to_str().unwrap()];
        argv.extend(args);
        let result = falcon(&argv);
        let stderr = String::from_utf8_lossy(&result.stderr);
        assert!(!result.status.success() && stderr.contains(field), "{argv:?}: {stderr}");
    }
}

#[test]
fn falcon_router_serves_the_generated_secure_config() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let mut args = CertsArgs::for_dir(dir.path());
    args.zenoh.router_listen = vec![format!("127.0.0.1:{port}")];
    args.zenoh.router_connect = vec![format!("127.0.0.1:{port}")];
    certs::issue(&args).unwrap();
    security::write_zenoh_configs(dir.path(), &args.roles, &args.zenoh, false).unwrap();
    // `falcon router` fills in a plain tcp listener when zenoh.listen is empty, so the FALCON config names
    // the TLS endpoint too (docs/deployment-security.md says so).
    let toml = format!(
        "[zenoh]\nmode = \"router\"\nlisten = [\"tls/127.0.0.1:{port}\"]\nconfig_file = \"{}\"\n",
        dir.path().join("zenoh/router.json5").display()
    );
    let toml_path: PathBuf = dir.path().join("router.toml");
    std::fs::write(&toml_path, toml).unwrap();
    let _router = Reaper(
        Command::new(env!("CARGO_BIN_EXE_falcon"))
            .args(["--config", toml_path.to_str().unwrap(), "router"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );

    let client = |role: &str| {
        let config = zenoh::Config::from_file(dir.path().join(format!("zenoh/{role}.json5"))).unwrap();
        let mut last = None;
        // The router process needs a moment to come up.
        for _ in 0..100 {
            match open(config.clone()) {
                Ok(s) => return s,
                Err(e) => last = Some(e),
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        panic!("{role} could not reach `falcon router`: {last:?}");
    };
    let keys = robot("cli-router");
    let coordinator = client("coordinator");
    let agent_arm = client("agent-arm");
    let agent_base = client("agent-base");
    std::thread::sleep(Duration::from_millis(100));
    let (_s, arm_latent) = subscribe(&agent_arm, &keys.latent());
    let puts = [(&coordinator, keys.latent(), b"latent".as_slice()), (&agent_base, keys.latent(), b"impostor latent")];
    assert!(keep_putting(&puts, || arm_latent.count(b"latent") >= ENOUGH), "z_t did not cross `falcon router`");
    assert_eq!(arm_latent.count(b"impostor latent"), 0, "agent-base published z_t through `falcon router`");
}

#[test]
fn shipped_templates_parse_and_carry_the_generated_access_control() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let router = zenoh::Config::from_file(root.join("config/zenoh/secure-router.json5")).unwrap();
    let client = zenoh::Config::from_file(root.join("config/zenoh/secure-client.json5")).unwrap();
    let template_acl: Value = serde_json::from_str(&router.get_json("access_control").unwrap()).unwrap();
    let generated = security::to_zenoh_config(
        &security::router_config(
            Path::new("/etc/falcon/certs"),
            &["0.0.0.0:7447".into()],
            &[],
            &known_identities(),
            &AclScope::AllRobots,
        )
        .unwrap(),
    )
    .unwrap();
    let generated_acl: Value = serde_json::from_str(&generated.get_json("access_control").unwrap()).unwrap();
    // (Not assert_eq: the two values are a few hundred lines each.)
    assert!(
        template_acl == generated_acl,
        "config/zenoh/secure-router.json5 has drifted from the generator: regenerate it with \
         `falcon certs --out DIR --zenoh-configs --cert-path /etc/falcon/certs`"
    );
    assert_eq!(client.get_json("transport/link/tls/enable_mtls").unwrap(), "true");
    assert_eq!(router.get_json("transport/link/tls/enable_mtls").unwrap(), "true");
}
