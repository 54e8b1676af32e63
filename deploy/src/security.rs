//! Secured Zenoh configs: TLS with mutual authentication on every link, and on the router an access-control
//! list (Zenoh 1.x `access_control`) that lets each certificate identity touch exactly the keys its program uses.
//!
//! The router is the enforcement point: Zenoh's ACL filters messages per transport (face) of the router, by the
//! identity the other side proved: the Common Name of its certificate here, or its user name in the one-machine
//! flavour ([`crate::credentials`]); both flavours get the same rules from [`access_control`]. So every program
//! runs in `client` mode through the router (clients never accept connections of their own) and the router
//! denies by default.
//!
//! The key table ([`grants`]) is built from [`Keys`] and mirrors what each program declares through its
//! `Node` (its introspection report): change a program's keys and this table must follow.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use falcon_common::msg::Camera;
use falcon_common::{Keys, Role};
use serde_json::{json, Value};

use crate::certs::{role_of, ROUTER};

/// Options for the generated Zenoh configs (`falcon certs --zenoh-configs`).
#[derive(Debug, Clone, clap::Args)]
pub struct ZenohConfigArgs {
    /// Where the router listens, HOST:PORT or tls/HOST:PORT (repeatable).
    #[arg(long = "router-listen", default_value = "0.0.0.0:7447")]
    pub router_listen: Vec<String>,
    /// Where clients reach the router, HOST:PORT or tls/HOST:PORT (repeatable). The host must be one of the
    /// router certificate's names (localhost, 127.0.0.1 or a --san).
    #[arg(long = "router-connect", default_value = "localhost:7447")]
    pub router_connect: Vec<String>,
    /// The directory the certificates will be in on each host, as written into the json5 files
    /// (default: --out, made absolute).
    #[arg(long)]
    pub cert_path: Option<PathBuf>,
    /// Restrict the access control to one robot namespace (default: every robot, `falcon/*/...`).
    #[arg(long)]
    pub acl_robot: Option<String>,
}

/// Which robot namespaces the access control covers.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum AclScope {
    /// `falcon/*/...`: one router serving any number of robots, each key granted under every namespace.
    AllRobots,
    /// `falcon/{robot}/...` only: everything else is denied.
    Robot(String),
}

impl AclScope {
    pub fn from_option(robot: Option<&str>) -> anyhow::Result<Self> {
        match robot {
            None => Ok(AclScope::AllRobots),
            Some(r) => {
                Keys::new(r).map_err(|e| anyhow::anyhow!("--acl-robot: {e}"))?;
                Ok(AclScope::Robot(r.to_string()))
            }
        }
    }

    /// Keys for the scope's robot (a placeholder namespace for every robot), turned into patterns by [`pattern`].
    fn keys(&self) -> Keys {
        match self {
            AclScope::Robot(r) => Keys::new(r).expect("validated robot name"),
            AclScope::AllRobots => Keys::new(PLACEHOLDER).expect("valid placeholder"),
        }
    }

    /// A key built by [`Keys`] (the one place that spells them) as the ACL pattern of this scope: for every
    /// robot, the namespace chunk becomes `*`.
    fn pattern(&self, key: String) -> String {
        match self {
            AclScope::Robot(_) => key,
            AclScope::AllRobots => {
                let rest = key.strip_prefix(&format!("falcon/{PLACEHOLDER}/")).expect("every key is namespaced");
                format!("falcon/*/{rest}")
            }
        }
    }

    fn key(&self, make: impl Fn(&Keys) -> String) -> String {
        self.pattern(make(&self.keys()))
    }
}

const PLACEHOLDER: &str = "any-robot";

/// The data keys one identity may write (put) and read (subscribe to), on top of the node plumbing every
/// program has (its own liveliness token and introspection queryable, the simulated clock).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Grants {
    pub publishes: Vec<String>,
    pub subscribes: Vec<String>,
}

