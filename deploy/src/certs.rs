//! `falcon certs`: a private certificate authority and one TLS certificate per FALCON identity.
//!
//! Every leaf's Common Name is the role name (`coordinator`, `agent-arm`, ...): the router's access control
//! matches subjects on it (see [`crate::security`]), so the CN *is* the program's identity on the network.
//! Files: `DIR/ca.pem`, `DIR/ca-key.pem`, and per identity `DIR/ROLE.pem` + `DIR/ROLE-key.pem` (keys mode 0600).
//! An existing CA in DIR is reused, so re-issuing one leaf (rotation) needs no new files on the other hosts.

use std::io::Write;
use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use falcon_common::Role;
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair, KeyUsagePurpose,
};
use time::{Duration, OffsetDateTime};

/// The router's identity (not a program role: it runs no FALCON node logic, only routes).
pub const ROUTER: &str = "router";

/// Every program role that holds an identity of its own on the network. `tool` is the operator CLI
/// (`falcon status`, `falcon estop`).
pub fn program_roles() -> [Role; 8] {
    [
        Role::Coordinator,
        Role::AgentArm,
        Role::AgentBase,
        Role::TeleopArm,
        Role::TeleopBase,
        Role::Simulator,
        Role::Recorder,
        Role::Tool,
    ]
}

/// Every identity a deployment can hold a certificate for: the programs' roles, then the router.
pub fn known_identities() -> Vec<&'static str> {
    program_roles().iter().map(|r| r.name()).chain([ROUTER]).collect()
}

/// The program role a certificate identity stands for (None for the router).
pub fn role_of(identity: &str) -> Option<Role> {
    program_roles().into_iter().find(|r| r.name() == identity)
}

#[derive(Debug, Clone, clap::Parser)]
#[command(name = "falcon certs")]
pub struct CertsArgs {
    /// Directory for ca.pem, ca-key.pem, ROLE.pem and ROLE-key.pem (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Identities to issue certificates for (comma separated); each becomes its certificate's Common Name.
    #[arg(long, value_delimiter = ',', default_values_t = known_identities().iter().map(|s| s.to_string()))]
    pub roles: Vec<String>,
    /// Extra subject alternative names for every leaf (DNS names or IP addresses), e.g. the router's host
    /// name; `localhost` and 127.0.0.1 are always included.
    #[arg(long, value_delimiter = ',')]
    pub san: Vec<String>,
    /// Validity of each leaf certificate, days.
    #[arg(long, default_value_t = 365)]
    pub days: u32,
    /// Validity of a newly made CA, days (an existing CA keeps its own).
    #[arg(long, default_value_t = 3650)]
    pub ca_days: u32,
    /// Replace files that already exist.
    #[arg(long)]
    pub force: bool,
    /// Make a new CA even if DIR holds one (with --force): every host then needs its files again.
    #[arg(long)]
    pub new_ca: bool,
    /// Also write the Zenoh configs: DIR/zenoh/ROLE.json5 per client role and DIR/zenoh/router.json5.
    #[arg(long)]
    pub zenoh_configs: bool,
    #[command(flatten)]
    pub zenoh: crate::security::ZenohConfigArgs,
}

impl CertsArgs {
    /// Defaults for `out` (what `falcon certs --out DIR` gives), for library callers and tests.
    pub fn for_dir(out: &Path) -> Self {
        <Self as clap::Parser>::parse_from(["falcon certs", "--out", &out.to_string_lossy()])
    }
}

/// What [`issue`] did.
#[derive(Debug)]
pub struct Issued {
    /// True when an existing CA in the directory signed the leaves.
    pub ca_reused: bool,
    pub files: Vec<PathBuf>,
}

/// `falcon certs`.
pub fn run(args: &CertsArgs) -> anyhow::Result<()> {
    let issued = issue(args)?;
    let ca = if issued.ca_reused { "existing CA" } else { "new CA" };
    println!("certificates signed by the {ca} in {}:", args.out.display());
    for f in &issued.files {
        println!("  {}", f.display());
    }
    if args.zenoh_configs {
        let written = crate::security::write_zenoh_configs(&args.out, &args.roles, &args.zenoh, args.force)?;
        println!("zenoh configs:");
        for f in written {
            println!("  {}", f.display());
        }
    }
    Ok(())
}

