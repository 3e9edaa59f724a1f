//! The operator's commands as ROS 2 services of the bridge, over rmw_zenoh's protocol: each a
//! `std_srvs/srv/Trigger` (`<ns>/settings`, `init`, `reference`, `align`, `start`, `stop`), so
//! that a ROS 2 launch file or `ros2 service call` runs a drive. `settings` saves the settings
//! file the bridge was given (`--settings FILE`).
//!
//! rmw_zenoh's service protocol: the server declares a queryable on
//! `<domain>/<service>/<dds type>/<type hash>` and a liveliness token `…/SS/…`; a request is a
//! query whose payload is the request's CDR and whose attachment carries the client's sequence
//! number, time stamp and GID; the response is the reply's CDR with the same sequence number and
//! GID. The queryable takes any type hash (`*`), as the bridge's subscriptions do.

use super::cdr::CdrWriter;
use anyhow::{anyhow, Result};
use mprd_common::messages::{Command, Reply};
use mprd_node::keys;
use std::path::PathBuf;
use std::time::Duration;

/// The DDS type name of `std_srvs/srv/Trigger`.
pub const TRIGGER_DDS: &str = "std_srvs::srv::dds_::Trigger_";
/// Its type hash (REP 2016, of the service's description: request, response and event
/// messages), as rmw_zenoh's tokens carry it.
pub const TRIGGER_HASH: &str = "RIHS01_eeff2cd6fa5ad9d27cdf4dec64818317839b62f212a91e6b5304b634b2062c5f";

/// The services, by name.
pub const SERVICES: [&str; 6] = ["settings", "init", "reference", "align", "start", "stop"];

/// How long a service waits for the master's answer.
const ANSWER_WITHIN: Duration = Duration::from_secs(20);

/// A `std_srvs/srv/Trigger` response: `bool success`, `string message`.
pub fn write_trigger_response(w: &mut CdrWriter, success: bool, message: &str) {
    w.clear();
    w.u8(u8::from(success));
    w.string(message);
}

/// rmw_zenoh's attachment: sequence number and time stamp (i64 LE each), then the GID's length
/// (16, as LEB128) and the GID.
pub fn attachment(sequence: i64, timestamp_ns: i64, gid: &[u8; 16]) -> Vec<u8> {
    let mut a = Vec::with_capacity(33);
    a.extend_from_slice(&sequence.to_le_bytes());
    a.extend_from_slice(&timestamp_ns.to_le_bytes());
    a.push(16);
    a.extend_from_slice(gid);
    a
}

/// Now (ns since the Unix epoch), as rmw_zenoh's attachments stamp their messages.
pub fn now_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos().min(i64::MAX as u128) as i64)
}

/// The sequence number and GID of a request's attachment, if it is rmw_zenoh's.
pub fn read_attachment(bytes: &[u8]) -> Option<(i64, [u8; 16])> {
    if bytes.len() != 33 || bytes[16] != 16 {
        return None;
    }
    let sequence = i64::from_le_bytes(bytes[0..8].try_into().ok()?);
    let gid: [u8; 16] = bytes[17..33].try_into().ok()?;
    Some((sequence, gid))
}

/// The command a service sends to the master.
fn command_of(service: &str, settings: Option<&PathBuf>) -> Result<Command, String> {
    Ok(match service {
        "settings" => {
            let Some(file) = settings else {
                return Err("no settings file: start the bridge with --settings FILE".into());
            };
            let settings = crate::settings_file::load_settings(file).map_err(|e| format!("{e:#}"))?;
            Command::Settings { settings, pose: [0.0; 3] }
        }
        "init" => Command::Init,
        "reference" => Command::Reference,
        "align" => Command::Align { at_us: 0 },
        "start" => Command::Start { at_us: 0 },
        "stop" => Command::Stop,
        other => return Err(format!("no service '{other}'")),
    })
}

