//! `mprd-host pki`: the fleet's certificate authority and its certificates, so that a secured
//! fleet needs no openssl recipes (see `mprd_node::secure` for what the certificates mean).
//!
//! A PKI directory holds `ca.pem` (the CA certificate, public), `ca.key` (its private key: keep
//! it on the operator's machine only), `roster.toml` (the operators and every revoked name, see
//! [`secure::Roster`]) and, for every holder, `NAME.pem` and `NAME.key`. Copy `ca.pem`,
//! `roster.toml`, `NAME.pem` and `NAME.key` to the machine of holder NAME, into any directory
//! DIR, and pass `--tls DIR/NAME`.

use anyhow::{anyhow, bail, Context, Result};
use mprd_node::secure::{self, Role, Roster};
use mprd_node::session::Security;
use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose, SanType,
};
use std::path::{Path, PathBuf};

/// How long certificates are valid (days).
const VALID_DAYS: i64 = 3 * 365;

/// The CA's certificate and key in `dir`.
fn ca_paths(dir: &Path) -> (PathBuf, PathBuf) {
    (dir.join("ca.pem"), dir.join("ca.key"))
}

/// Writes `text` to a new file `path` (never over an existing one), readable only by its owner
/// when `secret`.
fn write_new(path: &Path, text: &str, secret: bool) -> Result<()> {
    use std::io::Write;
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create_new(true);
    #[cfg(unix)]
    if secret {
        use std::os::unix::fs::OpenOptionsExt;
        options.mode(0o600);
    }
    #[cfg(not(unix))]
    let _ = secret;
    let mut f = options.open(path).with_context(|| format!("cannot create {}", path.display()))?;
    f.write_all(text.as_bytes()).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

fn validity(params: &mut CertificateParams) {
    let now = time::OffsetDateTime::now_utc();
    params.not_before = now - time::Duration::days(1);
    params.not_after = now + time::Duration::days(VALID_DAYS);
}

/// `pki init DIR --fleet NAME`: creates the fleet's CA in `dir` (created if needed; an existing
/// CA is never overwritten). Returns what was written.
pub fn init(dir: &Path, fleet: &str) -> Result<Vec<PathBuf>> {
    mprd_node::keys::check_fleet(fleet).map_err(|e| anyhow!("--fleet: {e}"))?;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let (cert_path, key_path) = ca_paths(dir);
    if cert_path.exists() || key_path.exists() {
        bail!("{} already holds a CA ({}): remove it first to start a new one", dir.display(), cert_path.display());
    }
    let key = KeyPair::generate().map_err(|e| anyhow!("cannot generate the CA key: {e}"))?;
    let mut params = CertificateParams::default();
    let mut dn = DistinguishedName::new();
    dn.push(DnType::OrganizationName, format!("mprd fleet {fleet}"));
    dn.push(DnType::CommonName, format!("{fleet}/ca"));
    params.distinguished_name = dn;
    params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign, KeyUsagePurpose::DigitalSignature];
    params.subject_alt_names =
        vec![SanType::URI(format!("urn:mprd:{fleet}:ca").try_into().map_err(|e| anyhow!("fleet name in a URI: {e}"))?)];
    validity(&mut params);
    let cert = params.self_signed(&key).map_err(|e| anyhow!("cannot sign the CA certificate: {e}"))?;
    write_new(&key_path, &key.serialize_pem(), true)?;
    write_new(&cert_path, &cert.pem(), false)?;
    let roster = Roster { fleet: fleet.to_string(), ..Roster::default() };
    let roster_path = write_roster(dir, &roster)?;
    Ok(vec![cert_path, key_path, roster_path])
}

/// The roster of the PKI in `dir` (a CA made before rosters existed gets an empty one).
fn roster_of(dir: &Path, fleet: &str) -> Result<Roster> {
    if dir.join(secure::ROSTER_FILE).exists() {
        let roster = Roster::load(dir)?;
        if roster.fleet != fleet {
            bail!(
                "{}: is the roster of fleet '{}', not '{fleet}'",
                dir.join(secure::ROSTER_FILE).display(),
                roster.fleet
            );
        }
        Ok(roster)
    } else {
        Ok(Roster { fleet: fleet.to_string(), ..Roster::default() })
    }
}

/// Writes `roster` to `DIR/roster.toml` (replacing it whole: written beside, then renamed).
fn write_roster(dir: &Path, roster: &Roster) -> Result<PathBuf> {
    let path = dir.join(secure::ROSTER_FILE);
    let new = dir.join(format!("{}.new", secure::ROSTER_FILE));
    std::fs::write(&new, roster.to_toml()).with_context(|| format!("cannot write {}", new.display()))?;
    std::fs::rename(&new, &path).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(path)
}

/// The fleet of the CA in `dir`.
fn fleet_of(dir: &Path) -> Result<String> {
    let (ca_cert_path, _) = ca_paths(dir);
    let ca_pem = secure::read_pem_text(&ca_cert_path)
        .with_context(|| format!("no CA certificate in {} (run `mprd-host pki init` first)", dir.display()))?;
    Ok(secure::ca_fleet(ca_pem.as_bytes(), &ca_cert_path)?)
}

