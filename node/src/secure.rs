//! A secured fleet: mutual TLS between every node and operator tool, and Zenoh access control by
//! role (default deny), subjects matched by the certificates' common names.
//!
//! Every certificate is issued by the fleet's CA (`mprd-host pki`). Its common name says what
//! its holder may do ([`common_name`]): `<fleet>/master`, `<fleet>/host/<operator>` (each
//! operator their own) or `<fleet>/slave/<robot>`; the role and the holder's own name are also
//! in its subject (organizational unit) and in a `urn:mprd:<fleet>:<role>:<name>` URI.
//! [`access_control`] writes the rules each node applies to what it receives: what a role may
//! publish, query and declare, each slave only under its own robot's keys, each operator only
//! its own teleop key. What a node sends is allowed to every member of the fleet; what it
//! receives is checked, so nothing forged reaches mprd's decoders.
//!
//! Zenoh's access control matches common names exactly, so a node must know every operator by
//! name: the PKI directory's [`Roster`] (`roster.toml`, kept by `mprd-host pki issue` and
//! `pki revoke`) lists them, and the names that were revoked. A node reads it from beside
//! `ca.pem` when it starts, admits only the operators it lists, and refuses every revoked name,
//! whatever certificate it shows. Zenoh 1.10 checks no revocation lists of its own
//! (eclipse-zenoh/zenoh#2749), so revocation is by name: a revoked name is never issued again.

use crate::keys;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};

/// The Zenoh link protocol of a secured fleet: QUIC, i.e. TLS 1.3 with mutual authentication
/// over UDP. Zenoh's `tls/` link (1.10) reads and writes one rustls connection from two tasks at
/// once (eclipse-zenoh/zenoh#2557): under a drive's traffic its links failed with "handshake not
/// complete" within seconds and the robots left the formation. QUIC's streams do not share one.
pub const PROTOCOL: &str = "quic";

/// What a certificate's holder is in the fleet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The master node.
    Master,
    /// A slave node (one robot).
    Slave,
    /// An operator tool (`mprd-host`).
    Host,
}

impl Role {
    /// The role's name in certificates and on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Master => "master",
            Role::Slave => "slave",
            Role::Host => "host",
        }
    }

    /// The role named `s`.
    pub fn parse(s: &str) -> Result<Role, String> {
        match s {
            "master" => Ok(Role::Master),
            "slave" => Ok(Role::Slave),
            "host" => Ok(Role::Host),
            other => Err(format!("role '{other}' is not one of master, slave, host")),
        }
    }
}

/// The common name of the certificate of `name` (a robot, or an operator) in `role`: what the
/// access-control rules match. The master has one identity per fleet; each slave its own, so
/// that it can speak only for its robot, and each operator its own, so that the master knows
/// who sent what.
pub fn common_name(fleet: &str, role: Role, name: &str) -> String {
    match role {
        Role::Master => format!("{fleet}/master"),
        Role::Host => format!("{fleet}/host/{name}"),
        Role::Slave => format!("{fleet}/slave/{name}"),
    }
}

/// The file beside `ca.pem` that lists a fleet's operators and revoked names.
pub const ROSTER_FILE: &str = "roster.toml";

/// Who may reach a secured fleet's nodes besides its robots and master: the operators by name,
/// and every name whose certificate was revoked (`DIR/roster.toml`, written by `mprd-host pki`).
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Roster {
    /// The fleet.
    pub fleet: String,
    /// Every operator issued a certificate (`pki issue DIR NAME --role host`).
    #[serde(default)]
    pub operators: Vec<String>,
    /// Every revoked holder's name, of any role (`pki revoke DIR NAME`).
    #[serde(default)]
    pub revoked: Vec<String>,
}

