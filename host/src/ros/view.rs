//! `mprd-host view`: a live view of a running fleet in Foxglove. Serves the Foxglove WebSocket
//! protocol (`foxglove.websocket.v1`, github.com/foxglove/ws-protocol) with the channels,
//! schemas (`ros2msg`) and CDR of `drive.mcap` ([`super::topics`]), live from the fleet's Zenoh
//! topics; a robot's channels are advertised when its first state arrives. In Foxglove: "Open
//! connection" → Foxglove WebSocket → `ws://HOST:8765`.
//!
//! A viewer costs the fleet nothing: this process only subscribes, and every client has a
//! bounded queue of its own. A client that reads slowly, or not at all, loses messages (counted,
//! told in a `status` message and at its end), never delays another client or the fleet.

use super::msgs::RosType;
use super::topics::{FleetTopics, Frames, Sink};
use crate::fleet_cmd::FleetArgs;
use anyhow::{anyhow, bail, Context, Result};
use futures_util::{SinkExt, StreamExt};
use serde_json::json;
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, MutexGuard};
use tokio_tungstenite::tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tokio_tungstenite::tungstenite::http::{HeaderValue, StatusCode};
use tokio_tungstenite::tungstenite::Message;

/// The protocol's subprotocol name.
pub const SUBPROTOCOL: &str = "foxglove.websocket.v1";

/// Messages queued for one client at most; beyond, that client's messages are dropped.
pub const CLIENT_QUEUE: usize = 2048;

/// Options of `mprd-host view`.
#[derive(Debug, Clone, clap::Args)]
pub struct ViewArgs {
    #[command(flatten)]
    pub fleet: FleetArgs,
    /// Address to serve on (127.0.0.1: this machine only; 0.0.0.0: every interface).
    #[arg(long, default_value = "127.0.0.1")]
    pub address: std::net::IpAddr,
    /// TCP port to serve on (Foxglove's default 8765; 0: any free port, printed).
    #[arg(long, default_value_t = 8765)]
    pub port: u16,
    /// End after this many seconds (default: until Ctrl-C).
    #[arg(long, allow_hyphen_values = true)]
    pub seconds: Option<f64>,
    /// Prefix of every frame name (e.g. `trio/` for several fleets in one view).
    #[arg(long, default_value = "")]
    pub frame_prefix: String,
}

/// A channel as advertised.
struct Channel {
    id: u16,
    topic: String,
    ty: RosType,
    /// The last message of a latched channel (the plan), sent to each new subscriber: (t_us, CDR).
    last: Option<(u64, Vec<u8>)>,
    latched: bool,
}

impl Channel {
    fn advertisement(&self) -> serde_json::Value {
        json!({
            "id": self.id,
            "topic": self.topic,
            "encoding": "cdr",
            "schemaName": self.ty.name(),
            "schema": self.ty.definition(),
            "schemaEncoding": "ros2msg",
        })
    }
}

/// One connected client.
struct Client {
    id: u64,
    peer: String,
    tx: tokio::sync::mpsc::Sender<Message>,
    /// channel id → the client's subscription id.
    subscriptions: BTreeMap<u16, u32>,
    sent: u64,
    dropped: u64,
    /// `dropped` when the client was last told.
    told: u64,
}

impl Client {
    /// Queues `m` unless the client's queue is full; counts what is dropped.
    fn offer(&mut self, m: Message) {
        match self.tx.try_send(m) {
            Ok(()) => self.sent += 1,
            Err(_) => self.dropped += 1,
        }
    }
}

/// The channels and the clients, shared by the converter and the connections. Every operation
/// under its lock is a `try_send`: nothing waits while it is held.
#[derive(Default)]
pub struct Hub {
    channels: Vec<Channel>,
    clients: Vec<Client>,
    next_client: u64,
}

/// The [`Sink`] that serves every connected client.
#[derive(Clone, Default)]
pub struct ViewSink {
    hub: Arc<Mutex<Hub>>,
}