/// `pki revoke DIR NAME`: revokes holder `name`'s certificate: `name` goes on the roster's
/// revoked list (and off its operators), and every node that reads that roster refuses it. The
/// certificate files are kept (renamed `NAME.pem.revoked`), and the name is never issued again.
/// Returns the roster file written.
pub fn revoke(dir: &Path, name: &str) -> Result<PathBuf> {
    secure::check_name(name).map_err(|e| anyhow!(e))?;
    let fleet = fleet_of(dir)?;
    let mut roster = roster_of(dir, &fleet)?;
    if roster.is_revoked(name) {
        bail!("'{name}' is already revoked in {}", dir.join(secure::ROSTER_FILE).display());
    }
    let cert = dir.join(format!("{name}.pem"));
    if !cert.exists() && !roster.operators.iter().any(|o| o == name) {
        bail!("{} holds no certificate for '{name}' (nothing to revoke)", dir.display());
    }
    roster.operators.retain(|o| o != name);
    roster.revoked.push(name.to_string());
    let path = write_roster(dir, &roster)?;
    if cert.exists() {
        let kept = dir.join(format!("{name}.pem.revoked"));
        std::fs::rename(&cert, &kept).with_context(|| format!("cannot rename {}", cert.display()))?;
    }
    Ok(path)
}

/// `pki issue DIR NAME --role ROLE`: a certificate for holder `name` signed by the CA in `dir`,
/// written to `DIR/NAME.pem` and `DIR/NAME.key`. Returns what was written.
pub fn issue(dir: &Path, name: &str, role: Role) -> Result<Vec<PathBuf>> {
    secure::check_name(name).map_err(|e| anyhow!(e))?;
    let (ca_cert_path, ca_key_path) = ca_paths(dir);
    let ca_pem = secure::read_pem_text(&ca_cert_path)
        .with_context(|| format!("no CA certificate in {} (run `mprd-host pki init` first)", dir.display()))?;
    let ca_key_pem = secure::read_pem_text(&ca_key_path)?;
    let fleet = secure::ca_fleet(ca_pem.as_bytes(), &ca_cert_path)?;
    let mut roster = roster_of(dir, &fleet)?;
    if roster.is_revoked(name) {
        bail!(
            "'{name}' was revoked ({}): its name is never issued again, so that no node mistakes a new \
             certificate for the revoked one; choose another name",
            dir.join(secure::ROSTER_FILE).display()
        );
    }
    let ca_key =
        KeyPair::from_pem(&ca_key_pem).map_err(|e| anyhow!("{}: not a private key: {e}", ca_key_path.display()))?;
    let issuer = Issuer::from_ca_cert_pem(&ca_pem, ca_key)
        .map_err(|e| anyhow!("{}: cannot sign with this CA: {e}", ca_cert_path.display()))?;
    let (cert_path, key_path) = (dir.join(format!("{name}.pem")), dir.join(format!("{name}.key")));
    if cert_path.exists() || key_path.exists() {
        bail!("{} already exists: holder '{name}' has a certificate", cert_path.display());
    }
    let key = KeyPair::generate().map_err(|e| anyhow!("cannot generate a key: {e}"))?;
    let mut params = CertificateParams::default();
    let mut dn = DistinguishedName::new();
    dn.push(DnType::OrganizationName, format!("mprd fleet {fleet}"));
    dn.push(DnType::OrganizationalUnitName, role.as_str());
    dn.push(DnType::CommonName, secure::common_name(&fleet, role, name));
    params.distinguished_name = dn;
    params.is_ca = IsCa::ExplicitNoCa;
    params.key_usages = vec![KeyUsagePurpose::DigitalSignature, KeyUsagePurpose::KeyEncipherment];
    // The same certificate serves when listening and when connecting.
    params.extended_key_usages = vec![ExtendedKeyUsagePurpose::ServerAuth, ExtendedKeyUsagePurpose::ClientAuth];
    let uri = secure::holder_uri(&fleet, role, name);
    params.subject_alt_names = vec![
        SanType::URI(uri.clone().try_into().map_err(|e| anyhow!("{uri}: {e}"))?),
        SanType::DnsName(name.to_string().try_into().map_err(|e| anyhow!("name '{name}' as a DNS name: {e}"))?),
    ];
    validity(&mut params);
    let cert = params.signed_by(&key, &issuer).map_err(|e| anyhow!("cannot sign the certificate: {e}"))?;
    write_new(&key_path, &key.serialize_pem(), true)?;
    write_new(&cert_path, &cert.pem(), false)?;
    let mut written = vec![cert_path, key_path];
    if role == Role::Host && !roster.operators.iter().any(|o| o == name) {
        roster.operators.push(name.to_string());
        written.push(write_roster(dir, &roster)?);
    } else if !dir.join(secure::ROSTER_FILE).exists() {
        written.push(write_roster(dir, &roster)?);
    }
    Ok(written)
}

