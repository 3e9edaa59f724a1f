//! Opening Zenoh sessions the mprd way: peer mode, multicast scouting off unless the
//! configuration file turns it on, explicit listen and connect endpoints.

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
    /// Zenoh could not open the session.
    #[error("cannot open Zenoh session: {0}")]
    Open(String),
}

fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|s| format!("{s:?}")).collect();
    format!("[{}]", quoted.join(","))
}

/// The configuration: `file` if given (else Zenoh's defaults with multicast scouting off),
/// plus `endpoints`.
pub fn config(file: Option<&Path>, endpoints: &Endpoints) -> Result<zenoh::Config, SessionError> {
    let mut config = match file {
        Some(path) => zenoh::Config::from_file(path)
            .map_err(|e| SessionError::Config { path: path.display().to_string(), reason: e.to_string() })?,
        None => {
            let mut c = zenoh::Config::default();
            set(&mut c, "scouting/multicast/enabled", "false")?;
            c
        }
    };
    if !endpoints.listen.is_empty() {
        set(&mut config, "listen/endpoints", &json_list(&endpoints.listen))?;
    }
    if !endpoints.connect.is_empty() {
        set(&mut config, "connect/endpoints", &json_list(&endpoints.connect))?;
    }
    Ok(config)
}

fn set(config: &mut zenoh::Config, key: &str, value: &str) -> Result<(), SessionError> {
    config.insert_json5(key, value).map_err(|e| SessionError::Option {
        key: key.to_string(),
        value: value.to_string(),
        reason: e.to_string(),
    })
}

/// Opens a session.
pub async fn open(file: Option<&Path>, endpoints: &Endpoints) -> Result<zenoh::Session, SessionError> {
    let config = config(file, endpoints)?;
    zenoh::open(config).await.map_err(|e| SessionError::Open(e.to_string()))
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
    let handler = std::sync::Arc::new(handler);
    subscribe(session, key, move |message: T| {
        let handler = handler.clone();
        channel.deliver(move || handler(message));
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
    // One warning line per key and interval, however many samples are bad.
    let warn = crate::quiet::RateLimited::default();
    session
        .declare_subscriber(key)
        .callback(move |sample| {
            match crate::wire::decode::<T>(&sample.payload().to_bytes(), sample.key_expr().as_str()) {
                Ok(message) => handler(message),
                Err(e) => {
                    warn.warn(|| format!("dropped: {e}"));
                }
            }
        })
        .await
}