/// A Message Data frame: opcode 1, subscription id, receive time (ns), payload.
fn data_frame(subscription: u32, t_us: u64, cdr: &[u8]) -> Message {
    let mut b = Vec::with_capacity(13 + cdr.len());
    b.push(0x01);
    b.extend_from_slice(&subscription.to_le_bytes());
    b.extend_from_slice(&t_us.saturating_mul(1000).to_le_bytes());
    b.extend_from_slice(cdr);
    Message::binary(b)
}

fn text(v: serde_json::Value) -> Message {
    Message::text(v.to_string())
}

impl ViewSink {
    fn hub(&self) -> MutexGuard<'_, Hub> {
        self.hub.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Registers a new client: its queue gets the server info and every channel so far.
    fn connect(&self, peer: String) -> (u64, tokio::sync::mpsc::Receiver<Message>) {
        let (tx, rx) = tokio::sync::mpsc::channel(CLIENT_QUEUE);
        let mut hub = self.hub();
        hub.next_client += 1;
        let id = hub.next_client;
        let mut client = Client { id, peer, tx, subscriptions: BTreeMap::new(), sent: 0, dropped: 0, told: 0 };
        client.offer(text(json!({
            "op": "serverInfo",
            "name": format!("mprd-host view {}", env!("CARGO_PKG_VERSION")),
            "capabilities": [],
            "metadata": { "mprd_schema_version": mprd_node::wire::SCHEMA_VERSION.to_string() },
            "sessionId": format!("{}", mprd_node::clock::true_now_us() as u64),
        })));
        let channels: Vec<_> = hub.channels.iter().map(Channel::advertisement).collect();
        if !channels.is_empty() {
            client.offer(text(json!({ "op": "advertise", "channels": channels })));
        }
        hub.clients.push(client);
        (id, rx)
    }

    /// Forgets a client; returns (peer, messages sent, dropped).
    fn disconnect(&self, id: u64) -> Option<(String, u64, u64)> {
        let mut hub = self.hub();
        let i = hub.clients.iter().position(|c| c.id == id)?;
        let c = hub.clients.remove(i);
        Some((c.peer, c.sent, c.dropped))
    }

    /// Handles a client's text message: `subscribe` and `unsubscribe`; anything else gets a
    /// status message that names it.
    fn handle(&self, id: u64, request: &str) {
        let mut hub = self.hub();
        let Hub { channels, clients, .. } = &mut *hub;
        let Some(client) = clients.iter_mut().find(|c| c.id == id) else { return };
        let warn = |client: &mut Client, message: String| {
            client.offer(text(json!({ "op": "status", "level": 1, "message": message })));
        };
        let v: serde_json::Value = match serde_json::from_str(request) {
            Ok(v) => v,
            Err(e) => return warn(client, format!("not a JSON message: {e}")),
        };
        match v.get("op").and_then(|o| o.as_str()) {
            Some("subscribe") => {
                let Some(list) = v.get("subscriptions").and_then(|s| s.as_array()) else {
                    return warn(client, "subscribe without `subscriptions`".into());
                };
                for s in list {
                    let sub = s.get("id").and_then(|i| i.as_u64()).and_then(|i| u32::try_from(i).ok());
                    let ch = s.get("channelId").and_then(|i| i.as_u64()).and_then(|i| u16::try_from(i).ok());
                    let (Some(sub), Some(ch)) = (sub, ch) else {
                        warn(client, format!("subscription {s}: `id` and `channelId` must be numbers"));
                        continue;
                    };
                    let Some(channel) = channels.iter().find(|c| c.id == ch) else {
                        warn(client, format!("subscription {sub}: no channel {ch}"));
                        continue;
                    };
                    if client.subscriptions.values().any(|s| *s == sub) {
                        warn(client, format!("subscription id {sub} is already in use"));
                        continue;
                    }
                    client.subscriptions.insert(ch, sub);
                    if let Some((t_us, cdr)) = channel.last.as_ref().filter(|_| channel.latched) {
                        client.offer(data_frame(sub, *t_us, cdr));
                    }
                }
            }
            Some("unsubscribe") => {
                let ids: Vec<u32> = v
                    .get("subscriptionIds")
                    .and_then(|s| s.as_array())
                    .map(|a| a.iter().filter_map(|i| i.as_u64()).filter_map(|i| u32::try_from(i).ok()).collect())
                    .unwrap_or_default();
                client.subscriptions.retain(|_, sub| !ids.contains(sub));
            }
            Some(op) => warn(client, format!("operation '{op}' is not supported by this server")),
            None => warn(client, "a message without `op`".into()),
        }
    }

