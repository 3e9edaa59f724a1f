//! `mprd-can-hub`: a socketcand server (see [`crate::socketcand`]) whose buses are virtual
//! buses, for simulation and tests across processes. Every client that opens a channel becomes
//! an endpoint (controller) of that channel's [`VirtualBus`]: a frame one client sends reaches
//! every other client of the channel in arbitration order, after its exact bit time, hit by the
//! injected faults, and time-stamped on the hub's clock (µs since the Unix epoch). A client's own
//! frames go on the bus in the order it sent them, as SocketCAN's queue sends them.
//!
//! Every wait is bounded: the handshake by [`HANDSHAKE_TIMEOUT`], and a client that stops
//! reading for [`WRITE_TIMEOUT`] is disconnected (with a line in the log) rather than buffered
//! for.

use crate::bus::CanBus;
use crate::socketcand::{frame_line, Decoder, Message, HANDSHAKE_TIMEOUT};
use crate::virtual_bus::{FaultAction, FaultRule, VirtualBus, VirtualEndpoint};
use std::collections::HashMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime, UNIX_EPOCH};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::tcp::{OwnedReadHalf, OwnedWriteHalf};
use tokio::time::Instant;

/// How long a client may leave the frames for it unread before it is disconnected.
pub const WRITE_TIMEOUT: Duration = Duration::from_secs(1);

/// What the hub's buses are like.
#[derive(Debug, Clone)]
pub struct HubConfig {
    /// Bit rate of every channel (bit/s).
    pub bitrate: u32,
    /// Faults injected on every channel.
    pub faults: Vec<FaultRule>,
    /// Seed of the fault draws.
    pub seed: u64,
    /// Most clients connected at once.
    pub max_clients: usize,
}

impl Default for HubConfig {
    fn default() -> Self {
        HubConfig { bitrate: 1_000_000, faults: Vec::new(), seed: 1, max_clients: 64 }
    }
}

/// Parses a fault rule `IDS:ACTION[:PROBABILITY[:COUNT]]`: IDS one identifier or a range
/// `FIRST-LAST` (hex with `0x`, else decimal), ACTION `drop`, `corrupt` or `delay=MS`.
pub fn parse_fault(text: &str) -> Result<FaultRule, String> {
    let form = "expected IDS:ACTION[:PROBABILITY[:COUNT]], e.g. 0x181-0x186:drop:0.1 or 0x080:delay=2";
    let mut parts = text.split(':');
    let (Some(ids), Some(action)) = (parts.next(), parts.next()) else {
        return Err(format!("--fault '{text}': {form}"));
    };
    let id = |s: &str| -> Result<u16, String> {
        let v = match s.strip_prefix("0x").or_else(|| s.strip_prefix("0X")) {
            Some(h) => u16::from_str_radix(h, 16).ok(),
            None => s.parse::<u16>().ok(),
        };
        v.filter(|v| *v <= 0x7FF).ok_or_else(|| format!("--fault '{text}': identifier '{s}' is not 0 to 0x7FF"))
    };
    let ids = match ids.split_once('-') {
        Some((a, b)) => id(a)?..=id(b)?,
        None => id(ids)?..=id(ids)?,
    };
    if ids.is_empty() {
        return Err(format!("--fault '{text}': the identifier range is empty"));
    }
    let action = match action {
        "drop" => FaultAction::Drop,
        "corrupt" => FaultAction::Corrupt,
        a => match a.strip_prefix("delay=").and_then(|ms| ms.parse::<f64>().ok()) {
            Some(ms) if ms.is_finite() && (0.0..=10_000.0).contains(&ms) => {
                FaultAction::Delay(Duration::from_secs_f64(ms / 1000.0))
            }
            _ => return Err(format!("--fault '{text}': action '{a}': expected drop, corrupt or delay=MS (0–10000)")),
        },
    };
    let probability = match parts.next() {
        Some(p) => p
            .parse::<f64>()
            .ok()
            .filter(|p| (0.0..=1.0).contains(p))
            .ok_or_else(|| format!("--fault '{text}': probability '{p}' is not 0 to 1"))?,
        None => 1.0,
    };
    let remaining = match parts.next() {
        Some(n) => Some(n.parse::<u32>().map_err(|_| format!("--fault '{text}': count '{n}' is not a whole number"))?),
        None => None,
    };
    if parts.next().is_some() {
        return Err(format!("--fault '{text}': {form}"));
    }
    Ok(FaultRule { ids, action, probability, remaining })
}