/// What each program declares (see each program's `Node` calls; the isolation test in tests/multiprocess.rs
/// checks the agents' side of it).
pub fn grants(role: Role, scope: &AclScope) -> Grants {
    let k = |f: &dyn Fn(&Keys) -> String| scope.key(f);
    let cam = |c: Camera| k(&move |keys: &Keys| keys.camera(c));
    // A side's program (agent, or teleop replacing it) also reports its status and, when an operator takes it
    // over or hands it back, says so on its own episode key.
    let arm_commands =
        vec![k(&|x| x.arm_target()), k(&|x| x.arm_joint_cmd()), k(&|x| x.arm_status()), k(&|x| x.arm_episode())];
    let base_commands =
        vec![k(&|x| x.base_cmd()), k(&|x| x.base_joint_cmd()), k(&|x| x.base_status()), k(&|x| x.base_episode())];
    // Each agent: z_t, its own state and cameras, estop, and the episode key (a reset re-seeds its driver).
    let side_inputs = |state: String, own: Camera| {
        vec![k(&|x| x.latent()), state, k(&|x| x.estop()), k(&|x| x.episode()), cam(own), cam(Camera::Body)]
    };
    let with = |mut keys: Vec<String>, more: String| {
        keys.push(more);
        keys
    };
    // ... and hears the side's operator (`falcon teleop`), who may take the side over.
    let arm_inputs = with(side_inputs(k(&|x| x.arm_state()), Camera::Wrist), k(&|x| x.arm_operator()));
    let base_inputs = with(side_inputs(k(&|x| x.base_state()), Camera::Head), k(&|x| x.base_operator()));
    let (publishes, mut subscribes) = match role {
        Role::Coordinator => (
            vec![k(&|x| x.latent())],
            Camera::ALL.iter().map(|&c| cam(c)).chain([k(&|x| x.arm_state()), k(&|x| x.base_state())]).collect(),
        ),
        Role::AgentArm => (arm_commands, arm_inputs),
        // Teleop drives the same side through the same driver (replacing its agent), or sends its operator's
        // input to the side's agent and watches the side's status (`falcon teleop`); its operator may engage
        // estop.
        Role::TeleopArm => (
            arm_commands.into_iter().chain([k(&|x| x.estop()), k(&|x| x.arm_operator())]).collect(),
            with(arm_inputs, k(&|x| x.arm_status())),
        ),
        Role::AgentBase => (base_commands, base_inputs),
        Role::TeleopBase => (
            base_commands.into_iter().chain([k(&|x| x.estop()), k(&|x| x.base_operator())]).collect(),
            with(base_inputs, k(&|x| x.base_status())),
        ),
        // The simulator stands in for the robot's drivers: it writes sensors and executes the commands.
        Role::Simulator => (
            [k(&|x| x.arm_state()), k(&|x| x.base_state()), k(&|x| x.episode()), k(&|x| x.clock())]
                .into_iter()
                .chain(Camera::ALL.iter().map(|&c| cam(c)))
                .collect(),
            vec![k(&|x| x.base_cmd()), k(&|x| x.base_joint_cmd()), k(&|x| x.arm_joint_cmd()), k(&|x| x.estop())],
        ),
        Role::Recorder => (vec![], scope_all_data_keys(scope)),
        // The operator CLI: `falcon estop` writes estop, `falcon demo` follows episodes.
        Role::Tool => (vec![k(&|x| x.estop())], vec![k(&|x| x.episode())]),
    };
    // Any program may run on simulated time (clock.source = "sim").
    let clock = k(&|x| x.clock());
    if !subscribes.contains(&clock) && role != Role::Simulator {
        subscribes.push(clock);
    }
    Grants { publishes, subscribes }
}

fn scope_all_data_keys(scope: &AclScope) -> Vec<String> {
    scope.keys().data_keys().into_iter().map(|key| scope.pattern(key)).collect()
}

/// How the router learns a link's identity; the access control's rules are the same for both.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IdentityProof {
    /// The Common Name of the certificate the client presented over mTLS (`falcon certs`).
    CertCommonName,
    /// The user name the client authenticated with (Zenoh `usrpwd`, `falcon credentials`).
    Username,
}

impl IdentityProof {
    fn subject(self, identity: &str) -> Value {
        match self {
            IdentityProof::CertCommonName => json!({ "id": identity, "cert_common_names": [identity] }),
            IdentityProof::Username => json!({ "id": identity, "usernames": [identity] }),
        }
    }
}

fn rule(id: String, messages: &[&str], flow: &str, key_exprs: Vec<String>) -> Value {
    json!({ "id": id, "messages": messages, "flows": [flow], "permission": "allow", "key_exprs": key_exprs })
}

