//! Opening Zenoh sessions the mprd way: peer mode, multicast scouting off unless the
//! configuration file turns it on, explicit listen and connect endpoints (listening nowhere
//! unless told), plain TCP only on this machine unless allowed, and with credentials mutual TLS
//! and access control by role ([`crate::secure`]).

use crate::secure::{self, Credentials};
use std::path::Path;

/// Endpoints to add to the configuration.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Endpoints {
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`.
    pub listen: Vec<String>,
    /// Endpoints to connect to.
    pub connect: Vec<String>,
}

/// Why a session could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// The configuration file is unusable.
    #[error("Zenoh configuration {path}: {reason}")]
    Config {
        /// File.
        path: String,
        /// Reason.
        reason: String,
    },
    /// An endpoint or option was refused.
    #[error("Zenoh option {key} = {value}: {reason}")]
    Option {
        /// Config key.
        key: String,
        /// Value.
        value: String,
        /// Reason.
        reason: String,
    },
    /// An endpoint is malformed, or of a protocol this build does not speak (the reason names it).
    #[error("endpoint {0}")]
    Endpoint(String),
    /// Zenoh could not open the session.
    #[error("cannot open Zenoh session: {0}")]
    Open(String),
}

/// How a session is secured.
#[derive(Debug, Clone, Default)]
pub struct Security {
    /// The holder's credentials: mutual TLS, on [`secure::PROTOCOL`] endpoints only.
    pub credentials: Option<Credentials>,
    /// Zenoh access control to apply (see [`secure::access_control`]); with credentials only.
    pub access_control: Option<serde_json::Value>,
    /// Whether plain TCP may leave this machine (by default only loopback endpoints may be
    /// plain TCP).
    pub allow_remote_tcp: bool,
}

impl Security {
    /// The security `--tls SPEC` (if given) and `--allow-plain-tcp` ask for, for a holder of
    /// `role` in `fleet` (robot `robot`, for a node): the credentials, checked to be for exactly
    /// that, with [`Security::for_credentials`]'s rules.
    pub fn from_flags(
        tls: Option<&str>,
        allow_plain_tcp: bool,
        fleet: &str,
        role: secure::Role,
        robot: Option<&str>,
        robots: &[String],
    ) -> Result<Security, secure::SecureError> {
        let mut security = match tls {
            Some(spec) => {
                let credentials = Credentials::load(spec)?;
                credentials.expect(fleet, role, robot)?;
                Security::for_credentials(credentials, robots)?
            }
            None => Security::default(),
        };
        security.allow_remote_tcp = allow_plain_tcp;
        Ok(security)
    }

    /// A session with `credentials`: a node applies the access control of its role (`robots`:
    /// the fleet's robots, which the master's rules name; a slave's rules need only its own;
    /// both name the operators of the roster beside `ca.pem`, which a node therefore needs);
    /// an operator tool applies none (it talks only to holders of the fleet's certificates).
    pub fn for_credentials(credentials: Credentials, robots: &[String]) -> Result<Security, secure::SecureError> {
        let access_control = match credentials.role {
            secure::Role::Host => None,
            role => Some(secure::access_control(
                &credentials.fleet,
                role,
                &credentials.name,
                robots,
                credentials.require_roster()?,
            )),
        };
        Ok(Security { credentials: Some(credentials), access_control, allow_remote_tcp: false })
    }
}

fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|s| format!("{s:?}")).collect();
    format!("[{}]", quoted.join(","))
}

/// The configuration: `file` if given (else Zenoh's defaults with multicast scouting off and no
/// listening), plus `endpoints`, without credentials.
pub fn config(file: Option<&Path>, endpoints: &Endpoints) -> Result<zenoh::Config, SessionError> {
    secured_config(file, endpoints, &Security::default())
}

/// [`config`] secured by `security`: checked so that nothing plain leaves the machine unless
/// allowed, and that with credentials every endpoint is [`secure::PROTOCOL`].
pub fn secured_config(
    file: Option<&Path>,
    endpoints: &Endpoints,
    security: &Security,
) -> Result<zenoh::Config, SessionError> {
    let mut config = match file {
        Some(path) => zenoh::Config::from_file(path)
            .map_err(|e| SessionError::Config { path: path.display().to_string(), reason: sentence(&e.to_string()) })?,
        None => {
            let mut c = zenoh::Config::default();
            set(&mut c, "scouting/multicast/enabled", "false")?;
            // Zenoh's peers listen on every interface by default; mprd's only where told.
            set(&mut c, "listen/endpoints", "[]")?;
            c
        }
    };
    // Ours first, so that a wrong endpoint is named plainly rather than by Zenoh's parser.
    for e in endpoints.listen.iter().chain(&endpoints.connect) {
        check_endpoint(e).map_err(SessionError::Endpoint)?;
    }
    if !endpoints.listen.is_empty() {
        set(&mut config, "listen/endpoints", &json_list(&endpoints.listen))?;
    }
    if !endpoints.connect.is_empty() {
        set(&mut config, "connect/endpoints", &json_list(&endpoints.connect))?;
    }
    if config.get_json("transport/auth/usrpwd/user").is_ok_and(|v| v != "null") {
        return Err(SessionError::Option {
            key: "transport/auth/usrpwd".into(),
            value: "…".into(),
            reason: "user-password authentication is not built into mprd; secure a fleet with --tls".into(),
        });
    }
    let all: Vec<String> = ["listen/endpoints", "connect/endpoints"]
        .iter()
        .flat_map(|k| config.get_json(k).ok().map(|j| strings_in(&j)).unwrap_or_default())
        .collect();
    let refuse =
        |e: &str, reason: String| SessionError::Option { key: "endpoint".into(), value: e.to_string(), reason };
    for e in &all {
        check_endpoint(e).map_err(SessionError::Endpoint)?;
        let protocol = secure::protocol(e);
        if security.credentials.is_some() && protocol != secure::PROTOCOL {
            return Err(refuse(
                e,
                format!("a secured node speaks only QUIC (TLS 1.3, mutual): use {}/HOST:PORT", secure::PROTOCOL),
            ));
        }
        if security.credentials.is_none() && protocol == secure::PROTOCOL && file.is_none() {
            return Err(refuse(e, "a secured fleet needs credentials: pass --tls DIR/NAME".into()));
        }
        if protocol == "tcp" && !security.allow_remote_tcp && !secure::is_local(e) {
            return Err(refuse(
                e,
                "plain TCP beyond this machine is unauthenticated: secure the fleet with --tls \
                 (see `mprd-host pki`), or pass --allow-plain-tcp on a network you trust"
                    .into(),
            ));
        }
    }
    set(
        &mut config,
        "transport/link/tx/queue/congestion_control/block/wait_before_close",
        &BLOCK_BEFORE_CLOSE_US.to_string(),
    )?;
    if let Some(c) = &security.credentials {
        set(&mut config, "transport/link/tls", &secure::tls_link(c).to_string())?;
        if let Some(acl) = &security.access_control {
            set(&mut config, "access_control", &acl.to_string())?;
        }
    }
    Ok(config)
}

/// How long a message under congestion control `Block` (a command's reply, the drive data) may
/// wait for room towards one peer before Zenoh closes that peer's link (µs; Zenoh's default is
/// 5 s). A peer that stops reading (frozen, or gone without a word) is cut off after this; the
/// thread that sent waits at most this long, and it is never the cycle's or the actor's.
pub const BLOCK_BEFORE_CLOSE_US: u64 = 1_000_000;

/// The largest message a node accepts (bytes, Zenoh's `transport/link/rx/max_message_size`):
/// the largest settings (a path file of [`crate::files::MAX_FILE_BYTES`], encoded) fit with room.
/// A larger one is dropped by Zenoh while it is reassembled, before mprd sees it.
pub const MAX_MESSAGE_BYTES: usize = 8 << 20;

/// The largest sample a subscription decodes (bytes): a robot state of
/// [`mprd_common::model::MAX_WHEELS`] wheels fits.
pub const MAX_SAMPLE_BYTES: usize = 1 << 20;

/// Every string in a JSON value (endpoint lists are lists, or maps from mode to list).
fn strings_in(json: &str) -> Vec<String> {
    fn walk(v: &serde_json::Value, out: &mut Vec<String>) {
        match v {
            serde_json::Value::String(s) => out.push(s.clone()),
            serde_json::Value::Array(a) => a.iter().for_each(|v| walk(v, out)),
            serde_json::Value::Object(m) => m.values().for_each(|v| walk(v, out)),
            _ => {}
        }
    }
    let mut out = Vec::new();
    if let Ok(v) = serde_json::from_str::<serde_json::Value>(json) {
        walk(&v, &mut out);
    }
    out
}

fn set(config: &mut zenoh::Config, key: &str, value: &str) -> Result<(), SessionError> {
    config.insert_json5(key, value).map_err(|e| SessionError::Option {
        key: key.to_string(),
        value: value.to_string(),
        reason: sentence(&e.to_string()),
    })
}

/// Opens a session (no credentials).
pub async fn open(file: Option<&Path>, endpoints: &Endpoints) -> Result<zenoh::Session, SessionError> {
    open_secured(file, endpoints, &Security::default()).await
}

/// Opens a node's session secured by `security`: see [`node_config`].
pub async fn open_secured(
    file: Option<&Path>,
    endpoints: &Endpoints,
    security: &Security,
) -> Result<zenoh::Session, SessionError> {
    let config = node_config(file, endpoints, security)?;
    zenoh::open(config).await.map_err(|e| SessionError::Open(sentence(&e.to_string())))
}

/// Whether a node with `endpoints` (and no configuration file) is a leaf of the Zenoh network:
/// it listens nowhere and only connects.
pub fn is_leaf(file: Option<&Path>, endpoints: &Endpoints) -> bool {
    file.is_none() && endpoints.listen.is_empty() && !endpoints.connect.is_empty()
}

/// A node's configuration: [`secured_config`] with its messages bounded (an operator tool's
/// are not: a long drive's data is larger), and in Zenoh's client mode when it is a leaf
/// ([`is_leaf`]: a slave, or a master that connects to a router). The node or router it
/// connects to then routes for it. As a peer it would be reached only by peers that can link
/// to it directly: a Zenoh 1.x router does not route between two peers (it expects peers to
/// mesh, through gossip, with the locators they listen on), so a master and slaves that all
/// connect to one router and listen nowhere would never hear each other. A leaf retries its
/// endpoints until one answers, as a peer does, and reconnects when its link is lost.
pub fn node_config(
    file: Option<&Path>,
    endpoints: &Endpoints,
    security: &Security,
) -> Result<zenoh::Config, SessionError> {
    let mut config = secured_config(file, endpoints, security)?;
    set(&mut config, "transport/link/rx/max_message_size", &MAX_MESSAGE_BYTES.to_string())?;
    if is_leaf(file, endpoints) {
        set(&mut config, "mode", "\"client\"")?;
        set(&mut config, "connect/timeout_ms", "-1")?;
        set(&mut config, "connect/exit_on_failure", "false")?;
    }
    Ok(config)
}

/// How long an operator tool tries its connect endpoints (ms).
pub const REACH_TIMEOUT_MS: u64 = 3000;

/// Opens an operator tool's session secured by `security`: in Zenoh's client mode when it
/// connects to one endpoint (and no configuration file says otherwise), so that the node it
/// connects to routes for it. A peer would only reach that node: peers do not route between
/// other peers, and the fleet's slaves listen nowhere, so a peer tool would see only the
/// master's queryables and topics. With several endpoints (a bridge between the fleet and
/// another Zenoh network, e.g. ROS 2's router) it stays a peer linked to each.
pub async fn open_tool(
    file: Option<&Path>,
    endpoints: &Endpoints,
    security: &Security,
) -> Result<zenoh::Session, SessionError> {
    let mut config = secured_config(file, endpoints, security)?;
    if file.is_none() && endpoints.connect.len() == 1 {
        set(&mut config, "mode", "\"client\"")?;
        // Give up on unreachable endpoints within seconds (a client's default is to retry).
        set(&mut config, "connect/timeout_ms", &REACH_TIMEOUT_MS.to_string())?;
        set(&mut config, "connect/exit_on_failure", "true")?;
    }
    zenoh::open(config).await.map_err(|e| SessionError::Open(sentence(&e.to_string())))
}

/// Zenoh's error text as one sentence for people: without the source location Zenoh appends
/// (" at …/src/lib.rs:1484."), and with a JSON5 parser's `Message { msg, location }` as
/// "line L, column C: msg".
pub fn sentence(text: &str) -> String {
    let mut t = text.trim().to_string();
    if let Some(at) = t.rfind(" at ") {
        if t[at..].contains(".rs:") {
            t.truncate(at);
        }
    }
    if let (Some(m), Some(rest)) = (t.find("msg: \""), t.find("\", location")) {
        let msg = &t[m + 6..rest];
        let place = match (t.find("line: "), t.find("column: ")) {
            (Some(l), Some(c)) => {
                let num = |from: usize| t[from..].chars().take_while(|c| c.is_ascii_digit()).collect::<String>();
                format!("line {}, column {}: ", num(l + 6), num(c + 8))
            }
            _ => String::new(),
        };
        let before = t[..t.find("Message {").unwrap_or(0)].trim_end_matches([' ', ':']).replace("JSON error", "");
        let lead = if before.trim().is_empty() { String::new() } else { format!("{}: ", before.trim()) };
        t = format!("{lead}{place}{}", msg.replace("\\\"", "\"").replace("\\n", " "));
    }
    t.trim_end_matches('.').to_string()
}

/// The transports this build of mprd speaks.
pub const PROTOCOLS: &[&str] = &["tcp", "quic"];

/// Checks that `endpoint` is `<protocol>/<host>:<port>` with a protocol of [`PROTOCOLS`].
pub fn check_endpoint(endpoint: &str) -> Result<(), String> {
    let address = endpoint.split(['?', '#']).next().unwrap_or(endpoint);
    let Some((protocol, rest)) = address.split_once('/') else {
        return Err(format!("'{endpoint}' is not PROTOCOL/HOST:PORT, e.g. tcp/127.0.0.1:7447"));
    };
    if !PROTOCOLS.contains(&protocol) {
        return Err(format!(
            "'{endpoint}': this build speaks {} (not '{protocol}'), e.g. tcp/127.0.0.1:7447",
            PROTOCOLS.join(" and ")
        ));
    }
    let port = rest.rsplit_once(':').map(|(_, p)| p);
    match port.map(|p| p.parse::<u16>()) {
        Some(Ok(_)) => Ok(()),
        _ => Err(format!("'{endpoint}': no valid port (HOST:PORT, port 0 to 65535)")),
    }
}

/// [`subscribe`] through a simulated network: every decoded message reaches `handler` after the
/// channel's delay, or not at all when the channel loses it (a plain subscription when the
/// channel's impairment is off).
pub async fn subscribe_impaired<T, F>(
    session: &zenoh::Session,
    key: String,
    channel: crate::impair::Channel,
    handler: F,
) -> zenoh::Result<zenoh::pubsub::Subscriber<()>>
where
    T: serde::de::DeserializeOwned + Send + 'static,
    F: Fn(T) + Send + Sync + 'static,
{
    subscribe_impaired_keyed(session, key, channel, move |_: &str, message: T| handler(message)).await
}

/// [`subscribe_impaired`], the handler also given the sample's key.
pub async fn subscribe_impaired_keyed<T, F>(
    session: &zenoh::Session,
    key: String,
    channel: crate::impair::Channel,
    handler: F,
) -> zenoh::Result<zenoh::pubsub::Subscriber<()>>
where
    T: serde::de::DeserializeOwned + Send + 'static,
    F: Fn(&str, T) + Send + Sync + 'static,
{
    let handler = std::sync::Arc::new(handler);
    subscribe_keyed(session, key, move |key: &str, message: T| {
        let handler = handler.clone();
        let key = key.to_string();
        channel.deliver(move || handler(&key, message));
    })
    .await
}

/// Subscribes to `key` with a handler for every sample that decodes as `T`; samples that do not
/// decode (another schema version, garbage) are logged with their key and dropped.
pub async fn subscribe<T, F>(
    session: &zenoh::Session,
    key: String,
    handler: F,
) -> zenoh::Result<zenoh::pubsub::Subscriber<()>>
where
    T: serde::de::DeserializeOwned,
    F: Fn(T) + Send + Sync + 'static,
{
    subscribe_keyed(session, key, move |_: &str, message: T| handler(message)).await
}

/// [`subscribe`], the handler also given the sample's key.
pub async fn subscribe_keyed<T, F>(
    session: &zenoh::Session,
    key: String,
    handler: F,
) -> zenoh::Result<zenoh::pubsub::Subscriber<()>>
where
    T: serde::de::DeserializeOwned,
    F: Fn(&str, T) + Send + Sync + 'static,
{
    // One warning line per key and interval, however many samples are bad.
    let warn = crate::quiet::RateLimited::default();
    session
        .declare_subscriber(key)
        .callback(move |sample| {
            let key = sample.key_expr().as_str();
            // Refused before it is copied or decoded: no topic of mprd's carries more.
            let size = sample.payload().len();
            if size > MAX_SAMPLE_BYTES {
                warn.warn(|| format!("{key}: dropped a sample of {size} bytes (at most {MAX_SAMPLE_BYTES})"));
                return;
            }
            match crate::wire::decode::<T>(&sample.payload().to_bytes(), key) {
                Ok(message) => handler(key, message),
                Err(e) => {
                    warn.warn(|| format!("dropped: {e}"));
                }
            }
        })
        .await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zenoh_errors_read_as_sentences() {
        let raw = "JSON error: Message { msg: \"unknown field `bogus`, expected one of `id`\", location: Some(Location { line: 1, column: 59 }) } at /root/.cargo/registry/src/zenoh-config-1.10.2/src/lib.rs:1484.";
        assert_eq!(sentence(raw), "line 1, column 59: unknown field `bogus`, expected one of `id`");
        assert_eq!(
            sentence("Unicast not supported for foo protocol at /x/zenoh-link-1.10.2/src/lib.rs:183."),
            "Unicast not supported for foo protocol"
        );
        assert_eq!(sentence("Address already in use (os error 98)"), "Address already in use (os error 98)");
    }

    #[test]
    fn endpoints_are_checked_before_zenoh_sees_them() {
        assert!(check_endpoint("tcp/127.0.0.1:7447").is_ok());
        assert!(check_endpoint("quic/[::1]:7447").is_ok());
        assert!(check_endpoint("tcp/robot.local:7447?iface=eth0").is_ok());
        assert!(check_endpoint("foo/bar:1").unwrap_err().contains("not 'foo'"));
        assert!(check_endpoint("tcp/127.0.0.1:70000").unwrap_err().contains("port"));
        assert!(check_endpoint("tcp/nonsense").unwrap_err().contains("port"));
        assert!(check_endpoint("127.0.0.1:7447").unwrap_err().contains("PROTOCOL/HOST:PORT"));
        let e = config(None, &Endpoints { listen: vec![], connect: vec!["udp/1.2.3.4:1".into()] });
        assert!(e.is_err_and(|e| e.to_string().contains("not 'udp'")));
    }
}