/// One line per robot of a master's reply, and whether every robot succeeded.
fn summary(reply: &Reply) -> (bool, String) {
    let all: Vec<&Reply> = std::iter::once(reply).chain(&reply.robots).collect();
    let ok = all.iter().all(|r| r.ok());
    let text: Vec<String> = all
        .iter()
        .map(|r| format!("{}: {} ({})", r.robot, if r.ok() { "ok" } else { "FAILED" }, r.message()))
        .collect();
    (ok, text.join("; "))
}

/// The bridge's services, declared; dropped, they are gone.
pub struct Services {
    _queryables: Vec<zenoh::query::Queryable<()>>,
    _tokens: Vec<zenoh::liveliness::LivelinessToken>,
    task: tokio::task::JoinHandle<()>,
}

impl Drop for Services {
    fn drop(&mut self) {
        self.task.abort();
    }
}

/// Declares every service under namespace `root` (`""` or `/ns`) for fleet `fleet`: `token(id,
/// service)` names each one's liveliness token. Requests are answered one at a time by a task.
pub async fn serve(
    session: &zenoh::Session,
    domain: u32,
    root: &str,
    fleet: &str,
    settings: Option<PathBuf>,
    token: impl Fn(u32, &str) -> String,
) -> Result<Services> {
    let (tx, mut rx) = tokio::sync::mpsc::channel::<(&'static str, zenoh::query::Query)>(16);
    let mut queryables = Vec::new();
    let mut tokens = Vec::new();
    for (i, name) in SERVICES.iter().enumerate() {
        let service = format!("{root}/{name}");
        let key = format!("{domain}/{}/{TRIGGER_DDS}/*", service.trim_start_matches('/'));
        let tx = tx.clone();
        let q = session
            .declare_queryable(key.clone())
            .callback(move |query| {
                // Only forwarded: a full queue answers nothing, and the client's call times out.
                let _ = tx.try_send((*name, query));
            })
            .await
            .map_err(|e| anyhow!("cannot serve {key}: {e}"))?;
        queryables.push(q);
        let t = token(1000 + i as u32, &service);
        tokens
            .push(session.liveliness().declare_token(t.clone()).await.map_err(|e| anyhow!("cannot declare {t}: {e}"))?);
    }
    let (session, fleet) = (session.clone(), fleet.to_string());
    let task = tokio::spawn(async move {
        let mut cdr = CdrWriter::new();
        while let Some((name, query)) = rx.recv().await {
            let (success, message) = match command_of(name, settings.as_ref()) {
                Err(e) => (false, e),
                Ok(command) => {
                    match mprd_node::client::ask_within(
                        &session,
                        &keys::master_command(&fleet),
                        &command,
                        ANSWER_WITHIN,
                    )
                    .await
                    {
                        Ok(reply) => summary(&reply),
                        Err(e) => (false, format!("the master of fleet '{fleet}' did not answer {name}: {e}")),
                    }
                }
            };
            write_trigger_response(&mut cdr, success, &message);
            let (sequence, gid) =
                query.attachment().and_then(|a| read_attachment(&a.to_bytes())).unwrap_or((0, [0u8; 16]));
            let key = query.key_expr().clone();
            let _ = query
                .reply(key, cdr.bytes().to_vec())
                .encoding(zenoh::bytes::Encoding::APPLICATION_CDR)
                .attachment(attachment(sequence, now_ns(), &gid))
                .await;
        }
    });
    Ok(Services { _queryables: queryables, _tokens: tokens, task })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn attachments_round_trip_and_a_response_has_its_layout() {
        let gid = [7u8; 16];
        let a = attachment(42, 1_700_000_000_000_000_000, &gid);
        assert_eq!(a.len(), 33);
        assert_eq!(read_attachment(&a), Some((42, gid)));
        assert_eq!(read_attachment(&a[..20]), None);
        let mut w = CdrWriter::new();
        write_trigger_response(&mut w, true, "ok");
        // header, bool, pad to 4, length 3, "ok\0"
        assert_eq!(w.bytes(), &[0, 1, 0, 0, 1, 0, 0, 0, 3, 0, 0, 0, b'o', b'k', 0]);
        assert!(command_of("settings", None).is_err_and(|e| e.contains("--settings")));
        assert!(matches!(command_of("start", None), Ok(Command::Start { at_us: 0 })));
    }
}