impl Roster {
    /// Reads `DIR/roster.toml`; errors name the file and what to do.
    pub fn load(dir: &Path) -> Result<Roster, SecureError> {
        let path = dir.join(ROSTER_FILE);
        if !path.exists() {
            return Err(SecureError::File(format!(
                "{}: missing. A node needs its fleet's roster (operators and revoked names) beside ca.pem: \
                 copy it from the PKI directory, where `mprd-host pki` keeps it",
                path.display()
            )));
        }
        let text = crate::files::read_capped(&path, MAX_PEM).map_err(SecureError::File)?;
        let text =
            String::from_utf8(text).map_err(|_| SecureError::File(format!("{}: not UTF-8 text", path.display())))?;
        let roster: Roster =
            toml::from_str(&text).map_err(|e| SecureError::File(format!("{}: {}", path.display(), e.message())))?;
        for name in roster.operators.iter().chain(&roster.revoked) {
            check_name(name).map_err(|e| SecureError::File(format!("{}: {e}", path.display())))?;
        }
        Ok(roster)
    }

    /// The roster as its file's text.
    pub fn to_toml(&self) -> String {
        format!(
            "# Fleet '{}': its operators and every revoked name (written by `mprd-host pki`).\n\
             # Every node reads it from beside ca.pem when it starts: after `pki issue --role host`\n\
             # or `pki revoke`, copy it to every machine and restart the nodes.\n{}",
            self.fleet,
            toml::to_string(self).unwrap_or_default()
        )
    }

    /// Whether `name` was revoked.
    pub fn is_revoked(&self, name: &str) -> bool {
        self.revoked.iter().any(|r| r == name)
    }

    /// The operators whose certificates are admitted (listed and not revoked).
    pub fn admitted_operators(&self) -> impl Iterator<Item = &str> {
        self.operators.iter().map(String::as_str).filter(|o| !self.is_revoked(o))
    }
}

/// The URI naming the holder in its certificate: `urn:mprd:<fleet>:<role>:<name>`.
pub fn holder_uri(fleet: &str, role: Role, name: &str) -> String {
    format!("urn:mprd:{fleet}:{}:{name}", role.as_str())
}

/// Checks that `name` can name a certificate holder (and its files): a key chunk
/// ([`keys::check_name`]) other than `ca`, the CA's own files.
pub fn check_name(name: &str) -> Result<(), String> {
    keys::check_name("holder name", name)?;
    if name == "ca" {
        return Err("holder name 'ca' is the CA's own (ca.pem, ca.key): choose another".into());
    }
    Ok(())
}

/// Why credentials cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum SecureError {
    /// A file is missing, unreadable or too large (the message names it).
    #[error("{0}")]
    File(String),
    /// The certificate is not one of mprd's, or not for this use.
    #[error("certificate {path}: {reason}")]
    Certificate {
        /// File.
        path: String,
        /// Reason.
        reason: String,
    },
    /// A `--tls` argument is malformed.
    #[error("--tls {0}: must be DIR/NAME (DIR holding NAME.pem, NAME.key and ca.pem)")]
    Spec(String),
}

/// A holder's credentials: `DIR/NAME.pem`, `DIR/NAME.key` and the fleet's CA `DIR/ca.pem`, with
/// what the certificate says of its holder.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Credentials {
    /// The holder's certificate (PEM).
    pub certificate: PathBuf,
    /// Its private key (PEM).
    pub key: PathBuf,
    /// The fleet's CA certificate (PEM).
    pub ca: PathBuf,
    /// The fleet named in the certificate.
    pub fleet: String,
    /// The holder's role.
    pub role: Role,
    /// The holder's name (robot or operator).
    pub name: String,
    /// The fleet's roster from beside `ca.pem`, where there is one (a node needs it).
    pub roster: Option<Roster>,
}

/// Largest certificate or key file read (bytes).
const MAX_PEM: u64 = 64 * 1024;

