//! socketcand's ASCII protocol over TCP (linux-can/socketcand, raw mode): how people reach a
//! remote SocketCAN interface, and how python-can's `socketcand` interface talks. A session:
//!
//! ```text
//! server: < hi >
//! client: < open can0 >          server: < ok >
//! client: < rawmode >            server: < ok >
//! client: < send 181 8 0 E1 F5 5 A0 86 1 0 >              (identifier, DLC and bytes in hex)
//! server: < frame 181 1766389234.012345 00E1F505A0860100 >  (identifier, time, data)
//! ```
//!
//! [`Decoder`] takes the messages out of a byte stream (bounded: a message longer than
//! [`MAX_MESSAGE`] is an error, not a growing buffer); [`send_line`] and [`frame_line`] write
//! them; [`SocketcandBus`] is a [`CanBus`] on a socketcand server (`mprd-can-hub` or the real
//! daemon). Only classic frames with 11-bit identifiers are supported, as everywhere in mprd.

use crate::bus::{BusError, CanBus, TimedFrame};
use crate::frame::CanFrame;
use std::fmt::Write as _;
use std::io::{Read, Write};
use std::net::ToSocketAddrs;
use std::sync::Arc;
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::time::Instant;

/// The longest message accepted (characters between and including `<` and `>`); a
/// `< frame … >` of eight bytes has about 50.
pub const MAX_MESSAGE: usize = 256;

/// One socketcand message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Message {
    /// The server's greeting.
    Hi,
    /// A command was accepted.
    Ok,
    /// A command was refused, with the server's words.
    Error(String),
    /// The client opens a bus by its interface name.
    Open(String),
    /// The client switches to raw mode (every frame, both ways).
    RawMode,
    /// The client sends a frame.
    Send(CanFrame),
    /// The server passes on a received frame, with its receive time (µs since the Unix epoch on
    /// the server's clock).
    Frame {
        /// The frame.
        frame: CanFrame,
        /// Receive time (µs since the Unix epoch, server clock).
        micros: u64,
    },
    /// Any other command (its first word), which raw mode does not use.
    Other(String),
}

/// A message that cannot be understood, with what was received.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("socketcand message '{text}': {why}")]
pub struct ProtocolError {
    /// What was received (cut to [`MAX_MESSAGE`] characters).
    pub text: String,
    /// What is wrong with it.
    pub why: String,
}

fn bad(text: &str, why: impl Into<String>) -> ProtocolError {
    ProtocolError { text: text.chars().take(MAX_MESSAGE).collect(), why: why.into() }
}

fn hex_u32(text: &str, whole: &str, what: &str, max: u32) -> Result<u32, ProtocolError> {
    match u32::from_str_radix(text, 16) {
        Ok(v) if v <= max => Ok(v),
        _ => Err(bad(whole, format!("{what} '{text}' is not a hex number up to {max:X}"))),
    }
}

fn identifier(text: &str, whole: &str) -> Result<u16, ProtocolError> {
    if text.len() > 3 {
        return Err(bad(whole, format!("identifier '{text}': only 11-bit identifiers are supported")));
    }
    hex_u32(text, whole, "identifier", 0x7FF).map(|v| v as u16)
}

fn frame(id: u16, data: &[u8], whole: &str) -> Result<CanFrame, ProtocolError> {
    CanFrame::new(id, data).map_err(|e| bad(whole, e.to_string()))
}

