//! What the cycle loop sends out, without waiting and without allocating: messages are encoded
//! into fixed buffers ([`Encoded`]) and handed to a publisher thread through a bounded queue.
//! When the queue is full (the network or a peer is slow) the publication is dropped and
//! counted; the cycle never waits for it.

use crate::mirror::JsonMirror;
use crate::quiet::RateLimited;
use crate::wire;
use mprd_common::messages::WheelSample;
use serde::Serialize;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TrySendError};
use std::sync::Arc;

/// Bytes an encoded message may take without a heap buffer (a robot of about 80 wheels).
pub const INLINE_BYTES: usize = 4096;
/// Publications queued for the publisher thread.
pub const QUEUE: usize = 64;

/// A message encoded in the wire format (schema version + postcard).
#[derive(Clone)]
pub struct Encoded {
    len: usize,
    inline: [u8; INLINE_BYTES],
    /// Only for a message too large for the inline buffer (allocates; never for real robots).
    heap: Option<Vec<u8>>,
}

impl Default for Encoded {
    fn default() -> Self {
        Encoded { len: 0, inline: [0; INLINE_BYTES], heap: None }
    }
}

impl Encoded {
    /// Encodes `message` (no allocation when it fits [`INLINE_BYTES`]).
    pub fn encode<T: Serialize>(message: &T) -> Result<Self, wire::WireError> {
        let mut e = Encoded::default();
        e.inline[..2].copy_from_slice(&wire::SCHEMA_VERSION.to_le_bytes());
        match postcard::to_slice(message, &mut e.inline[2..]) {
            Ok(body) => e.len = 2 + body.len(),
            Err(_) => {
                let bytes = wire::encode(message)?;
                e.len = bytes.len();
                e.heap = Some(bytes);
            }
        }
        Ok(e)
    }

    /// The payload.
    pub fn bytes(&self) -> &[u8] {
        match &self.heap {
            Some(v) => v,
            None => &self.inline[..self.len],
        }
    }
}

/// A robot's state of one cycle as it goes on the wire: the same encoding as
/// [`mprd_common::messages::RobotState`] (postcard writes `&str` like `String` and a slice like
/// a `Vec`), borrowed from the cycle loop's own buffers.
#[derive(Serialize)]
pub struct RobotStateView<'a> {
    /// Robot name.
    pub robot: &'a str,
    /// Cycle number.
    pub k: u64,
    /// Master time (µs) of the cycle.
    pub t_us: u64,
    /// ξ_i applied (own frame).
    pub xi: [f64; 3],
    /// Whether the cycle's command was missing (held).
    pub held: bool,
    /// Wheels.
    pub wheels: &'a [WheelSample],
    /// Odometry twist (own frame).
    pub odometry_twist: [f64; 3],
    /// Cycles of motion lost so far.
    pub rows_behind: u64,
}

/// The master's ξ_m window as it goes on the wire: the same encoding as
/// [`mprd_common::messages::XiWindow`], borrowed from the cycle loop's buffer.
#[derive(Serialize)]
pub struct XiWindowView<'a> {
    /// The commands, by increasing cycle.
    pub commands: &'a [mprd_common::messages::CycleCommand],
    /// Every robot's own commands (robots on their own paths; empty for a formation).
    pub robots: &'a [mprd_common::messages::CycleCommand],
}

/// Which publisher a publication goes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Topic {
    /// `mprd/<fleet>/xi` (master).
    Xi,
    /// `mprd/<fleet>/state/<robot>`.
    State,
    /// `mprd/<fleet>/odom` (master; from the actor, not the cycle loop).
    Odom,
    /// `mprd/<fleet>/lease/teleop` (master; from the actor).
    Lease,
}

/// One message for the publisher thread.
pub struct Publication {
    /// Where it goes.
    pub topic: Topic,
    /// What.
    pub payload: Encoded,
}

/// The cycle loop's end of the queue.
#[derive(Clone)]
pub struct Outbox {
    tx: SyncSender<Publication>,
    dropped: Arc<AtomicU64>,
    warn: Arc<RateLimited>,
}

impl Outbox {
    /// A queue of [`QUEUE`] publications and its receiving end.
    pub fn new() -> (Self, Receiver<Publication>) {
        let (tx, rx) = sync_channel(QUEUE);
        (Outbox { tx, dropped: Arc::default(), warn: Arc::default() }, rx)
    }

    /// Hands `p` over, or drops it when the queue is full (never waits).
    pub fn send(&self, p: Publication) {
        if let Err(TrySendError::Full(p) | TrySendError::Disconnected(p)) = self.tx.try_send(p) {
            let n = self.dropped.fetch_add(1, Ordering::Relaxed) + 1;
            self.warn.warn(|| format!("publisher busy: a {:?} publication dropped ({n} so far)", p.topic));
        }
    }