impl Credentials {
    /// The credentials named by `--tls DIR/NAME`, after checking that the three files are there
    /// and that the certificate is one of mprd's.
    pub fn load(spec: &str) -> Result<Credentials, SecureError> {
        let path = Path::new(spec);
        let (Some(dir), Some(name)) = (path.parent(), path.file_name().and_then(|n| n.to_str())) else {
            return Err(SecureError::Spec(spec.to_string()));
        };
        let dir = if dir.as_os_str().is_empty() { Path::new(".") } else { dir };
        let certificate = dir.join(format!("{name}.pem"));
        let key = dir.join(format!("{name}.key"));
        let ca = dir.join("ca.pem");
        // The certificate is read by describe_certificate; the key and the CA only checked here
        // (Zenoh reads them when the session opens).
        for p in [&key, &ca] {
            read_pem(p)?;
        }
        let (fleet, role, holder) = describe_certificate(&certificate)?;
        let roster = if dir.join(ROSTER_FILE).exists() { Some(Roster::load(dir)?) } else { None };
        Ok(Credentials { certificate, key, ca, fleet, role, name: holder, roster })
    }

    /// Checks that these credentials are for `role` in `fleet` (and for robot `name`, if given).
    pub fn expect(&self, fleet: &str, role: Role, name: Option<&str>) -> Result<(), SecureError> {
        let wrong = |reason: String| SecureError::Certificate { path: self.certificate.display().to_string(), reason };
        if self.fleet != fleet {
            return Err(wrong(format!("is for fleet '{}', not '{fleet}'", self.fleet)));
        }
        if self.role != role {
            return Err(wrong(format!(
                "is a {} certificate; this needs a {} certificate",
                self.role.as_str(),
                role.as_str()
            )));
        }
        if let Some(n) = name.filter(|n| *n != self.name) {
            return Err(wrong(format!("is for '{}', not '{n}'", self.name)));
        }
        if let Some(r) = &self.roster {
            if r.fleet != fleet {
                return Err(SecureError::File(format!(
                    "{}: is the roster of fleet '{}', not '{fleet}'",
                    self.roster_path().display(),
                    r.fleet
                )));
            }
            if r.is_revoked(&self.name) {
                return Err(wrong(format!(
                    "'{}' was revoked ({}): issue a new certificate under another name",
                    self.name,
                    self.roster_path().display()
                )));
            }
        }
        Ok(())
    }

    /// Where this holder's roster is (or would be): beside the CA certificate.
    pub fn roster_path(&self) -> PathBuf {
        self.ca.parent().unwrap_or(Path::new(".")).join(ROSTER_FILE)
    }

    /// The roster, required of a node (whose access control names the operators).
    pub fn require_roster(&self) -> Result<&Roster, SecureError> {
        match &self.roster {
            Some(r) => Ok(r),
            None => Err(Roster::load(self.ca.parent().unwrap_or(Path::new(".")))
                .err()
                .unwrap_or_else(|| SecureError::File(format!("{}: missing", self.roster_path().display())))),
        }
    }

    /// The common name of this certificate.
    pub fn common_name(&self) -> String {
        common_name(&self.fleet, self.role, &self.name)
    }
}

/// Reads a certificate or key file (at most [`MAX_PEM`] bytes).
fn read_pem(path: &Path) -> Result<Vec<u8>, SecureError> {
    crate::files::read_capped(path, MAX_PEM).map_err(SecureError::File)
}