    /// Tells every client that lost messages since it was last told (a `status` warning).
    fn tell_drops(&self) {
        let mut hub = self.hub();
        for c in &mut hub.clients {
            if c.dropped > c.told {
                let lost = c.dropped - c.told;
                c.told = c.dropped;
                let m = format!("{lost} messages dropped: this client does not keep up (queue of {CLIENT_QUEUE})");
                let _ = c.tx.try_send(text(json!({ "op": "status", "level": 1, "message": m })));
            }
        }
    }

    /// Clients connected, and messages dropped in all (for the end's summary).
    fn totals(&self) -> (usize, u64) {
        let hub = self.hub();
        (hub.clients.len(), hub.clients.iter().map(|c| c.dropped).sum())
    }
}

impl Sink for ViewSink {
    fn channel(&mut self, topic: &str, ty: RosType, latched: bool) -> Result<u16> {
        let mut hub = self.hub();
        if let Some(c) = hub.channels.iter().find(|c| c.topic == topic && c.ty == ty) {
            return Ok(c.id);
        }
        let id = u16::try_from(hub.channels.len() + 1).map_err(|_| anyhow!("more than 65535 channels"))?;
        let channel = Channel { id, topic: topic.to_string(), ty, last: None, latched };
        let advertise = json!({ "op": "advertise", "channels": [channel.advertisement()] }).to_string();
        hub.channels.push(channel);
        for c in &mut hub.clients {
            c.offer(Message::text(advertise.clone()));
        }
        Ok(id)
    }

    fn message(&mut self, channel: u16, t_us: u64, cdr: &[u8]) -> Result<()> {
        let mut hub = self.hub();
        let Hub { channels, clients, .. } = &mut *hub;
        if let Some(c) = channels.iter_mut().find(|c| c.id == channel && c.latched) {
            c.last = Some((t_us, cdr.to_vec()));
        }
        for c in clients.iter_mut() {
            if let Some(sub) = c.subscriptions.get(&channel).copied() {
                c.offer(data_frame(sub, t_us, cdr));
            }
        }
        Ok(())
    }
}

/// Chooses `foxglove.websocket.v1` among the client's subprotocols; refuses a client that does
/// not offer it.
fn choose_subprotocol(request: &Request, mut response: Response) -> Result<Response, ErrorResponse> {
    let offered = request
        .headers()
        .get_all("Sec-WebSocket-Protocol")
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .any(|p| p.trim() == SUBPROTOCOL);
    if !offered {
        let mut refusal = ErrorResponse::new(Some(format!("this server speaks only the {SUBPROTOCOL} subprotocol\n")));
        *refusal.status_mut() = StatusCode::BAD_REQUEST;
        return Err(refusal);
    }
    response.headers_mut().insert("Sec-WebSocket-Protocol", HeaderValue::from_static(SUBPROTOCOL));
    Ok(response)
}

