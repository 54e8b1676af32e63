//! One Zenoh identity per role on one machine: user/password authentication (Zenoh `usrpwd`) on a router
//! that applies the same access control as the TLS flavour ([`crate::security::access_control`]), with
//! subjects matched on the user name instead of the certificate's Common Name. Used by the `local` profile
//! (`falcon credentials`, and `falcon up` when the files are missing) and by `falcon demo` (per run).
//!
//! Files in the credentials directory:
//! - `users.txt` (mode 0600): the router's dictionary, `ROLE:PASSWORD` per line;
//! - `router.json5`: the router template, the dictionary's path and the access control;
//! - `ROLE.json5` (mode 0600) per program role: the client template and that role's user and password.
//!
//! The programs find their own file through `zenoh.config_file = "DIR/{role}.json5"` (see
//! `falcon_common::transport::ROLE_PLACEHOLDER`). The passwords are random per machine and never committed.
//! What this protects: on one host, a program (or a bug, or a misconfigured role) can only use the keys of
//! the role it authenticated as. What it does not: another process of the same Unix user can read every
//! file, and plain TCP is not encrypted (the password itself never crosses the wire: Zenoh sends an HMAC of
//! the router's nonce). Across hosts, use TLS (docs/deployment-security.md).

use std::os::unix::fs::DirBuilderExt;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use falcon_common::Role;
use serde_json::{json, Value};

use crate::certs::{program_roles, Output};
use crate::security::{access_control, to_zenoh_config, AclScope, IdentityProof};

/// The router's user/password dictionary in a credentials directory.
pub const USERS_FILE: &str = "users.txt";
/// The router's Zenoh config in a credentials directory.
pub const ROUTER_FILE: &str = "router.json5";
/// Where a profile keeps its generated credentials (git-ignored).
pub const PROFILE_DIR: &str = "credentials";

/// The `local` profile's link settings, the templates when no profile is at hand (`falcon demo`).
const LOCAL_ROUTER_TEMPLATE: &str = include_str!("../profiles/local/router.json5");
const LOCAL_CLIENT_TEMPLATE: &str = include_str!("../profiles/local/client.json5");

/// A role's Zenoh config in a credentials directory.
pub fn client_file(dir: &Path, role: Role) -> PathBuf {
    dir.join(format!("{}.json5", role.name()))
}

#[derive(Debug, Clone, clap::Args)]
pub struct CredentialsArgs {
    /// Deployment profile (a name under deploy/profiles/ or a directory): writes its credentials/ directory,
    /// with the profile's router.json5 and client.json5 as the templates.
    #[arg(long, default_value = "local")]
    pub profile: String,
    /// New passwords for every role (running programs must restart with them); otherwise existing ones are
    /// kept and only the configs are rewritten.
    #[arg(long)]
    pub renew: bool,
}

/// The link settings the generated files start from: everything but identities and access control.
#[derive(Debug, Clone)]
pub struct Templates {
    pub router: Value,
    pub client: Value,
}

impl Templates {
    /// The `local` profile's templates, built into the binary.
    pub fn local() -> Templates {
        let parse =
            |name: &str, text: &str| -> Value { json5::from_str(text).unwrap_or_else(|e| panic!("{name}: {e}")) };
        Templates {
            router: parse("profiles/local/router.json5", LOCAL_ROUTER_TEMPLATE),
            client: parse("profiles/local/client.json5", LOCAL_CLIENT_TEMPLATE),
        }
    }

    /// `PROFILE/router.json5` and `PROFILE/client.json5`.
    pub fn from_profile(profile: &Path) -> anyhow::Result<Templates> {
        let read = |name: &str| -> anyhow::Result<Value> {
            let path = profile.join(name);
            let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
            json5::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
        };
        Ok(Templates { router: read("router.json5")?, client: read("client.json5")? })
    }
}

/// What [`write`] did.
#[derive(Debug)]
pub struct Written {
    pub dir: PathBuf,
    /// False when every role's password was kept from an existing `users.txt`.
    pub new_passwords: bool,
}