/// Parses the text between `<` and `>` (`whole` is the message, for errors).
pub fn parse(inner: &str, whole: &str) -> Result<Message, ProtocolError> {
    let mut words = inner.split_ascii_whitespace();
    let Some(command) = words.next() else { return Err(bad(whole, "empty message")) };
    match command {
        "hi" => Ok(Message::Hi),
        "ok" => Ok(Message::Ok),
        "error" => Ok(Message::Error(words.collect::<Vec<_>>().join(" "))),
        "rawmode" => Ok(Message::RawMode),
        "open" => match (words.next(), words.next()) {
            (Some(ch), None) => Ok(Message::Open(ch.to_string())),
            _ => Err(bad(whole, "open takes one interface name")),
        },
        "send" => {
            let id = identifier(words.next().ok_or_else(|| bad(whole, "send without identifier"))?, whole)?;
            let dlc = hex_u32(words.next().ok_or_else(|| bad(whole, "send without DLC"))?, whole, "DLC", 8)? as usize;
            let mut data = [0u8; 8];
            let mut n = 0;
            for w in words {
                if n == 8 {
                    return Err(bad(whole, "more than 8 data bytes"));
                }
                data[n] = hex_u32(w, whole, "data byte", 0xFF)? as u8;
                n += 1;
            }
            if n != dlc {
                return Err(bad(whole, format!("DLC {dlc} but {n} data bytes")));
            }
            frame(id, &data[..n], whole).map(Message::Send)
        }
        "frame" => {
            let id = identifier(words.next().ok_or_else(|| bad(whole, "frame without identifier"))?, whole)?;
            let time = words.next().ok_or_else(|| bad(whole, "frame without time"))?;
            let micros = parse_time(time).ok_or_else(|| bad(whole, format!("time '{time}' is not SECONDS.MICROS")))?;
            let hex = words.next().unwrap_or("");
            if words.next().is_some() || hex.len() % 2 == 1 || hex.len() > 16 {
                return Err(bad(whole, "data must be up to 8 bytes as one hex word"));
            }
            let mut data = [0u8; 8];
            for (i, b) in data.iter_mut().take(hex.len() / 2).enumerate() {
                *b = hex_u32(&hex[2 * i..2 * i + 2], whole, "data byte", 0xFF)? as u8;
            }
            frame(id, &data[..hex.len() / 2], whole).map(|frame| Message::Frame { frame, micros })
        }
        other => Ok(Message::Other(other.to_string())),
    }
}

/// `SECONDS.FRACTION` (up to 6 fraction digits) as µs.
fn parse_time(text: &str) -> Option<u64> {
    let (secs, frac) = text.split_once('.').unwrap_or((text, ""));
    if secs.is_empty() || frac.len() > 6 || !secs.bytes().chain(frac.bytes()).all(|b| b.is_ascii_digit()) {
        return None;
    }
    let secs: u64 = secs.parse().ok()?;
    let frac: u64 = if frac.is_empty() { 0 } else { frac.parse::<u64>().ok()? * 10u64.pow(6 - frac.len() as u32) };
    secs.checked_mul(1_000_000)?.checked_add(frac)
}

/// Takes socketcand messages out of a byte stream.
#[derive(Debug)]
pub struct Decoder {
    buf: Vec<u8>,
}

impl Default for Decoder {
    fn default() -> Self {
        Decoder { buf: Vec::with_capacity(4 * MAX_MESSAGE) }
    }
}

impl Decoder {
    /// Appends received bytes.
    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// The next complete message, if any; bytes outside `< … >`, a message that is not text or
    /// too long, or one that does not parse, come out as an error (and are skipped).
    pub fn next_message(&mut self) -> Option<Result<Message, ProtocolError>> {
        let start = self.buf.iter().position(|&b| !b.is_ascii_whitespace());
        let Some(start) = start else {
            self.buf.clear();
            return None;
        };
        if self.buf[start] != b'<' {
            // Garbage up to the next '<' (or all of it).
            let end = self.buf[start..].iter().position(|&b| b == b'<').map_or(self.buf.len(), |p| start + p);
            let text = String::from_utf8_lossy(&self.buf[start..end]).into_owned();
            self.buf.drain(..end);
            return Some(Err(bad(&text, "not inside '< … >'")));
        }
        let Some(len) = self.buf[start..].iter().position(|&b| b == b'>') else {
            if self.buf.len() - start > MAX_MESSAGE {
                let text = String::from_utf8_lossy(&self.buf[start..]).into_owned();
                self.buf.clear();
                return Some(Err(bad(&text, format!("no '>' within {MAX_MESSAGE} characters"))));
            }
            return None;
        };
        let end = start + len + 1;
        let result = match std::str::from_utf8(&self.buf[start..end]) {
            Ok(whole) if end - start <= MAX_MESSAGE => parse(&whole[1..whole.len() - 1], whole),
            Ok(whole) => Err(bad(whole, format!("longer than {MAX_MESSAGE} characters"))),
            Err(_) => Err(bad(&String::from_utf8_lossy(&self.buf[start..end]), "not ASCII text")),
        };
        self.buf.drain(..end);
        Some(result)
    }
}