/// Issues the CA (or reuses the one in `args.out`) and a leaf per role. Nothing is written unless every
/// input is valid and no target exists (or `--force`).
pub fn issue(args: &CertsArgs) -> anyhow::Result<Issued> {
    let roles = validate_roles(&args.roles)?;
    let sans = validate_sans(&args.san)?;
    if !(1..=3650).contains(&args.days) {
        bail!("--days {}: must be 1..=3650", args.days);
    }
    if !(1..=36500).contains(&args.ca_days) {
        bail!("--ca-days {}: must be 1..=36500", args.ca_days);
    }
    let now = OffsetDateTime::now_utc();
    // Backdated an hour so hosts with slightly skewed clocks accept a fresh certificate.
    let not_before = now - Duration::hours(1);
    let not_after = now + Duration::days(args.days.into());

    let ca_cert = args.out.join("ca.pem");
    let ca_key = args.out.join("ca-key.pem");
    let existing = (ca_cert.exists(), ca_key.exists());
    let reuse = match existing {
        (true, true) => !args.new_ca,
        (false, false) => false,
        (true, false) => bail!("{} exists without ca-key.pem: restore the key or pass --new-ca", ca_cert.display()),
        (false, true) => bail!("{} exists without ca.pem: restore the certificate or pass --new-ca", ca_key.display()),
    };

    if existing == (true, true) && !reuse {
        // A new CA orphans every leaf the old one signed: re-issue them all, or none is trusted any more.
        let stale: Vec<&str> = known_identities()
            .into_iter()
            .filter(|id| args.out.join(format!("{id}.pem")).exists() && !roles.iter().any(|r| r == id))
            .collect();
        if !stale.is_empty() {
            bail!(
                "--new-ca: {} in {} would stay signed by the old CA; add them to --roles",
                stale.join(", "),
                args.out.display()
            );
        }
    }
    let mut outputs: Vec<Output> = Vec::new();
    let (issuer, ca_expires) = if reuse {
        load_ca(&ca_cert, &ca_key)?
    } else {
        if args.days > args.ca_days {
            bail!("--days {} outlives the new CA (--ca-days {})", args.days, args.ca_days);
        }
        let (cert_pem, key_pem, issuer) = new_ca(not_before, now + Duration::days(args.ca_days.into()))?;
        outputs.push(Output { path: ca_cert.clone(), contents: cert_pem, secret: false });
        outputs.push(Output { path: ca_key.clone(), contents: key_pem, secret: true });
        (issuer, now + Duration::days(args.ca_days.into()))
    };
    if not_after > ca_expires {
        bail!("--days {}: the leaves would outlive the CA, which expires {ca_expires}", args.days);
    }
    for role in &roles {
        let (cert_pem, key_pem) = new_leaf(role, &sans, not_before, not_after, &issuer)?;
        outputs.push(Output { path: args.out.join(format!("{role}.pem")), contents: cert_pem, secret: false });
        outputs.push(Output { path: args.out.join(format!("{role}-key.pem")), contents: key_pem, secret: true });
    }

    if !args.force {
        let present: Vec<String> =
            outputs.iter().filter(|o| o.path.exists()).map(|o| o.path.display().to_string()).collect();
        if !present.is_empty() {
            bail!("refusing to overwrite {} (pass --force to replace them)", present.join(", "));
        }
    }
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    for o in &outputs {
        o.write()?;
    }
    Ok(Issued { ca_reused: reuse, files: outputs.into_iter().map(|o| o.path).collect() })
}

fn validate_roles(roles: &[String]) -> anyhow::Result<Vec<String>> {
    let known = known_identities();
    let mut out: Vec<String> = Vec::new();
    for role in roles {
        if !known.contains(&role.as_str()) {
            bail!("--roles: unknown role `{role}`; known roles: {}", known.join(","));
        }
        if !out.contains(role) {
            out.push(role.clone());
        }
    }
    if out.is_empty() {
        bail!("--roles: name at least one role");
    }
    Ok(out)
}

/// `localhost` and 127.0.0.1 first, then the extra names, each checked to be an IP address or a DNS name.
fn validate_sans(extra: &[String]) -> anyhow::Result<Vec<String>> {
    let mut sans = vec!["localhost".to_string(), "127.0.0.1".to_string()];
    for san in extra {
        let san = san.trim();
        // rcgen takes any IA5 string as a DNS name, so check the shape here (labels of letters, digits, '-', '*').
        let dns_ok = !san.is_empty()
            && san.split('.').all(|l| {
                !l.is_empty() && l.len() <= 63 && l.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '*')
            });
        if san.parse::<std::net::IpAddr>().is_err() && !dns_ok {
            bail!("--san `{san}`: not an IP address or a DNS name");
        }
        CertificateParams::new(vec![san.to_string()]).map_err(|e| anyhow::anyhow!("--san `{san}`: {e}"))?;
        if !sans.iter().any(|s| s == san) {
            sans.push(san.to_string());
        }
    }
    Ok(sans)
}