/// The hub's shared state.
struct Hub {
    cfg: HubConfig,
    channels: Mutex<HashMap<String, VirtualBus>>,
    clients: AtomicUsize,
    /// The hub's clock: an instant and its time since the Unix epoch (µs).
    anchor: (Instant, u64),
}

impl Hub {
    fn endpoint(&self, channel: &str) -> VirtualEndpoint {
        let mut channels = self.channels.lock().unwrap_or_else(|p| p.into_inner());
        let bus = channels.entry(channel.to_string()).or_insert_with(|| {
            let bus = VirtualBus::new(self.cfg.bitrate);
            bus.seed(self.cfg.seed);
            for rule in &self.cfg.faults {
                bus.add_fault(rule.clone());
            }
            bus
        });
        bus.endpoint()
    }

    fn unix_micros(&self, at: Instant) -> u64 {
        let (instant, micros) = self.anchor;
        match at.checked_duration_since(instant) {
            Some(d) => micros + d.as_micros() as u64,
            None => micros.saturating_sub(instant.duration_since(at).as_micros() as u64),
        }
    }
}

/// Serves socketcand clients on `listener` until the runtime ends (or accepting fails).
pub async fn serve(listener: tokio::net::TcpListener, cfg: HubConfig) -> std::io::Result<()> {
    let now = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_micros() as u64);
    let hub = Arc::new(Hub {
        cfg,
        channels: Mutex::new(HashMap::new()),
        clients: AtomicUsize::new(0),
        anchor: (Instant::now(), now),
    });
    loop {
        let (stream, peer) = listener.accept().await?;
        let hub = hub.clone();
        tokio::spawn(async move {
            if let Err(why) = client(stream, &hub).await {
                tracing::info!("{peer}: {why}");
            }
        });
    }
}

/// One client, from the greeting to its end (the reason it ended, in words).
async fn client(stream: tokio::net::TcpStream, hub: &Hub) -> Result<(), String> {
    let _ = stream.set_nodelay(true);
    let (mut rd, mut wr) = stream.into_split();
    if hub.clients.fetch_add(1, Ordering::AcqRel) >= hub.cfg.max_clients {
        hub.clients.fetch_sub(1, Ordering::AcqRel);
        let _ = wr.write_all(b"< error too many clients >").await;
        return Err(format!("refused: {} clients are connected", hub.cfg.max_clients));
    }
    let result = serve_client(&mut rd, &mut wr, hub).await;
    hub.clients.fetch_sub(1, Ordering::AcqRel);
    result
}

async fn write(wr: &mut OwnedWriteHalf, bytes: &[u8]) -> Result<(), String> {
    match tokio::time::timeout(WRITE_TIMEOUT, wr.write_all(bytes)).await {
        Ok(Ok(())) => Ok(()),
        Ok(Err(e)) => Err(format!("cannot write: {e}")),
        Err(_) => Err(format!("left its frames unread for {WRITE_TIMEOUT:?}: disconnected")),
    }
}