/// Appends the `< send … >` of `frame` to `line`.
pub fn send_line(line: &mut String, frame: &CanFrame) {
    let _ = write!(line, "< send {:03X} {:X}", frame.id(), frame.len());
    for b in frame.data() {
        let _ = write!(line, " {b:02X}");
    }
    line.push_str(" >");
}

/// Appends the `< frame … >` of `frame`, received at `micros` (µs since the Unix epoch), to
/// `line`.
pub fn frame_line(line: &mut String, frame: &CanFrame, micros: u64) {
    let _ = write!(line, "< frame {:03X} {}.{:06} ", frame.id(), micros / 1_000_000, micros % 1_000_000);
    for b in frame.data() {
        let _ = write!(line, "{b:02X}");
    }
    line.push_str(" >");
}

/// Where a bus is: `HOST:PORT:CHANNEL` (an IPv6 host in brackets).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SocketcandAddress {
    /// Host name or address, as given.
    pub host: String,
    /// TCP port.
    pub port: u16,
    /// The interface name the server opens.
    pub channel: String,
}

impl SocketcandAddress {
    /// Parses `HOST:PORT:CHANNEL`; an error names what is wrong.
    pub fn parse(text: &str) -> Result<Self, String> {
        let form = "expected HOST:PORT:CHANNEL, e.g. 127.0.0.1:29536:can0";
        let (rest, channel) = text.rsplit_once(':').ok_or_else(|| format!("'{text}': {form}"))?;
        let (host, port) = rest.rsplit_once(':').ok_or_else(|| format!("'{text}': {form}"))?;
        if host.is_empty() {
            return Err(format!("'{text}': no host; {form}"));
        }
        let port = port
            .parse::<u16>()
            .ok()
            .filter(|p| *p > 0)
            .ok_or_else(|| format!("'{text}': port '{port}' is not 1–65535"))?;
        crate::can_log::check_channel(channel).map_err(|e| format!("'{text}': {e}"))?;
        Ok(SocketcandAddress { host: host.to_string(), port, channel: channel.to_string() })
    }
}

impl std::fmt::Display for SocketcandAddress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}:{}:{}", self.host, self.port, self.channel)
    }
}

/// This machine's clock as (instant, µs since the Unix epoch), read together: the tightest of a
/// few pairs of reads.
fn unix_anchor() -> (Instant, u64) {
    let unix =
        || std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_micros() as u64);
    let mut best = (Duration::MAX, Instant::now(), unix());
    for _ in 0..20 {
        let a = Instant::now();
        let t = unix();
        let gap = a.elapsed();
        if gap < best.0 {
            best = (gap, a + gap / 2, t);
        }
    }
    (best.1, best.2)
}

/// The instant of `micros` µs since the Unix epoch, on the clock `anchor` pairs with instants.
fn instant_of_unix(anchor: (Instant, u64), micros: u64) -> Instant {
    let (at, unix) = anchor;
    if micros >= unix {
        at + Duration::from_micros(micros - unix)
    } else {
        at.checked_sub(Duration::from_micros(unix - micros)).unwrap_or(at)
    }
}

/// How long connecting and the whole handshake may take.
pub const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(3);

/// A CAN bus on a socketcand server. A server on this machine (a loopback address) shares its
/// clock: the frames it passes on keep its time stamps, the times they were on the bus. From a
/// server elsewhere, frames are time-stamped when their bytes arrive here (its time is another
/// machine's clock). A sent frame's time stamp is when it was handed to TCP (socketcand does not
/// say when a frame was on the bus). Every wait is bounded: connecting and the handshake by
/// [`HANDSHAKE_TIMEOUT`] in all; a server that goes away ends `recv` and `send` with an error naming it.
pub struct SocketcandBus {
    address: SocketcandAddress,
    reader: tokio::net::tcp::OwnedReadHalf,
    writer: Arc<Writer>,
    decoder: Decoder,
    /// When the bytes of the frames now in the decoder arrived.
    read_at: Instant,
    /// The server's clock, where it is this machine's: an instant and its µs since the Unix
    /// epoch.
    server_clock: Option<(Instant, u64)>,
    /// Messages that could not be understood since the connection opened.
    pub bad_messages: u64,
}

