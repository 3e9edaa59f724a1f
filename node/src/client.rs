//! Asking a node's command queryable: used by the host (→ master) and by the master (→ slaves).

use crate::wire;
use mprd_common::messages::{Command, Reply};
use std::time::Duration;

/// How long the master waits for a slave's answer to a command (init locks drive clocks and
/// may take seconds).
pub const SLAVE_TIMEOUT: Duration = Duration::from_secs(15);
/// How long a status query waits: status must stay quick even when a robot is gone.
pub const STATUS_TIMEOUT: Duration = Duration::from_secs(2);

/// Sends `command` to the command queryable at `key` and waits for its reply.
pub async fn ask(session: &zenoh::Session, key: &str, command: &Command) -> Result<Reply, String> {
    let timeout = if matches!(command, Command::Status) { STATUS_TIMEOUT } else { SLAVE_TIMEOUT };
    ask_within(session, key, command, timeout).await
}

/// [`ask`] with an explicit timeout.
pub async fn ask_within(
    session: &zenoh::Session,
    key: &str,
    command: &Command,
    timeout: Duration,
) -> Result<Reply, String> {
    let bytes = wire::encode(command).map_err(|e| e.to_string())?;
    let replies = session
        .get(key)
        .payload(bytes)
        .encoding(wire::encoding::<Command>())
        .priority(zenoh::qos::Priority::RealTime)
        .express(true)
        .timeout(timeout)
        .await
        .map_err(|e| e.to_string())?;
    match replies.recv_async().await {
        Ok(reply) => match reply.result() {
            Ok(sample) => wire::decode::<Reply>(&sample.payload().to_bytes(), key).map_err(|e| e.to_string()),
            Err(e) => Err(format!("error reply: {}", String::from_utf8_lossy(&e.payload().to_bytes()))),
        },
        Err(_) => Err(format!("no answer within {timeout:?}")),
    }
}