/// Serves one client until it leaves: its queue to the socket, its requests to the hub.
async fn serve(sink: ViewSink, stream: tokio::net::TcpStream, peer: std::net::SocketAddr) {
    let _ = stream.set_nodelay(true);
    let ws = match tokio::time::timeout(
        std::time::Duration::from_secs(5),
        tokio_tungstenite::accept_hdr_async(stream, choose_subprotocol),
    )
    .await
    {
        Ok(Ok(ws)) => ws,
        Ok(Err(e)) => return eprintln!("mprd-host view: {peer}: not a Foxglove WebSocket client: {e}"),
        Err(_) => return eprintln!("mprd-host view: {peer}: no WebSocket handshake within 5 s"),
    };
    let (mut write, mut read) = ws.split();
    let (id, mut queue) = sink.connect(peer.to_string());
    eprintln!("mprd-host view: {peer} connected");
    let writer = tokio::spawn(async move {
        while let Some(m) = queue.recv().await {
            if write.send(m).await.is_err() {
                break;
            }
        }
    });
    while let Some(m) = read.next().await {
        match m {
            Ok(Message::Text(t)) => sink.handle(id, t.as_str()),
            Ok(Message::Close(_)) | Err(_) => break,
            Ok(_) => {}
        }
    }
    writer.abort();
    if let Some((peer, sent, dropped)) = sink.disconnect(id) {
        eprintln!("mprd-host view: {peer} left: {sent} messages sent, {dropped} dropped");
    }
}