/// `pki config DIR NAME [--listen E] [--connect E]`: the Zenoh json5 configuration that
/// `--tls DIR/NAME` amounts to (TLS, and for a node its access control), for those who prefer
/// configuration files. A master's rules need the fleet's robots (`slaves`).
pub fn config(dir: &Path, name: &str, listen: &[String], connect: &[String], robots: &[String]) -> Result<String> {
    // Absolute paths: the configuration works from whichever directory the node is started in.
    let dir = std::fs::canonicalize(dir).with_context(|| format!("cannot find {}", dir.display()))?;
    let spec = dir.join(name);
    let credentials = secure::Credentials::load(&spec.display().to_string())?;
    if credentials.role == Role::Master && robots.is_empty() {
        bail!("a master's access control lists the fleet's robots: pass --fleet-file FLEET.toml");
    }
    let (role, holder, fleet) = (credentials.role, credentials.name.clone(), credentials.fleet.clone());
    let security = Security::for_credentials(credentials, robots)?;
    let tls = security.credentials.as_ref().map(secure::tls_link);
    let mut root = serde_json::json!({
        "mode": "peer",
        "listen": { "endpoints": listen },
        "connect": { "endpoints": connect },
        "scouting": { "multicast": { "enabled": false } },
        "transport": { "link": { "tls": tls } },
    });
    if let Some(acl) = security.access_control {
        root["access_control"] = acl;
    }
    let body = serde_json::to_string_pretty(&root)?;
    Ok(format!(
        "// Zenoh configuration of {} '{holder}' in fleet '{fleet}' (written by `mprd-host pki config`).\n// Pass it as --zenoh-config; every endpoint must be {}/HOST:PORT. The files it names are\n// in {}: the paths are absolute, so it works from any directory.\n{body}\n",
        role.as_str(),
        secure::PROTOCOL,
        dir.display(),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn issued_certificates_name_their_holder_and_role() {
        let dir = std::env::temp_dir().join(format!("mprd-pki-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        init(&dir, "trio").unwrap_or_else(|e| panic!("{e:#}"));
        assert!(init(&dir, "trio").is_err(), "a second init must not overwrite the CA");
        issue(&dir, "front", Role::Slave).unwrap_or_else(|e| panic!("{e:#}"));
        issue(&dir, "alice", Role::Host).unwrap_or_else(|e| panic!("{e:#}"));
        assert!(issue(&dir, "front", Role::Slave).is_err(), "no second certificate under one name");
        assert!(issue(&dir, "a/b", Role::Host).is_err());
        let front =
            secure::Credentials::load(&dir.join("front").display().to_string()).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((front.fleet.as_str(), front.role, front.name.as_str()), ("trio", Role::Slave, "front"));
        assert_eq!(front.common_name(), "trio/slave/front");
        assert!(front.expect("trio", Role::Slave, Some("front")).is_ok());
        assert!(front.expect("trio", Role::Master, None).is_err());
        assert!(front.expect("trio", Role::Slave, Some("rear")).is_err());
        assert!(front.expect("other", Role::Slave, Some("front")).is_err());
        let alice =
            secure::Credentials::load(&dir.join("alice").display().to_string()).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(alice.common_name(), "trio/host/alice");
        let roster = Roster::load(&dir).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(roster.operators, ["alice"]);
        let text = config(&dir, "front", &[], &["quic/10.0.0.1:7447".into()], &[]).unwrap_or_else(|e| panic!("{e:#}"));
        assert!(text.contains("\"enable_mtls\": true") && text.contains("access_control"), "{text}");
        assert!(text.contains("trio/host/alice"), "the operators are admitted by name: {text}");
        let absolute = std::fs::canonicalize(&dir).unwrap_or_default().join("front.pem").display().to_string();
        assert!(text.contains(&absolute), "paths work from anywhere: {text}");
        // Revoked: off the operators, on the revoked list, never issued again, refused by a node.
        revoke(&dir, "alice").unwrap_or_else(|e| panic!("{e:#}"));
        let roster = Roster::load(&dir).unwrap_or_else(|e| panic!("{e}"));
        assert!(roster.operators.is_empty() && roster.revoked == ["alice"], "{roster:?}");
        assert!(revoke(&dir, "alice").is_err(), "revoked twice");
        assert!(issue(&dir, "alice", Role::Host).is_err(), "a revoked name is issued again");
        let text = config(&dir, "front", &[], &[], &[]).unwrap_or_else(|e| panic!("{e:#}"));
        assert!(!text.contains("trio/host/alice"), "{text}");
        revoke(&dir, "front").unwrap_or_else(|e| panic!("{e:#}"));
        let _ = std::fs::rename(dir.join("front.pem.revoked"), dir.join("front.pem"));
        let front =
            secure::Credentials::load(&dir.join("front").display().to_string()).unwrap_or_else(|e| panic!("{e}"));
        let e = front.expect("trio", Role::Slave, Some("front")).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(e.contains("revoked"), "{e}");
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(dir.join("front.key")).map(|m| m.permissions().mode() & 0o777).unwrap_or(0);
            assert_eq!(mode, 0o600);
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