impl SocketcandBus {
    /// Connects to `address`, opens its channel and switches to raw mode. Must be called inside
    /// a tokio runtime with I/O enabled (the bus is used on it).
    pub fn connect(address: &SocketcandAddress) -> Result<Self, BusError> {
        let at = format!("socketcand {address}");
        let io = |what: &str, e: &dyn std::fmt::Display| BusError::Io(format!("{at}: {what}: {e}"));
        if tokio::runtime::Handle::try_current().is_err() {
            return Err(BusError::Io(format!("{at}: needs a tokio runtime")));
        }
        let addrs: Vec<_> = (address.host.as_str(), address.port)
            .to_socket_addrs()
            .map_err(|e| io("cannot resolve the host", &e))?
            .collect();
        let deadline = std::time::Instant::now() + HANDSHAKE_TIMEOUT;
        let left = || deadline.saturating_duration_since(std::time::Instant::now()).max(Duration::from_millis(1));
        let mut stream = None;
        let mut last = String::from("no address");
        for a in &addrs {
            match std::net::TcpStream::connect_timeout(a, left()) {
                Ok(s) => {
                    stream = Some(s);
                    break;
                }
                Err(e) => last = e.to_string(),
            }
        }
        let mut stream = stream.ok_or_else(|| io("cannot connect", &last))?;
        stream.set_nodelay(true).map_err(|e| io("TCP_NODELAY", &e))?;
        let loopback = stream.peer_addr().is_ok_and(|a| a.ip().is_loopback());
        let mut decoder = Decoder::default();
        let mut expect = |stream: &mut std::net::TcpStream, want: &Message, after: &str| -> Result<(), BusError> {
            let mut chunk = [0u8; 512];
            loop {
                match decoder.next_message() {
                    Some(Ok(m)) if &m == want => return Ok(()),
                    Some(Ok(Message::Error(e))) => return Err(BusError::Io(format!("{at}: {after}: refused: {e}"))),
                    Some(Ok(m)) => return Err(BusError::Io(format!("{at}: {after}: expected {want:?}, got {m:?}"))),
                    Some(Err(e)) => return Err(BusError::Io(format!("{at}: {after}: {e}"))),
                    None => {}
                }
                if std::time::Instant::now() >= deadline {
                    return Err(BusError::Io(format!("{at}: {after}: no answer within {HANDSHAKE_TIMEOUT:?}")));
                }
                stream.set_read_timeout(Some(left())).map_err(|e| BusError::Io(format!("{at}: read timeout: {e}")))?;
                match stream.read(&mut chunk) {
                    Ok(0) => return Err(BusError::Io(format!("{at}: {after}: the server closed the connection"))),
                    Ok(n) => decoder.push(&chunk[..n]),
                    Err(e) => {
                        return Err(BusError::Io(format!(
                            "{at}: {after}: no answer within {HANDSHAKE_TIMEOUT:?} ({e})"
                        )))
                    }
                }
            }
        };
        expect(&mut stream, &Message::Hi, "greeting")?;
        stream.write_all(format!("< open {} >", address.channel).as_bytes()).map_err(|e| io("open", &e))?;
        expect(&mut stream, &Message::Ok, &format!("open {}", address.channel))?;
        stream.write_all(b"< rawmode >").map_err(|e| io("rawmode", &e))?;
        expect(&mut stream, &Message::Ok, "rawmode")?;
        stream.set_read_timeout(None).map_err(|e| io("read timeout", &e))?;
        stream.set_nonblocking(true).map_err(|e| io("non-blocking", &e))?;
        let stream = tokio::net::TcpStream::from_std(stream).map_err(|e| io("tokio", &e))?;
        let (reader, writer) = stream.into_split();
        Ok(SocketcandBus {
            server_clock: loopback.then(unix_anchor),
            address: address.clone(),
            reader,
            writer: Arc::new(Writer {
                address: address.clone(),
                inner: tokio::sync::Mutex::new((writer, String::with_capacity(64))),
            }),
            decoder,
            read_at: Instant::now(),
            bad_messages: 0,
        })
    }

    /// Where the bus is.
    pub fn address(&self) -> &SocketcandAddress {
        &self.address
    }
}

/// The sending half of a socketcand connection, shared by the endpoints on it.
struct Writer {
    address: SocketcandAddress,
    inner: tokio::sync::Mutex<(tokio::net::tcp::OwnedWriteHalf, String)>,
}

impl Writer {
    async fn send(&self, frame: CanFrame) -> Result<Instant, BusError> {
        let mut w = self.inner.lock().await;
        let (writer, line) = &mut *w;
        line.clear();
        send_line(line, &frame);
        writer
            .write_all(line.as_bytes())
            .await
            .map_err(|e| BusError::Io(format!("socketcand {}: cannot send: {e}", self.address)))?;
        Ok(Instant::now())
    }
}