/// Runs the view until Ctrl-C (or `--seconds`).
pub async fn run(args: &ViewArgs) -> Result<()> {
    if args.seconds.is_some_and(|s| !(s.is_finite() && s > 0.0)) {
        bail!("--seconds must be a positive number of seconds");
    }
    let frames = Frames::new(&args.frame_prefix).map_err(|e| anyhow!(e))?;
    let address = std::net::SocketAddr::new(args.address, args.port);
    let listener =
        tokio::net::TcpListener::bind(address).await.with_context(|| format!("cannot serve on {address}"))?;
    let bound = listener.local_addr().context("the server's address")?;
    let mut live = super::live::LiveFleet::open(&args.fleet).await?;
    let fleet = args.fleet.fleet.clone();
    let sink = ViewSink::default();
    let mut topics = FleetTopics::new(sink.clone(), &fleet, frames)?;
    // Printed on stdout, alone on its line, so that scripts (and `launch --view`) can read it.
    println!("ws://{bound}");
    eprintln!("mprd-host view: fleet '{fleet}' live on ws://{bound} (Foxglove: Open connection → Foxglove WebSocket)");
    let accept_sink = sink.clone();
    let acceptor = tokio::spawn(async move {
        loop {
            match listener.accept().await {
                Ok((stream, peer)) => {
                    tokio::spawn(serve(accept_sink.clone(), stream, peer));
                }
                Err(e) => {
                    eprintln!("mprd-host view: cannot accept a connection: {e}");
                    tokio::time::sleep(std::time::Duration::from_millis(100)).await;
                }
            }
        }
    });
    let deadline = args.seconds.map(|v| tokio::time::Instant::now() + std::time::Duration::from_secs_f64(v));
    let outcome = live
        .run(&mut topics, deadline, |t| {
            t.sink_mut().tell_drops();
            Ok(())
        })
        .await;
    acceptor.abort();
    let lost = live.close().await;
    let (clients, dropped) = sink.totals();
    eprintln!(
        "mprd-host view: ended ({clients} clients connected, {dropped} messages dropped for slow clients, {lost} fleet samples dropped)"
    );
    outcome
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frames(rx: &mut tokio::sync::mpsc::Receiver<Message>) -> Vec<Message> {
        std::iter::from_fn(|| rx.try_recv().ok()).collect()
    }

    fn json_of(m: &Message) -> serde_json::Value {
        match m {
            Message::Text(t) => serde_json::from_str(t.as_str()).unwrap_or_default(),
            _ => serde_json::Value::Null,
        }
    }

    #[test]
    fn clients_get_server_info_channels_as_they_come_and_only_what_they_subscribed() {
        let mut sink = ViewSink::default();
        let odom = sink.channel("/f/odom", RosType::Odometry, false).unwrap_or(0);
        let (a, mut rx) = sink.connect("a".into());
        let first = frames(&mut rx);
        assert_eq!(json_of(&first[0])["op"], "serverInfo");
        assert_eq!(json_of(&first[1])["channels"][0]["topic"], "/f/odom");
        assert_eq!(json_of(&first[1])["channels"][0]["schemaEncoding"], "ros2msg");
        // A robot joins: its channel is advertised to the connected client.
        let joint = sink.channel("/f/r/joint_states", RosType::JointState, false).unwrap_or(0);
        assert_eq!(json_of(&frames(&mut rx)[0])["channels"][0]["id"], joint);
        // Not subscribed: nothing.
        let _ = sink.message(odom, 5, &[0, 1, 0, 0, 9]);
        assert!(frames(&mut rx).is_empty());
        sink.handle(a, &json!({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": odom}]}).to_string());
        let _ = sink.message(odom, 5, &[0, 1, 0, 0, 9]);
        let _ = sink.message(joint, 5, &[0, 1, 0, 0, 8]);
        let got = frames(&mut rx);
        assert_eq!(got.len(), 1);
        let Message::Binary(b) = &got[0] else { panic!("{got:?}") };
        assert_eq!(&b[..], &[1, 7, 0, 0, 0, 0x88, 0x13, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 9]);
        sink.handle(a, &json!({"op": "unsubscribe", "subscriptionIds": [7]}).to_string());
        let _ = sink.message(odom, 6, &[0, 1, 0, 0]);
        assert!(frames(&mut rx).is_empty());
        // Bad requests are told, not fatal.
        sink.handle(a, "{nonsense");
        sink.handle(a, &json!({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 999}]}).to_string());
        let told: Vec<_> = frames(&mut rx).iter().map(|m| json_of(m)["message"].to_string()).collect();
        assert!(told[0].contains("not a JSON message"), "{told:?}");
        assert!(told[1].contains("no channel 999"), "{told:?}");
    }

    #[test]
    fn a_latched_channel_gives_its_last_message_to_a_late_subscriber() {
        let mut sink = ViewSink::default();
        let plan = sink.channel("/f/plan", RosType::Path, true).unwrap_or(0);
        let _ = sink.message(plan, 1, &[0, 1, 0, 0, 1]);
        let _ = sink.message(plan, 2, &[0, 1, 0, 0, 2]);
        let (a, mut rx) = sink.connect("a".into());
        frames(&mut rx);
        sink.handle(a, &json!({"op": "subscribe", "subscriptions": [{"id": 0, "channelId": plan}]}).to_string());
        let got = frames(&mut rx);
        let Some(Message::Binary(b)) = got.first() else { panic!("{got:?}") };
        assert_eq!(b.last(), Some(&2));
    }

    #[test]
    fn a_client_that_does_not_read_loses_its_own_messages_counted_and_no_one_elses() {
        let mut sink = ViewSink::default();
        let cmd = sink.channel("/f/cmd", RosType::TwistStamped, false).unwrap_or(0);
        let (slow, _slow_rx) = sink.connect("slow".into());
        let (fast, mut fast_rx) = sink.connect("fast".into());
        for id in [slow, fast] {
            sink.handle(id, &json!({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": cmd}]}).to_string());
        }
        frames(&mut fast_rx);
        let n = CLIENT_QUEUE as u64 + 500;
        let mut received = 0u64;
        for k in 0..n {
            let _ = sink.message(cmd, k, &[0, 1, 0, 0]);
            received += frames(&mut fast_rx).len() as u64;
        }
        assert_eq!(received, n, "the reading client got every message");
        let (clients, dropped) = sink.totals();
        assert_eq!(clients, 2);
        // The slow client's queue held the server info, the advertisement and CLIENT_QUEUE − 2
        // messages; the rest were dropped and counted.
        assert_eq!(dropped, n - (CLIENT_QUEUE as u64 - 2));
        assert_eq!(sink.disconnect(slow).map(|(_, _, d)| d), Some(dropped));
    }
}