fn new_ca(
    not_before: OffsetDateTime,
    not_after: OffsetDateTime,
) -> anyhow::Result<(String, String, Issuer<'static, KeyPair>)> {
    let mut params = CertificateParams::default();
    params.distinguished_name = rcgen::DistinguishedName::new();
    params.distinguished_name.push(DnType::CommonName, "FALCON deployment CA");
    params.distinguished_name.push(DnType::OrganizationName, "FALCON");
    // Path length 0: this CA signs leaves only, never another CA.
    params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign, KeyUsagePurpose::DigitalSignature];
    params.not_before = not_before;
    params.not_after = not_after;
    let key = KeyPair::generate().context("generating the CA key")?;
    let cert = params.self_signed(&key).context("signing the CA certificate")?;
    let key_pem = key.serialize_pem();
    Ok((cert.pem(), key_pem, Issuer::new(params, key)))
}

/// Reads an existing CA back, checking that the key belongs to the certificate and that it is a CA.
fn load_ca(cert_path: &Path, key_path: &Path) -> anyhow::Result<(Issuer<'static, KeyPair>, OffsetDateTime)> {
    let cert_pem = std::fs::read_to_string(cert_path).with_context(|| format!("reading {}", cert_path.display()))?;
    let key_pem = std::fs::read_to_string(key_path).with_context(|| format!("reading {}", key_path.display()))?;
    let key =
        KeyPair::from_pem(&key_pem).map_err(|e| anyhow::anyhow!("{}: not a private key: {e}", key_path.display()))?;
    let (_, pem) = x509_parser::pem::parse_x509_pem(cert_pem.as_bytes())
        .map_err(|e| anyhow::anyhow!("{}: not a PEM certificate: {e}", cert_path.display()))?;
    let x509 =
        pem.parse_x509().map_err(|e| anyhow::anyhow!("{}: not an X.509 certificate: {e}", cert_path.display()))?;
    if !x509.is_ca() {
        bail!("{} is not a CA certificate", cert_path.display());
    }
    if x509.public_key().subject_public_key.data.as_ref() != rcgen::PublicKeyData::der_bytes(&key) {
        bail!("{} does not belong to {}", key_path.display(), cert_path.display());
    }
    let expires = x509.validity().not_after.to_datetime();
    let issuer = Issuer::from_ca_cert_pem(&cert_pem, key)
        .map_err(|e| anyhow::anyhow!("{}: cannot sign with this CA: {e}", cert_path.display()))?;
    Ok((issuer, expires))
}

fn new_leaf(
    role: &str,
    sans: &[String],
    not_before: OffsetDateTime,
    not_after: OffsetDateTime,
    issuer: &Issuer<'static, KeyPair>,
) -> anyhow::Result<(String, String)> {
    let mut params = CertificateParams::new(sans.to_vec()).context("subject alternative names")?;
    params.distinguished_name = rcgen::DistinguishedName::new();
    params.distinguished_name.push(DnType::CommonName, role);
    params.distinguished_name.push(DnType::OrganizationName, "FALCON");
    params.is_ca = IsCa::ExplicitNoCa;
    params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
    // Both: every identity connects as a TLS client, and the router also listens (and may connect to other
    // routers), so one certificate serves either side of a link.
    params.extended_key_usages = vec![ExtendedKeyUsagePurpose::ServerAuth, ExtendedKeyUsagePurpose::ClientAuth];
    params.use_authority_key_identifier_extension = true;
    params.not_before = not_before;
    params.not_after = not_after;
    let key = KeyPair::generate().with_context(|| format!("generating the {role} key"))?;
    let cert = params.signed_by(&key, issuer).with_context(|| format!("signing the {role} certificate"))?;
    Ok((cert.pem(), key.serialize_pem()))
}

pub(crate) struct Output {
    pub(crate) path: PathBuf,
    pub(crate) contents: String,
    /// Private keys (and passwords): created mode 0600 and forced back to 0600 when replaced.
    pub(crate) secret: bool,
}

impl Output {
    pub(crate) fn write(&self) -> anyhow::Result<()> {
        let mode = if self.secret { 0o600 } else { 0o644 };
        let mut file = std::fs::OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(true)
            .mode(mode)
            .open(&self.path)
            .with_context(|| format!("writing {}", self.path.display()))?;
        // `mode` only applies to new files; a replaced key must not keep looser permissions.
        file.set_permissions(std::fs::Permissions::from_mode(mode))
            .with_context(|| format!("setting the mode of {}", self.path.display()))?;
        file.write_all(self.contents.as_bytes()).with_context(|| format!("writing {}", self.path.display()))?;
        Ok(())
    }
}