async fn serve_client(rd: &mut OwnedReadHalf, wr: &mut OwnedWriteHalf, hub: &Hub) -> Result<(), String> {
    write(wr, b"< hi >").await?;
    let mut decoder = Decoder::default();
    let mut chunk = [0u8; 4096];
    // The handshake: open a channel, then raw mode, within the bound.
    let deadline = Instant::now() + HANDSHAKE_TIMEOUT;
    let mut endpoint: Option<VirtualEndpoint> = None;
    let mut raw = false;
    while !raw {
        while let Some(m) = decoder.next_message() {
            match (m, endpoint.is_some()) {
                (Ok(Message::Open(channel)), false) => match crate::can_log::check_channel(&channel) {
                    Ok(()) => {
                        endpoint = Some(hub.endpoint(&channel));
                        write(wr, b"< ok >").await?;
                    }
                    Err(e) => write(wr, format!("< error {e} >").as_bytes()).await?,
                },
                (Ok(Message::RawMode), true) => {
                    raw = true;
                    write(wr, b"< ok >").await?;
                    break;
                }
                (Ok(m), _) => write(wr, format!("< error unexpected {m:?} before raw mode >").as_bytes()).await?,
                (Err(e), _) => write(wr, format!("< error {} >", e.why).as_bytes()).await?,
            }
        }
        if raw {
            break;
        }
        let n = match tokio::time::timeout_at(deadline, rd.read(&mut chunk)).await {
            Ok(Ok(0)) => return Err("left during the handshake".into()),
            Ok(Ok(n)) => n,
            Ok(Err(e)) => return Err(format!("cannot read: {e}")),
            Err(_) => {
                let _ = write(wr, b"< error no open and rawmode in time >").await;
                return Err(format!("no open and rawmode within {HANDSHAKE_TIMEOUT:?}"));
            }
        };
        decoder.push(&chunk[..n]);
    }
    let Some(mut endpoint) = endpoint else { return Err("raw mode without a channel".into()) };
    let mut line = String::with_capacity(64);
    let mut bad = 0u64;
    loop {
        while let Some(m) = decoder.next_message() {
            match m {
                Ok(Message::Send(frame)) => {
                    if let Err(e) = endpoint.send(frame).await {
                        write(wr, format!("< error {e} >").as_bytes()).await?;
                    }
                }
                Ok(Message::Other(_)) | Ok(Message::Ok) | Ok(Message::Hi) | Ok(Message::Frame { .. }) => {}
                Ok(m) => write(wr, format!("< error unexpected {m:?} in raw mode >").as_bytes()).await?,
                Err(e) => {
                    bad += 1;
                    if bad <= 10 {
                        tracing::warn!("a client sent {e}");
                    }
                    write(wr, format!("< error {} >", e.why).as_bytes()).await?;
                }
            }
        }
        tokio::select! {
            r = rd.read(&mut chunk) => match r {
                Ok(0) => return Ok(()),
                Ok(n) => decoder.push(&chunk[..n]),
                Err(e) => return Err(format!("cannot read: {e}")),
            },
            f = endpoint.recv() => match f {
                Ok(tf) => {
                    line.clear();
                    frame_line(&mut line, &tf.frame, hub.unix_micros(tf.at));
                    write(wr, line.as_bytes()).await?;
                }
                Err(e) => return Err(format!("the bus: {e}")),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::socketcand::{SocketcandAddress, SocketcandBus};
    use crate::CanFrame;

    #[test]
    fn fault_rules_parse_and_bad_ones_say_why() {
        let r = parse_fault("0x181-0x186:drop:0.25:3").expect("valid");
        assert_eq!((r.ids, r.action, r.probability, r.remaining), (0x181..=0x186, FaultAction::Drop, 0.25, Some(3)));
        let r = parse_fault("128:delay=2.5").expect("valid");
        assert_eq!((r.ids, r.action, r.probability), (128..=128, FaultAction::Delay(Duration::from_micros(2500)), 1.0));
        assert_eq!(parse_fault("0x080:corrupt").map(|r| r.action), Ok(FaultAction::Corrupt));
        for (bad, says) in [
            ("0x800:drop", "identifier '0x800'"),
            ("0x181", "expected IDS"),
            ("0x181:explode", "action 'explode'"),
            ("0x181:drop:2", "probability '2'"),
            ("0x181:drop:1:x", "count 'x'"),
            ("0x190-0x180:drop", "empty"),
            ("0x181:delay=-1", "delay=MS"),
        ] {
            let e = parse_fault(bad).err().unwrap_or_default();
            assert!(e.contains(says), "{bad}: {e}");
        }
    }

    async fn hub(cfg: HubConfig) -> u16 {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.expect("bind");
        let port = listener.local_addr().expect("addr").port();
        tokio::spawn(serve(listener, cfg));
        port
    }

    /// Connects off the runtime's thread (the handshake blocks) and comes back to it.
    async fn connect(port: u16, channel: &str) -> SocketcandBus {
        let a = SocketcandAddress { host: "127.0.0.1".into(), port, channel: channel.into() };
        let handle = tokio::runtime::Handle::current();
        tokio::task::spawn_blocking(move || {
            let _on = handle.enter();
            SocketcandBus::connect(&a)
        })
        .await
        .expect("joined")
        .expect("connected")
    }

    fn f(id: u16, data: &[u8]) -> CanFrame {
        CanFrame::new(id, data).expect("frame")
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn frames_cross_the_hub_to_every_other_client_of_the_channel_in_arbitration_order() {
        let port = hub(HubConfig::default()).await;
        let a = connect(port, "can0").await;
        let mut b = connect(port, "can0").await;
        let mut c = connect(port, "can0").await;
        let mut other = connect(port, "can1").await;
        // One burst from a, in the order sent (FIFO from one sender); a frame from c.
        for frame in [f(0x305, &[5; 8]), f(0x181, &[1, 2]), f(0x080, &[])] {
            a.send(frame).await.expect("sent");
        }
        c.send(f(0x7FF, &[9])).await.expect("sent");
        let mut got = Vec::new();
        for _ in 0..4 {
            got.push(
                tokio::time::timeout(Duration::from_secs(5), b.recv()).await.expect("in time").expect("frame").frame,
            );
        }
        let from_a: Vec<CanFrame> = got.iter().copied().filter(|g| g.id() != 0x7FF).collect();
        assert_eq!(from_a, [f(0x305, &[5; 8]), f(0x181, &[1, 2]), f(0x080, &[])], "{got:?}");
        assert!(got.contains(&f(0x7FF, &[9])), "{got:?}");
        // c got a's frames but not its own.
        for want in [0x305, 0x181, 0x080] {
            let t = tokio::time::timeout(Duration::from_secs(5), c.recv()).await.expect("in time").expect("frame");
            assert_eq!(t.frame.id(), want);
        }
        // Another channel is another bus.
        assert!(tokio::time::timeout(Duration::from_millis(200), other.recv()).await.is_err());
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn injected_faults_hit_the_frames_they_name() {
        let cfg = HubConfig { faults: vec![parse_fault("0x181:drop:1:1").expect("rule")], ..HubConfig::default() };
        let port = hub(cfg).await;
        let a = connect(port, "can0").await;
        let mut b = connect(port, "can0").await;
        for frame in [f(0x181, &[1]), f(0x181, &[2]), f(0x182, &[3])] {
            a.send(frame).await.expect("sent");
        }
        let first = tokio::time::timeout(Duration::from_secs(5), b.recv()).await.expect("in time").expect("frame");
        let second = tokio::time::timeout(Duration::from_secs(5), b.recv()).await.expect("in time").expect("frame");
        assert_eq!([first.frame, second.frame], [f(0x181, &[2]), f(0x182, &[3])], "the first 0x181 is dropped, once");
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_hub_that_goes_away_ends_receiving_with_an_error_naming_it() {
        // A hub process that dies closes the socket: a server that greets, passes one frame, closes.
        let server = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
        let port = server.local_addr().expect("addr").port();
        let closer = std::thread::spawn(move || {
            use std::io::{Read, Write};
            if let Ok((mut s, _)) = server.accept() {
                let mut buf = [0u8; 256];
                let _ = s.write_all(b"< hi >");
                let _ = s.read(&mut buf);
                let _ = s.write_all(b"< ok >");
                let _ = s.read(&mut buf);
                let _ = s.write_all(b"< ok >< frame 080 1.000000  >");
                std::thread::sleep(Duration::from_millis(50));
            }
        });
        let mut b = connect(port, "can0").await;
        let first = tokio::time::timeout(Duration::from_secs(5), b.recv()).await.expect("in time").expect("frame");
        assert_eq!(first.frame, f(0x080, &[]));
        let e =
            tokio::time::timeout(Duration::from_secs(5), b.recv()).await.expect("in time").err().map(|e| e.to_string());
        assert!(
            e.as_deref().is_some_and(|e| e.contains("closed the connection") && e.contains(&port.to_string())),
            "{e:?}"
        );
        let _ = closer.join();
    }
}