/// Parses the PEM certificate `pem` (read from `path`) and hands it to `f`; errors name `path`.
fn with_certificate<T>(
    pem: &[u8],
    path: &Path,
    f: impl FnOnce(&x509_parser::certificate::X509Certificate<'_>) -> Result<T, String>,
) -> Result<T, SecureError> {
    let bad = |reason: String| SecureError::Certificate { path: path.display().to_string(), reason };
    let (_, pem) = x509_parser::pem::parse_x509_pem(pem).map_err(|e| bad(format!("not PEM: {e}")))?;
    let cert = pem.parse_x509().map_err(|e| bad(format!("not an X.509 certificate: {e}")))?;
    f(&cert).map_err(bad)
}

/// The first common name of a certificate's subject.
fn subject_common_name(cert: &x509_parser::certificate::X509Certificate<'_>) -> Option<String> {
    cert.subject().iter_common_name().next().and_then(|c| c.as_str().ok()).map(str::to_string)
}

/// The fleet, role and holder a certificate (PEM file) names in its `urn:mprd:` URI, checked
/// against its common name.
pub fn describe_certificate(path: &Path) -> Result<(String, Role, String), SecureError> {
    with_certificate(&read_pem(path)?, path, |cert| {
        let cn = subject_common_name(cert).ok_or("has no common name")?;
        let uri = cert
            .subject_alternative_name()
            .ok()
            .flatten()
            .and_then(|san| {
                san.value.general_names.iter().find_map(|g| match g {
                    x509_parser::extensions::GeneralName::URI(u) if u.starts_with("urn:mprd:") => Some(u.to_string()),
                    _ => None,
                })
            })
            .ok_or("names no mprd holder (no urn:mprd: URI): not issued by `mprd-host pki issue`")?;
        let parts: Vec<&str> = uri.splitn(5, ':').collect();
        let [_, _, fleet, role, name] = parts[..] else {
            return Err(format!("holder URI '{uri}' is not urn:mprd:FLEET:ROLE:NAME"));
        };
        let role = Role::parse(role)?;
        if common_name(fleet, role, name) != cn {
            return Err(format!("common name '{cn}' does not match its holder {uri}"));
        }
        Ok((fleet.to_string(), role, name.to_string()))
    })
}

/// The fleet whose CA certificate `pem` (read from `path`, written by `mprd-host pki init`) is.
pub fn ca_fleet(pem: &[u8], path: &Path) -> Result<String, SecureError> {
    with_certificate(pem, path, |cert| {
        let cn = subject_common_name(cert).unwrap_or_default();
        cn.strip_suffix("/ca").map(str::to_string).ok_or_else(|| format!("not an mprd fleet CA (common name '{cn}')"))
    })
}

/// Reads a CA certificate or key file of a PKI directory (at most [`MAX_PEM`] bytes) as text.
pub fn read_pem_text(path: &Path) -> Result<String, SecureError> {
    String::from_utf8(read_pem(path)?).map_err(|_| SecureError::File(format!("{}: not PEM text", path.display())))
}

/// Every message type of Zenoh's access control.
const ALL_MESSAGES: [&str; 9] = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
];

/// One permission of the access-control rules: `subjects` may send `messages` on `keys` to the
/// node that applies it.
struct Grant {
    id: String,
    subjects: Vec<String>,
    messages: &'static [&'static str],
    keys: Vec<String>,
    flow: &'static str,
}