impl SocketcandBus {
    /// `n` controllers on this one connection (a drive simulator's axes, which a real bus would
    /// give one controller each): every frame received goes to each of them; what they send goes
    /// out on the connection in the order they send it, and they do not receive each other's
    /// frames. A task on the current runtime reads the connection; a connection that fails ends
    /// every endpoint's `recv` with the error.
    pub fn share(mut self, n: usize) -> Vec<SharedEndpoint> {
        let (senders, receivers): (Vec<_>, Vec<_>) = (0..n).map(|_| tokio::sync::mpsc::unbounded_channel()).unzip();
        let endpoints =
            receivers.into_iter().map(|rx| SharedEndpoint { writer: self.writer.clone(), frames: rx }).collect();
        tokio::spawn(async move {
            loop {
                let received = self.recv().await;
                let failed = received.is_err();
                for s in &senders {
                    let _ = s.send(received.clone());
                }
                if failed || senders.iter().all(|s| s.is_closed()) {
                    return;
                }
            }
        });
        endpoints
    }
}

/// One of several controllers on one socketcand connection ([`SocketcandBus::share`]).
pub struct SharedEndpoint {
    writer: Arc<Writer>,
    frames: tokio::sync::mpsc::UnboundedReceiver<Result<TimedFrame, BusError>>,
}

impl CanBus for SharedEndpoint {
    async fn send(&self, frame: CanFrame) -> Result<Instant, BusError> {
        self.writer.send(frame).await
    }

    async fn recv(&mut self) -> Result<TimedFrame, BusError> {
        self.frames.recv().await.unwrap_or(Err(BusError::Closed))
    }
}

impl CanBus for SocketcandBus {
    async fn send(&self, frame: CanFrame) -> Result<Instant, BusError> {
        self.writer.send(frame).await
    }