    /// Publications dropped so far.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

/// The keys the publisher thread publishes on, and whether it mirrors them as JSON.
pub struct PublisherKeys {
    /// `mprd/<fleet>/xi` (master only).
    pub xi: Option<String>,
    /// `mprd/<fleet>/state/<robot>`.
    pub state: String,
    /// `mprd/<fleet>/odom` (master only).
    pub odom: Option<String>,
    /// `mprd/<fleet>/lease/teleop` (master only).
    pub lease: Option<String>,
    /// Also publish every sample as JSON under `mprd/<fleet>/json/…` (`--json-mirror`).
    pub json_mirror: bool,
}

/// Publishes a postcard payload's JSON mirror (a no-op when the mirror is off).
type MirrorEncoded = Box<dyn Fn(&[u8]) + Send>;

/// One topic's publisher: the postcard one and its JSON mirror.
struct Outlet {
    publisher: zenoh::pubsub::Publisher<'static>,
    mirror: MirrorEncoded,
}

/// Runs the publisher thread: declares the publishers (each with its encoding; real-time
/// priority, express, and congestion control `Drop`, so that a slow peer loses samples instead
/// of holding the publisher) and puts every publication it receives until the queue closes.
pub fn spawn_publisher(
    session: zenoh::Session,
    keys: PublisherKeys,
    rx: Receiver<Publication>,
) -> std::io::Result<std::thread::JoinHandle<()>> {
    use mprd_common::messages::{FormationOdometry, RobotState, TeleopLease, XiWindow};
    use zenoh::qos::{CongestionControl, Priority};
    use zenoh::Wait;
    fn declare<T: wire::Message + 'static>(
        session: &zenoh::Session,
        key: String,
        priority: Priority,
        json_mirror: bool,
    ) -> Option<Outlet> {
        let publisher = session
            .declare_publisher(key.clone())
            .encoding(wire::encoding::<T>())
            .priority(priority)
            .express(true)
            .congestion_control(CongestionControl::Drop)
            .wait()
            .map_err(|e| tracing::error!("cannot declare publisher {key}: {e}"))
            .ok()?;
        let mirror = JsonMirror::<T>::declare(session, &key, json_mirror);
        Some(Outlet { publisher, mirror: Box::new(move |bytes| mirror.put_encoded(bytes)) })
    }
    std::thread::Builder::new().name("mprd-publisher".into()).spawn(move || {
        let m = keys.json_mirror;
        let xi = keys.xi.and_then(|k| declare::<XiWindow>(&session, k, Priority::RealTime, m));
        let state = declare::<RobotState>(&session, keys.state, Priority::InteractiveHigh, m);
        let odom = keys.odom.and_then(|k| declare::<FormationOdometry>(&session, k, Priority::Data, m));
        let lease = keys.lease.and_then(|k| declare::<TeleopLease>(&session, k, Priority::InteractiveHigh, m));
        while let Ok(p) = rx.recv() {
            let outlet = match p.topic {
                Topic::Xi => xi.as_ref(),
                Topic::State => state.as_ref(),
                Topic::Odom => odom.as_ref(),
                Topic::Lease => lease.as_ref(),
            };
            if let Some(o) = outlet {
                let _ = o.publisher.put(p.payload.bytes()).wait();
                (o.mirror)(p.payload.bytes());
            }
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use mprd_common::messages::RobotState;

    #[test]
    fn the_view_encodes_like_the_owned_state_and_decodes_as_it() {
        let wheels = [WheelSample {
            id: 3,
            beta_set: 0.1,
            omega_set: 2.0,
            beta_actual: 0.09,
            omega_actual: 1.9,
            beta_mean: 0.095,
            mode: mprd_common::WheelMode::SteerBlocked,
            mode_beta: 0.09,
        }];
        let view = RobotStateView {
            robot: "rear",
            k: 17,
            t_us: 123_456,
            xi: [0.1, -0.2, 0.3],
            held: true,
            wheels: &wheels,
            odometry_twist: [0.4, 0.5, 0.6],
            rows_behind: 2,
        };
        let e = Encoded::encode(&view).map_err(|e| e.to_string()).unwrap_or_else(|e| panic!("{e}"));
        let owned = RobotState {
            robot: "rear".into(),
            k: 17,
            t_us: 123_456,
            xi: [0.1, -0.2, 0.3],
            held: true,
            wheels: wheels.to_vec(),
            odometry_twist: [0.4, 0.5, 0.6],
            rows_behind: 2,
        };
        assert_eq!(e.bytes(), wire::encode(&owned).unwrap_or_default().as_slice());
        assert_eq!(wire::decode::<RobotState>(e.bytes(), "k"), Ok(owned));
    }

    #[test]
    fn a_full_queue_drops_and_counts() {
        let (outbox, rx) = Outbox::new();
        for _ in 0..QUEUE + 5 {
            outbox.send(Publication { topic: Topic::State, payload: Encoded::default() });
        }
        assert_eq!(outbox.dropped(), 5);
        drop(rx);
        outbox.send(Publication { topic: Topic::Xi, payload: Encoded::default() });
        assert_eq!(outbox.dropped(), 6);
    }

    #[test]
    fn large_messages_fall_back_to_the_heap() {
        let big = vec![7u8; INLINE_BYTES * 2];
        let e = Encoded::encode(&big).map_err(|e| e.to_string()).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(wire::decode::<Vec<u8>>(e.bytes(), "k"), Ok(big));
    }
}