/// Writes the credentials directory `dir`: keeps the passwords of an existing `users.txt` that names every
/// program role (unless `renew`), else draws new ones; (re)writes every config, so the access control
/// always follows this build's key table. Each file is checked by Zenoh's own parser before anything is
/// written.
pub fn write(dir: &Path, templates: &Templates, renew: bool) -> anyhow::Result<Written> {
    let roles = program_roles();
    let kept = if renew { None } else { read_users(&dir.join(USERS_FILE), &roles)? };
    let new_passwords = kept.is_none();
    let passwords = kept.unwrap_or_else(|| roles.iter().map(|&r| (r, new_password())).collect());

    let header = "// Generated for FALCON on one machine (`falcon credentials`, `falcon up`, `falcon demo`); \
                  local use only, never commit.\n// See docs/deployment-security.md.\n";
    let mut outputs = Vec::new();
    let users: String = passwords.iter().map(|(r, p)| format!("{}:{p}\n", r.name())).collect();
    outputs.push(Output { path: dir.join(USERS_FILE), contents: users, secret: true });
    let router = router_config(&templates.router, &dir.join(USERS_FILE))?;
    outputs.push(Output {
        path: dir.join(ROUTER_FILE),
        contents: format!("{header}{}\n", serde_json::to_string_pretty(&router)?),
        secret: false,
    });
    for (role, password) in &passwords {
        let client = client_config(&templates.client, *role, password)?;
        outputs.push(Output {
            path: client_file(dir, *role),
            contents: format!("{header}{}\n", serde_json::to_string_pretty(&client)?),
            secret: true,
        });
    }
    std::fs::DirBuilder::new()
        .recursive(true)
        .mode(0o700)
        .create(dir)
        .with_context(|| format!("creating {}", dir.display()))?;
    for o in &outputs {
        o.write()?;
    }
    Ok(Written { dir: dir.to_path_buf(), new_passwords })
}

/// The router: the template, the dictionary of every role's password, and the access control on user names.
pub fn router_config(template: &Value, users_file: &Path) -> anyhow::Result<Value> {
    let mut value = template.clone();
    set(&mut value, &["transport", "auth", "usrpwd"], json!({ "dictionary_file": users_file.to_string_lossy() }))?;
    let identities: Vec<&str> = program_roles().iter().map(|r| r.name()).collect();
    // No `router` identity: on one machine there is no other router to let in.
    set(&mut value, &["access_control"], access_control(&identities, &AclScope::AllRobots, IdentityProof::Username))?;
    to_zenoh_config(&value).context("the router's credentials config")?;
    Ok(value)
}

/// A program: the template with the role's user and password, and no listener of its own (a program left in
/// `peer` mode must not accept links that bypass the router's access control).
pub fn client_config(template: &Value, role: Role, password: &str) -> anyhow::Result<Value> {
    let mut value = template.clone();
    set(&mut value, &["transport", "auth", "usrpwd"], json!({ "user": role.name(), "password": password }))?;
    set(&mut value, &["listen", "endpoints"], json!([]))?;
    to_zenoh_config(&value).with_context(|| format!("the credentials config of {role}"))?;
    Ok(value)
}

/// Sets `value[path...] = new`, creating the objects on the way.
fn set(value: &mut Value, path: &[&str], new: Value) -> anyhow::Result<()> {
    let (last, parents) = path.split_last().expect("a non-empty path");
    let mut at = value;
    for (i, key) in parents.iter().enumerate() {
        let Value::Object(map) = at else { bail!("template: `{}` is not an object", path[..i].join(".")) };
        at = map.entry(key.to_string()).or_insert_with(|| json!({}));
    }
    let Value::Object(map) = at else { bail!("template: `{}` is not an object", parents.join(".")) };
    map.insert(last.to_string(), new);
    Ok(())
}

/// 192 random bits from the thread's CSPRNG (seeded by the OS), as hex.
fn new_password() -> String {
    rand::random::<[u8; 24]>().iter().map(|b| format!("{b:02x}")).collect()
}