/// The router's `access_control` section: deny by default, then per identity (its subject matched the way
/// `proof` says: certificate CN or user name):
/// - put on its [`grants`] publishes (ingress), and learn who subscribes to them (egress declare_subscriber);
/// - subscribe to its grants' subscribes (ingress declare_subscriber) and receive them (egress put);
/// - its own liveliness token `alive/{role}` and introspection queryable `introspect/{role}` (answering the
///   queries that reach it); everyone may watch liveliness; only `tool` may query introspection;
/// - `router` (other routers of a mesh) may do everything.
pub fn access_control(identities: &[&str], scope: &AclScope, proof: IdentityProof) -> Value {
    let k = |f: &dyn Fn(&Keys) -> String| scope.key(f);
    let mut rules = Vec::new();
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    let introspect_any = k(&|x| x.introspect_any());
    let alive_any = k(&|x| x.alive_any());
    for &identity in identities {
        subjects.push(proof.subject(identity));
        let mut ids = Vec::new();
        let mut add = |rule_value: Value| {
            ids.push(rule_value["id"].clone());
            rules.push(rule_value);
        };
        let Some(role) = role_of(identity) else {
            // The router identity: router-to-router links of a multi-router deployment carry everything.
            let all = [
                "put",
                "delete",
                "declare_subscriber",
                "query",
                "reply",
                "declare_queryable",
                "liveliness_token",
                "liveliness_query",
                "declare_liveliness_subscriber",
            ];
            add(rule(format!("{identity}-ingress"), &all, "ingress", vec!["**".into()]));
            add(rule(format!("{identity}-egress"), &all, "egress", vec!["**".into()]));
            policies.push(json!({ "id": identity, "rules": ids, "subjects": [identity] }));
            continue;
        };
        let g = grants(role, scope);
        if !g.publishes.is_empty() {
            add(rule(format!("{identity}-put"), &["put"], "ingress", g.publishes.clone()));
            // A declared publisher sends only while it knows of a matching subscriber (write-side filtering:
            // the router answers its interest with the subscribers' declarations), so those must reach it.
            add(rule(format!("{identity}-put-matching"), &["declare_subscriber"], "egress", g.publishes));
        }
        if !g.subscribes.is_empty() {
            add(rule(format!("{identity}-subscribe"), &["declare_subscriber"], "ingress", g.subscribes.clone()));
            add(rule(format!("{identity}-deliver"), &["put"], "egress", g.subscribes));
        }
        add(rule(format!("{identity}-liveliness"), &["liveliness_token"], "ingress", vec![k(&|x| x.alive(role))]));
        add(rule(
            format!("{identity}-watch-liveliness"),
            &["declare_liveliness_subscriber", "liveliness_query"],
            "ingress",
            vec![alive_any.clone()],
        ));
        add(rule(format!("{identity}-see-liveliness"), &["liveliness_token"], "egress", vec![alive_any.clone()]));
        add(rule(
            format!("{identity}-introspection"),
            &["declare_queryable", "reply"],
            "ingress",
            vec![k(&|x| x.introspect(role))],
        ));
        // The router forwards the querier's key (`introspect/*`), not the queryable's, so that is what must
        // be allowed out to every program.
        add(rule(format!("{identity}-introspection-queries"), &["query"], "egress", vec![introspect_any.clone()]));
        if role == Role::Tool {
            add(rule(format!("{identity}-query"), &["query"], "ingress", vec![introspect_any.clone()]));
            add(rule(
                format!("{identity}-query-answers"),
                &["reply", "declare_queryable"],
                "egress",
                vec![introspect_any.clone()],
            ));
        }
        policies.push(json!({ "id": identity, "rules": ids, "subjects": [identity] }));
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

/// `tls/HOST:PORT` from `HOST:PORT` or `tls/HOST:PORT`; other protocols are refused (they would bypass TLS).
pub fn tls_endpoint(field: &str, spec: &str) -> anyhow::Result<String> {
    let spec = spec.trim();
    let address = match spec.split_once('/') {
        None => spec,
        Some(("tls", rest)) => rest,
        Some((proto, _)) => bail!("{field} `{spec}`: only tls/ endpoints are secured, not {proto}/"),
    };
    let Some((host, port)) = address.rsplit_once(':') else {
        bail!("{field} `{spec}`: expected HOST:PORT");
    };
    let port_ok = port.parse::<u16>().is_ok_and(|p| p > 0);
    if host.is_empty() || host.contains('/') || !port_ok {
        bail!("{field} `{spec}`: expected HOST:PORT with a port in 1..=65535");
    }
    Ok(format!("tls/{host}:{port}"))
}

fn tls_endpoints(field: &str, specs: &[String]) -> anyhow::Result<Vec<String>> {
    if specs.is_empty() {
        bail!("{field}: name at least one endpoint");
    }
    specs.iter().map(|s| tls_endpoint(field, s)).collect()
}

fn path_str(p: PathBuf) -> String {
    p.to_string_lossy().into_owned()
}

/// TLS link settings for an identity whose files are `cert_dir/{ca,IDENTITY,IDENTITY-key}.pem`.
fn tls_section(cert_dir: &Path, identity: &str, listens: bool) -> Value {
    let cert = path_str(cert_dir.join(format!("{identity}.pem")));
    let key = path_str(cert_dir.join(format!("{identity}-key.pem")));
    let mut tls = json!({
        "root_ca_certificate": path_str(cert_dir.join("ca.pem")),
        "connect_certificate": cert,
        "connect_private_key": key,
        "enable_mtls": true,
        "verify_name_on_connect": true,
    });
    if listens {
        tls["listen_certificate"] = json!(cert);
        tls["listen_private_key"] = json!(key);
        // With mTLS the router knows each client's certificate, so it can drop a link when that expires.
        tls["close_link_on_expiration"] = json!(true);
    }
    tls
}

/// The router's config: TLS-only listeners with mTLS, and the access control for `identities`.
/// `connect` names other routers (a mesh); usually empty.
pub fn router_config(
    cert_dir: &Path,
    listen: &[String],
    connect: &[String],
    identities: &[&str],
    scope: &AclScope,
) -> anyhow::Result<Value> {
    let listen = tls_endpoints("--router-listen", listen)?;
    let connect = connect.iter().map(|s| tls_endpoint("router connect", s)).collect::<anyhow::Result<Vec<_>>>()?;
    Ok(json!({
        "mode": "router",
        "listen": { "endpoints": listen },
        "connect": { "endpoints": connect },
        "scouting": { "multicast": { "enabled": false } },
        "transport": { "link": { "tls": tls_section(cert_dir, ROUTER, true) } },
        "access_control": access_control(identities, scope, IdentityProof::CertCommonName),
    }))
}

/// A program's config: client mode through the router over mTLS, listening on nothing (so even if the FALCON
/// config says `peer`, no unauthenticated listener opens on the program's host).
pub fn client_config(cert_dir: &Path, identity: &str, connect: &[String]) -> anyhow::Result<Value> {
    if role_of(identity).is_none() {
        bail!("client config for `{identity}`: not a program role");
    }
    let connect = tls_endpoints("--router-connect", connect)?;
    Ok(json!({
        "mode": "client",
        "connect": { "endpoints": connect },
        "listen": { "endpoints": [] },
        "scouting": { "multicast": { "enabled": false } },
        "transport": { "link": { "tls": tls_section(cert_dir, identity, false) } },
    }))
}

/// Parses a generated config the way Zenoh will (`zenoh.config_file` goes through `Config::from_file`).
pub fn to_zenoh_config(value: &Value) -> anyhow::Result<zenoh::Config> {
    zenoh::Config::from_json5(&value.to_string())
        .map_err(|e| anyhow::anyhow!("zenoh refuses the generated config: {e}"))
}

/// Writes `out/zenoh/router.json5` (when `router` is among `identities`) and `out/zenoh/ROLE.json5` for each
/// program role, each checked by Zenoh's own parser first. The router's ACL covers every known identity, so
/// certificates issued later for other roles work without regenerating it.
pub fn write_zenoh_configs(
    out: &Path,
    identities: &[String],
    args: &ZenohConfigArgs,
    force: bool,
) -> anyhow::Result<Vec<PathBuf>> {
    let cert_dir = match &args.cert_path {
        Some(p) => p.clone(),
        None => std::path::absolute(out).with_context(|| format!("resolving {}", out.display()))?,
    };
    let scope = AclScope::from_option(args.acl_robot.as_deref())?;
    let known = crate::certs::known_identities();
    let mut files = Vec::new();
    for identity in identities {
        let (value, what) = if identity == ROUTER {
            (router_config(&cert_dir, &args.router_listen, &[], &known, &scope)?, "router: mTLS listener and ACL")
        } else {
            (client_config(&cert_dir, identity, &args.router_connect)?, "client through the router over mTLS")
        };
        to_zenoh_config(&value).with_context(|| format!("config for {identity}"))?;
        let text = format!(
            "// FALCON Zenoh config for `{identity}` ({what}), written by `falcon certs --zenoh-configs`.\n\
             // Point `zenoh.config_file` at it; see docs/deployment-security.md.\n{}\n",
            serde_json::to_string_pretty(&value)?
        );
        files.push((out.join("zenoh").join(format!("{identity}.json5")), text));
    }
    if !force {
        if let Some((p, _)) = files.iter().find(|(p, _)| p.exists()) {
            bail!("refusing to overwrite {} (pass --force to replace it)", p.display());
        }
    }
    std::fs::create_dir_all(out.join("zenoh")).with_context(|| format!("creating {}/zenoh", out.display()))?;
    for (path, text) in &files {
        std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(files.into_iter().map(|(p, _)| p).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rules_allowing<'a>(acl: &'a Value, message: &str, flow: &str, key: &str) -> Vec<&'a str> {
        acl["rules"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|r| {
                r["messages"].as_array().unwrap().iter().any(|m| m == message)
                    && r["flows"].as_array().unwrap().iter().any(|f| f == flow)
                    && r["key_exprs"].as_array().unwrap().iter().any(|k| k == key || k == "**")
            })
            .map(|r| r["id"].as_str().unwrap())
            .collect()
    }

    #[test]
    fn only_the_coordinator_and_routers_may_put_the_latent() {
        let known = crate::certs::known_identities();
        let acl = access_control(&known, &AclScope::AllRobots, IdentityProof::CertCommonName);
        let mut ids = rules_allowing(&acl, "put", "ingress", "falcon/*/latent");
        ids.sort();
        assert_eq!(ids, ["coordinator-put", "router-ingress"]);
        let mut arm = rules_allowing(&acl, "put", "ingress", "falcon/*/arm/joint_cmd");
        arm.sort();
        assert_eq!(arm, ["agent-arm-put", "router-ingress", "teleop-arm-put"]);
        let mut base = rules_allowing(&acl, "put", "ingress", "falcon/*/base/cmd");
        base.sort();
        assert_eq!(base, ["agent-base-put", "router-ingress", "teleop-base-put"]);
    }

    #[test]
    fn both_identity_proofs_get_the_same_rules() {
        let known = crate::certs::known_identities();
        let tls = access_control(&known, &AclScope::AllRobots, IdentityProof::CertCommonName);
        let usrpwd = access_control(&known, &AclScope::AllRobots, IdentityProof::Username);
        assert_eq!(tls["rules"], usrpwd["rules"]);
        assert_eq!(tls["policies"], usrpwd["policies"]);
        assert_eq!(tls["subjects"][0], json!({ "id": "coordinator", "cert_common_names": ["coordinator"] }));
        assert_eq!(usrpwd["subjects"][0], json!({ "id": "coordinator", "usernames": ["coordinator"] }));
    }

    #[test]
    fn one_robot_scope_names_that_robot() {
        let g = grants(Role::Coordinator, &AclScope::Robot("go2".into()));
        assert_eq!(g.publishes, ["falcon/go2/latent"]);
        assert!(g.subscribes.contains(&"falcon/go2/cam/wrist".to_string()));
        assert!(AclScope::from_option(Some("a/b")).unwrap_err().to_string().contains("--acl-robot"));
    }

    #[test]
    fn endpoints_must_be_tls() {
        assert_eq!(tls_endpoint("f", "10.0.0.2:7447").unwrap(), "tls/10.0.0.2:7447");
        assert_eq!(tls_endpoint("f", "tls/robot:7447").unwrap(), "tls/robot:7447");
        assert!(tls_endpoint("--router-connect", "tcp/robot:7447")
            .unwrap_err()
            .to_string()
            .contains("--router-connect"));
        assert!(tls_endpoint("f", "robot").is_err());
        assert!(tls_endpoint("f", "robot:0").is_err());
    }

    #[test]
    fn generated_configs_are_accepted_by_zenoh() {
        let known = crate::certs::known_identities();
        let dir = Path::new("/etc/falcon/certs");
        let router = router_config(dir, &["0.0.0.0:7447".into()], &[], &known, &AclScope::AllRobots).unwrap();
        to_zenoh_config(&router).unwrap();
        for identity in known.iter().filter(|i| **i != ROUTER) {
            to_zenoh_config(&client_config(dir, identity, &["localhost:7447".into()]).unwrap()).unwrap();
        }
        assert!(client_config(dir, ROUTER, &["localhost:7447".into()]).is_err());
    }
}