/// The access-control section (Zenoh's `access_control`, default deny) that a node of `role`
/// (robot `robot`) applies in `fleet`, whose slaves are `slaves` (the master knows them from the
/// fleet file; a slave knows only itself).
///
/// Ingress, by the sender's role:
/// - host: query `master/command`, `status/*`, `data`, `plan`, `description`; put `teleop`;
/// - master: put `xi` and `time/pong/<robot>`; query `node/<robot>/command` and status; its
///   liveliness token;
/// - slave `r`: put `state/r`, `time/ping/r`, `clock/r`; its liveliness token `alive/r`; declare
///   and answer its queryables `node/r/command` and `status/r`.
///
/// Every member may subscribe (and query liveliness) under `mprd/<fleet>/**`: they read what the
/// fleet publishes. Everything a node sends under that prefix may go to every member. Anything
/// else is refused by Zenoh before mprd sees it.
pub fn access_control(fleet: &str, role: Role, robot: &str, slaves: &[String], roster: &Roster) -> Value {
    let k = |suffix: &str| format!("mprd/{fleet}/{suffix}");
    let master = common_name(fleet, Role::Master, "");
    let operators: Vec<(&str, String)> =
        roster.admitted_operators().map(|o| (o, common_name(fleet, Role::Host, o))).collect();
    let hosts: Vec<String> = operators.iter().map(|(_, cn)| cn.clone()).collect();
    let mut members = vec![master.clone()];
    members.extend(hosts.iter().cloned());
    let mut grants = Vec::new();
    match role {
        Role::Master => {
            grants.push(Grant {
                id: "host queries".into(),
                subjects: hosts.clone(),
                messages: &["query"],
                keys: vec![
                    keys::master_command(fleet),
                    keys::all_statuses(fleet),
                    keys::data(fleet),
                    keys::plan(fleet),
                    keys::description(fleet),
                ],
                flow: "ingress",
            });
            // Each operator only under its own name: the key tells the master who sent an input.
            for (name, cn) in &operators {
                grants.push(Grant {
                    id: format!("operator {name} teleop"),
                    subjects: vec![cn.clone()],
                    messages: &["put"],
                    keys: vec![keys::teleop(fleet, name)],
                    flow: "ingress",
                });
            }
            for r in slaves.iter().filter(|r| r.as_str() != robot && !roster.is_revoked(r)) {
                let cn = common_name(fleet, Role::Slave, r);
                members.push(cn.clone());
                grants.push(Grant {
                    id: format!("slave {r} publishes"),
                    subjects: vec![cn.clone()],
                    messages: &["put"],
                    // Its topics and their JSON mirrors (`--json-mirror`), which the master
                    // routes to the operators' tools.
                    keys: [keys::state(fleet, r), keys::time_ping(fleet, r), keys::clock(fleet, r)]
                        .into_iter()
                        .flat_map(|key| [keys::json_mirror(&key), Some(key)])
                        .flatten()
                        .collect(),
                    flow: "ingress",
                });
                grants.push(Grant {
                    id: format!("slave {r} lives"),
                    subjects: vec![cn.clone()],
                    messages: &["liveliness_token"],
                    keys: vec![keys::alive(fleet, r)],
                    flow: "ingress",
                });
                grants.push(Grant {
                    id: format!("slave {r} answers"),
                    subjects: vec![cn],
                    messages: &["declare_queryable", "reply"],
                    keys: vec![keys::node_command(fleet, r), keys::status(fleet, r)],
                    flow: "ingress",
                });
            }
        }
        Role::Slave => {
            grants.push(Grant {
                id: "master commands".into(),
                subjects: vec![master.clone()],
                messages: &["put"],
                keys: vec![keys::xi(fleet), keys::time_pong(fleet, robot)],
                flow: "ingress",
            });
            grants.push(Grant {
                id: "master queries".into(),
                subjects: vec![master.clone()],
                messages: &["query"],
                keys: vec![keys::node_command(fleet, robot), keys::status(fleet, robot), keys::all_statuses(fleet)],
                flow: "ingress",
            });
            grants.push(Grant {
                id: "master lives".into(),
                subjects: vec![master.clone()],
                messages: &["liveliness_token"],
                keys: vec![keys::all_alive(fleet)],
                flow: "ingress",
            });
            grants.push(Grant {
                id: "host status".into(),
                subjects: hosts.clone(),
                messages: &["query"],
                keys: vec![keys::status(fleet, robot), keys::all_statuses(fleet)],
                flow: "ingress",
            });
        }
        // Operator tools talk only to holders of the fleet's certificates and apply no rules.
        Role::Host => {}
    }
    grants.push(Grant {
        id: "members read".into(),
        subjects: members.clone(),
        messages: &["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
        keys: vec![k("**")],
        flow: "ingress",
    });
    grants.push(Grant {
        id: "to members".into(),
        subjects: members,
        messages: &ALL_MESSAGES,
        keys: vec![k("**")],
        flow: "egress",
    });
    let mut rules = Vec::new();
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    // A grant to nobody (a roster without operators) is left out: Zenoh refuses empty subjects.
    for (i, g) in grants.into_iter().filter(|g| !g.subjects.is_empty()).enumerate() {
        rules.push(json!({
            "id": g.id,
            "permission": "allow",
            "flows": [g.flow],
            "messages": g.messages,
            "key_exprs": g.keys,
        }));
        subjects.push(json!({ "id": format!("subject {i}"), "cert_common_names": g.subjects }));
        policies.push(json!({ "id": format!("policy {i}"), "rules": [g.id], "subjects": [format!("subject {i}")] }));
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

/// The TLS section (`transport/link/tls`) for `credentials`: mutual authentication, the same
/// certificate when listening and connecting, names not verified against addresses (robots'
/// addresses change; the CA and the common name are what is trusted).
pub fn tls_link(credentials: &Credentials) -> Value {
    let p = |p: &Path| p.display().to_string();
    json!({
        "root_ca_certificate": p(&credentials.ca),
        "listen_private_key": p(&credentials.key),
        "listen_certificate": p(&credentials.certificate),
        "connect_private_key": p(&credentials.key),
        "connect_certificate": p(&credentials.certificate),
        "enable_mtls": true,
        "verify_name_on_connect": false,
        "close_link_on_expiration": true,
    })
}

/// Whether `endpoint` (e.g. `tcp/127.0.0.1:7447`) is on this machine only: a loopback address,
/// `localhost`, or not a network endpoint at all.
pub fn is_local(endpoint: &str) -> bool {
    let Some((_, address)) = endpoint.split_once('/') else { return false };
    // Drop Zenoh's endpoint metadata and configuration (`#…`, `?…`).
    let address = address.split(['#', '?']).next().unwrap_or(address);
    let host = match address.rsplit_once(':') {
        Some((h, _)) => h.trim_start_matches('[').trim_end_matches(']'),
        None => address,
    };
    host == "localhost" || host.parse::<std::net::IpAddr>().is_ok_and(|ip| ip.is_loopback())
}

/// The protocol of `endpoint` (`tcp`, `tls`, …).
pub fn protocol(endpoint: &str) -> &str {
    endpoint.split_once('/').map_or(endpoint, |(p, _)| p)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn common_names_tell_roles_and_robots_apart() {
        assert_eq!(common_name("trio", Role::Master, "master"), "trio/master");
        assert_eq!(common_name("trio", Role::Host, "alice"), "trio/host/alice");
        assert_eq!(common_name("trio", Role::Slave, "front"), "trio/slave/front");
        assert!(check_name("front-2").is_ok());
        assert!(check_name("ca").is_err() && check_name("a/b").is_err() && check_name("").is_err());
    }

    #[test]
    fn only_loopback_endpoints_are_local() {
        assert!(is_local("tcp/127.0.0.1:7447"));
        assert!(is_local("tcp/[::1]:7447"));
        assert!(is_local("tcp/localhost:7447"));
        assert!(!is_local("tcp/0.0.0.0:7447"));
        assert!(!is_local("tcp/[::]:7447"));
        assert!(!is_local("tcp/192.168.1.20:7447"));
        assert!(!is_local("tcp/robot-1.lab:7447"));
        assert_eq!(protocol("tls/10.0.0.1:7447"), "tls");
    }

    fn rule_keys(acl: &Value, subject_cn: &str, message: &str) -> Vec<String> {
        let mut keys = Vec::new();
        let (Some(rules), Some(subjects), Some(policies)) =
            (acl["rules"].as_array(), acl["subjects"].as_array(), acl["policies"].as_array())
        else {
            return keys;
        };
        for p in policies {
            let subject_ids: Vec<&str> =
                p["subjects"].as_array().into_iter().flatten().filter_map(|s| s.as_str()).collect();
            let matches = subjects.iter().any(|s| {
                subject_ids.contains(&s["id"].as_str().unwrap_or(""))
                    && s["cert_common_names"].as_array().is_some_and(|c| c.iter().any(|c| c == subject_cn))
            });
            if !matches {
                continue;
            }
            for r in rules.iter().filter(|r| p["rules"].as_array().is_some_and(|ids| ids.contains(&r["id"]))) {
                let ingress = r["flows"].as_array().is_some_and(|f| f.iter().any(|f| f == "ingress"));
                let has = r["messages"].as_array().is_some_and(|m| m.iter().any(|m| m == message));
                if ingress && has {
                    keys.extend(
                        r["key_exprs"].as_array().into_iter().flatten().filter_map(|k| k.as_str().map(String::from)),
                    );
                }
            }
        }
        keys
    }

    #[test]
    fn the_master_accepts_from_each_role_only_its_own() {
        let roster = Roster {
            fleet: "trio".into(),
            operators: vec!["alice".into(), "bob".into(), "carol".into()],
            revoked: vec!["carol".into(), "ghost".into()],
        };
        let acl = access_control(
            "trio",
            Role::Master,
            "master",
            &["master".into(), "front".into(), "rear".into(), "ghost".into()],
            &roster,
        );
        assert_eq!(acl["default_permission"], "deny");
        // Each operator puts only its own teleop key; a revoked operator nothing at all.
        assert_eq!(rule_keys(&acl, "trio/host/alice", "put"), ["mprd/trio/teleop/alice"]);
        assert_eq!(rule_keys(&acl, "trio/host/bob", "put"), ["mprd/trio/teleop/bob"]);
        assert!(rule_keys(&acl, "trio/host/carol", "put").is_empty());
        assert!(rule_keys(&acl, "trio/host/carol", "query").is_empty());
        assert!(rule_keys(&acl, "trio/host/carol", "declare_subscriber").is_empty());
        assert!(rule_keys(&acl, "trio/host", "put").is_empty(), "the shared identity of old is gone");
        assert!(rule_keys(&acl, "trio/host/alice", "query").contains(&"mprd/trio/master/command".to_string()));
        assert!(!rule_keys(&acl, "trio/host/alice", "query").contains(&"mprd/trio/node/front/command".to_string()));
        let front_puts = rule_keys(&acl, "trio/slave/front", "put");
        assert!(front_puts.contains(&"mprd/trio/state/front".to_string()));
        assert!(!front_puts.iter().any(|k| k.contains("rear") || k.ends_with("/xi")));
        assert!(rule_keys(&acl, "trio/slave/front", "query").is_empty());
        assert_eq!(rule_keys(&acl, "trio/slave/rear", "liveliness_token"), ["mprd/trio/alive/rear"]);
        // A robot of another fleet, or an unknown one, gets nothing but what default deny gives.
        assert!(rule_keys(&acl, "other/slave/front", "put").is_empty());
        // A revoked robot is refused although the fleet file lists it.
        assert!(rule_keys(&acl, "trio/slave/ghost", "put").is_empty());
        assert!(rule_keys(&acl, "trio/slave/ghost", "liveliness_token").is_empty());
    }

    #[test]
    fn a_slave_takes_commands_only_from_the_master() {
        let roster = Roster { fleet: "trio".into(), operators: vec!["alice".into()], revoked: vec![] };
        let acl = access_control("trio", Role::Slave, "front", &[], &roster);
        let master_puts = rule_keys(&acl, "trio/master", "put");
        assert_eq!(master_puts, ["mprd/trio/xi", "mprd/trio/time/pong/front"]);
        assert!(rule_keys(&acl, "trio/host/alice", "put").is_empty());
        assert!(rule_keys(&acl, "trio/host/alice", "query").contains(&"mprd/trio/status/front".to_string()));
        assert!(!rule_keys(&acl, "trio/host/alice", "query").contains(&"mprd/trio/node/front/command".to_string()));
        assert!(rule_keys(&acl, "trio/slave/rear", "put").is_empty());
    }
}