/// The passwords of an existing dictionary, when it has one for every role (None: no file, or a role missing).
fn read_users(path: &Path, roles: &[Role]) -> anyhow::Result<Option<Vec<(Role, String)>>> {
    let text = match std::fs::read_to_string(path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    let entry = |role: Role| {
        text.lines().filter_map(|l| l.trim().split_once(':')).find(|(u, _)| *u == role.name()).map(|(_, p)| p)
    };
    let found: Vec<(Role, String)> =
        roles.iter().filter_map(|&r| entry(r).filter(|p| !p.is_empty()).map(|p| (r, p.to_string()))).collect();
    Ok((found.len() == roles.len()).then_some(found))
}

/// A profile's credentials directory, `PROFILE/credentials`.
pub fn profile_credentials(profile: &Path) -> PathBuf {
    profile.join(PROFILE_DIR)
}

/// `falcon credentials`.
pub fn run(args: &CredentialsArgs) -> anyhow::Result<()> {
    let profile = crate::up::profile_dir(&args.profile)?;
    let written = write(&profile_credentials(&profile), &Templates::from_profile(&profile)?, args.renew)?;
    let what = if written.new_passwords { "new passwords" } else { "the existing passwords" };
    println!(
        "per-role Zenoh credentials ({what}) in {}: {USERS_FILE}, {ROUTER_FILE}, ROLE.json5",
        written.dir.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_local_templates_parse_and_carry_no_identity() {
        let t = Templates::local();
        assert_eq!(t.router["mode"], "router");
        assert_eq!(t.client["mode"], "client");
        assert!(t.router.get("access_control").is_none() && t.client["transport"].get("auth").is_none());
    }

    #[test]
    fn passwords_are_kept_unless_renewed_and_a_partial_dictionary_is_replaced() {
        let dir = tempfile::tempdir().unwrap();
        let creds = dir.path().join("credentials");
        assert!(write(&creds, &Templates::local(), false).unwrap().new_passwords);
        let users = std::fs::read_to_string(creds.join(USERS_FILE)).unwrap();
        assert_eq!(users.lines().count(), program_roles().len());
        assert!(!write(&creds, &Templates::local(), false).unwrap().new_passwords);
        assert_eq!(std::fs::read_to_string(creds.join(USERS_FILE)).unwrap(), users);
        assert!(write(&creds, &Templates::local(), true).unwrap().new_passwords);
        assert_ne!(std::fs::read_to_string(creds.join(USERS_FILE)).unwrap(), users);
        std::fs::write(creds.join(USERS_FILE), "agent-arm:x\n").unwrap();
        assert!(write(&creds, &Templates::local(), false).unwrap().new_passwords);
        use std::os::unix::fs::PermissionsExt;
        let mode = |p: PathBuf| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(creds.join(USERS_FILE)), 0o600);
        assert_eq!(mode(client_file(&creds, Role::AgentArm)), 0o600);
        assert_eq!(mode(creds.clone()), 0o700);
    }

    #[test]
    fn each_role_authenticates_as_itself() {
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), &Templates::local(), false).unwrap();
        for role in program_roles() {
            let config = zenoh::Config::from_file(client_file(dir.path(), role)).unwrap();
            assert_eq!(config.get_json("transport/auth/usrpwd/user").unwrap(), format!("\"{}\"", role.name()));
        }
        let router = zenoh::Config::from_file(dir.path().join(ROUTER_FILE)).unwrap();
        assert!(router.get_json("transport/auth/usrpwd/dictionary_file").unwrap().contains(USERS_FILE));
        assert_eq!(router.get_json("access_control/default_permission").unwrap(), "\"deny\"");
    }

    #[test]
    fn a_template_that_is_not_an_object_is_refused_by_field() {
        let bad = Templates { router: json!({ "mode": "router", "transport": 3 }), client: json!({}) };
        let err = write(tempfile::tempdir().unwrap().path(), &bad, false).unwrap_err().to_string();
        assert!(err.contains("`transport` is not an object"), "{err}");
    }
}