    async fn recv(&mut self) -> Result<TimedFrame, BusError> {
        let mut chunk = [0u8; 2048];
        loop {
            while let Some(m) = self.decoder.next_message() {
                match m {
                    Ok(Message::Frame { frame, micros }) => {
                        let at = match self.server_clock {
                            Some(anchor) => instant_of_unix(anchor, micros),
                            None => self.read_at,
                        };
                        return Ok(TimedFrame { frame, at });
                    }
                    Ok(Message::Error(e)) => {
                        self.bad_messages += 1;
                        tracing::warn!("socketcand {}: the server reports: {e}", self.address);
                    }
                    Ok(_) => {}
                    Err(e) => {
                        self.bad_messages += 1;
                        if self.bad_messages <= 10 {
                            tracing::warn!("socketcand {}: {e} (skipped)", self.address);
                        }
                    }
                }
            }
            // Cancel-safe: bytes read are in the decoder before anything else can happen.
            let n = self
                .reader
                .read(&mut chunk)
                .await
                .map_err(|e| BusError::Io(format!("socketcand {}: cannot receive: {e}", self.address)))?;
            if n == 0 {
                return Err(BusError::Io(format!("socketcand {}: the server closed the connection", self.address)));
            }
            self.read_at = Instant::now();
            self.decoder.push(&chunk[..n]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f(id: u16, data: &[u8]) -> CanFrame {
        CanFrame::new(id, data).expect("frame")
    }

    fn all(bytes: &[u8]) -> Vec<Result<Message, ProtocolError>> {
        let mut d = Decoder::default();
        d.push(bytes);
        std::iter::from_fn(|| d.next_message()).collect()
    }

    #[test]
    fn lines_round_trip_through_the_decoder() {
        let mut s = String::new();
        send_line(&mut s, &f(0x181, &[0, 0xE1, 0xF5, 5]));
        assert_eq!(s, "< send 181 4 00 E1 F5 05 >");
        frame_line(&mut s, &f(0x080, &[]), 1_766_389_234_012_345);
        frame_line(&mut s, &f(0x7FF, &[1, 2, 3, 4, 5, 6, 7, 8]), 5);
        assert_eq!(
            all(s.as_bytes()),
            vec![
                Ok(Message::Send(f(0x181, &[0, 0xE1, 0xF5, 5]))),
                Ok(Message::Frame { frame: f(0x080, &[]), micros: 1_766_389_234_012_345 }),
                Ok(Message::Frame { frame: f(0x7FF, &[1, 2, 3, 4, 5, 6, 7, 8]), micros: 5 }),
            ]
        );
    }

    #[test]
    fn the_handshake_and_python_cans_own_send_format_parse() {
        // python-can writes `< send 80 0 >`-style lines: bytes in lower-case hex without padding.
        let got = all(b"< hi >< ok >\n< open can0 >< rawmode >< send 601 8 2f 0 1a 0 0 0 0 0 >< error no such bus >");
        assert_eq!(got[0], Ok(Message::Hi));
        assert_eq!(got[1], Ok(Message::Ok));
        assert_eq!(got[2], Ok(Message::Open("can0".into())));
        assert_eq!(got[3], Ok(Message::RawMode));
        assert_eq!(got[4], Ok(Message::Send(f(0x601, &[0x2F, 0, 0x1A, 0, 0, 0, 0, 0]))));
        assert_eq!(got[5], Ok(Message::Error("no such bus".into())));
    }

    #[test]
    fn bad_messages_are_errors_that_say_what_and_the_stream_goes_on() {
        let cases: [(&[u8], &str); 9] = [
            (b"< send 1234567 1 00 >", "only 11-bit"),
            (b"< send 800 0 >", "identifier '800'"),
            (b"< send 181 9 >", "DLC '9'"),
            (b"< send 181 2 00 >", "DLC 2 but 1"),
            (b"< send 181 1 100 >", "data byte '100'"),
            (b"< frame 181 12x.5 00 >", "time '12x.5'"),
            (b"< frame 181 1.5 0 >", "up to 8 bytes"),
            (b"garbage< ok >", "not inside"),
            (b"<  >", "empty message"),
        ];
        for (bytes, says) in cases {
            let got = all(bytes);
            let e = got[0].as_ref().err().map(ToString::to_string).unwrap_or_default();
            assert!(e.contains(says), "{}: {e}", String::from_utf8_lossy(bytes));
        }
        // Garbage does not hide the message after it.
        assert_eq!(all(b"garbage< ok >")[1], Ok(Message::Ok));
        // An endless message is cut off at the bound, not buffered for ever.
        let long = [b"< send ".as_slice(), &[b'1'; 400]].concat();
        let e = all(&long)[0].as_ref().err().map(ToString::to_string).unwrap_or_default();
        assert!(e.contains("no '>' within 256"), "{e}");
        // A message split across reads waits for its end.
        let mut d = Decoder::default();
        d.push(b"< fra");
        assert_eq!(d.next_message(), None);
        d.push(b"me 080 1.000000  >");
        assert_eq!(d.next_message(), Some(Ok(Message::Frame { frame: f(0x080, &[]), micros: 1_000_000 })));
    }

    #[test]
    fn addresses_parse_and_bad_ones_say_why() {
        let a = SocketcandAddress::parse("127.0.0.1:29536:can0").expect("valid");
        assert_eq!((a.host.as_str(), a.port, a.channel.as_str()), ("127.0.0.1", 29536, "can0"));
        assert_eq!(SocketcandAddress::parse("[::1]:5:vcan0").map(|a| a.host), Ok("[::1]".to_string()));
        for (bad, says) in [
            ("can0", "expected HOST"),
            ("h:0:can0", "port '0'"),
            ("h:x:can0", "port 'x'"),
            (":1:c", "no host"),
            ("h:1:", "channel"),
        ] {
            let e = SocketcandAddress::parse(bad).err().unwrap_or_default();
            assert!(e.contains(says), "{bad}: {e}");
        }
    }

    #[tokio::test]
    async fn a_server_that_is_not_there_or_says_nothing_is_an_error_within_the_bound() {
        // Nothing listens: refused at once.
        let port =
            std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).map(|a| a.port()).expect("port");
        let a = SocketcandAddress { host: "127.0.0.1".into(), port, channel: "can0".into() };
        let e = SocketcandBus::connect(&a).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(e.contains("cannot connect") && e.contains(&port.to_string()), "{e}");
        // A server that accepts and never greets.
        let silent = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
        let a = SocketcandAddress { port: silent.local_addr().expect("addr").port(), ..a };
        let e = SocketcandBus::connect(&a).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(e.contains("greeting") && e.contains("no answer within"), "{e}");
    }
}
