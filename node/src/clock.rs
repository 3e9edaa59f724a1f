//! Node clocks (SPEC §9): the node's own clock (true time through an injectable offset and
//! drift), the master's time service (a queryable answering two-way exchanges), and the client
//! that keeps estimating master − local from those exchanges.

use crate::impair::Channel;
use crate::keys;
use crate::mirror::JsonMirror;
use crate::wire;
use arc_swap::ArcSwapOption;
use mprd_common::clock::{ClockEstimate, ClockEstimator, ClockFit, ClockModel, Exchange};
use mprd_common::messages::{ClockPing, ClockPong, ClockReport};
use mprd_drive::client::TimeBase;
use std::sync::Arc;
use std::time::{Duration, SystemTime, UNIX_EPOCH};
use tokio::time::Instant;

/// True time: µs since the Unix epoch on this machine's clock (shared by all processes here).
pub fn true_now_us() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64() * 1e6)
}

/// A node's clock: true time seen through an offset and a drift (both zero in deployment,
/// injected in simulation and tests), with the mapping to tokio instants.
#[derive(Debug, Clone, Copy)]
pub struct NodeClock {
    model: ClockModel,
    anchor: Instant,
    anchor_true_us: f64,
}

impl NodeClock {
    /// A clock `offset_ms` ahead of true time that runs `drift_ppm` fast.
    pub fn new(offset_ms: f64, drift_ppm: f64) -> Self {
        // Pair the system clock with the monotonic clock: read one between two reads of the
        // other and keep the tightest of a few tries, so that a preemption between the reads
        // cannot shift this node's idea of true time.
        let mut best: Option<(Duration, Instant, f64)> = None;
        for _ in 0..50 {
            let a = Instant::now();
            let t = true_now_us();
            let b = Instant::now();
            let gap = b.duration_since(a);
            if best.is_none_or(|(g, _, _)| gap < g) {
                best = Some((gap, a + gap / 2, t));
            }
            if gap < Duration::from_micros(5) {
                break;
            }
        }
        let (_, anchor, anchor_true_us) = best.unwrap_or_else(|| (Duration::ZERO, Instant::now(), true_now_us()));
        NodeClock {
            model: ClockModel { origin_true_us: anchor_true_us, offset_us: offset_ms * 1000.0, drift_ppm },
            anchor,
            anchor_true_us,
        }
    }

    /// True time (µs) at instant `t`.
    pub fn true_at(&self, t: Instant) -> f64 {
        let dt = if t >= self.anchor {
            t.duration_since(self.anchor).as_secs_f64()
        } else {
            -self.anchor.duration_since(t).as_secs_f64()
        };
        self.anchor_true_us + dt * 1e6
    }

    /// The clock's reading (µs) at instant `t`.
    pub fn local_at(&self, t: Instant) -> f64 {
        self.model.local(self.true_at(t))
    }

    /// The clock's reading now.
    pub fn local_now(&self) -> f64 {
        self.local_at(Instant::now())
    }

    /// The instant at which the clock reads `local_us`.
    pub fn instant_at_local(&self, local_us: f64) -> Instant {
        let true_us = self.model.true_at(local_us);
        let d = true_us - self.anchor_true_us;
        if d >= 0.0 {
            self.anchor + Duration::from_secs_f64(d / 1e6)
        } else {
            self.anchor.checked_sub(Duration::from_secs_f64(-d / 1e6)).unwrap_or(self.anchor)
        }
    }
}

/// The newest clock fit of a slave, shared without locks: the exchange task stores a new one
/// after every exchange, the cycle loop reads it (a load neither blocks nor allocates).
pub type SharedClockFit = Arc<ArcSwapOption<ClockFit>>;

/// The master's view of time for this node: its own clock plus the current estimate of
/// master − local (zero on the master itself).
#[derive(Clone)]
pub struct MasterTime {
    clock: NodeClock,
    fit: Option<SharedClockFit>,
}

impl MasterTime {
    /// On the master: master time is the local clock.
    pub fn master(clock: NodeClock) -> Self {
        MasterTime { clock, fit: None }
    }

    /// On a slave: local clock corrected by the newest fit.
    pub fn follower(clock: NodeClock, fit: SharedClockFit) -> Self {
        MasterTime { clock, fit: Some(fit) }
    }

    /// The node's own clock.
    pub fn clock(&self) -> &NodeClock {
        &self.clock
    }

    /// The estimate at local time `local_us` (exact zero offset on the master).
    pub fn estimate(&self, local_us: f64) -> Option<ClockEstimate> {
        match &self.fit {
            None => Some(ClockEstimate { offset_us: 0.0, drift_ppm: 0.0, uncertainty_us: 0.0, samples: 0 }),
            Some(f) => f.load().as_ref().map(|fit| fit.at(local_us)),
        }
    }

    /// Master time (µs) at instant `t`; `None` on a slave before the first estimate.
    pub fn master_at(&self, t: Instant) -> Option<f64> {
        let local = self.clock.local_at(t);
        self.estimate(local).map(|e| local + e.offset_us)
    }

    /// Master time now.
    pub fn master_now(&self) -> Option<f64> {
        self.master_at(Instant::now())
    }

    /// The instant of master time `master_us`.
    pub fn instant_of_master(&self, master_us: f64) -> Instant {
        // local = master − offset(local); one fixed-point step is exact to well below a µs.
        let guess = master_us - self.estimate(master_us).map_or(0.0, |e| e.offset_us);
        let local = master_us - self.estimate(guess).map_or(0.0, |e| e.offset_us);
        self.clock.instant_at_local(local)
    }
}

impl TimeBase for MasterTime {
    fn micros_at(&self, t: Instant) -> u64 {
        self.master_at(t).unwrap_or_else(|| self.clock.local_at(t)).max(0.0) as u64
    }

    fn instant_of(&self, micros: u64) -> Instant {
        self.instant_of_master(micros as f64)
    }
}

/// Serves the master's clock over publish/subscribe, the same path in both directions so that
/// the two legs of an exchange are alike: a ping on `mprd/<fleet>/time/ping/<robot>` carries the
/// slave's t1; the pong on `mprd/<fleet>/time/pong/<robot>` carries (t1, t2, t3), the master
/// times at which the ping arrived and the pong left. Only the `robots` named are answered (one
/// publisher each, declared here): pings in any other name cost nothing that stays.
pub async fn serve_time(
    session: &zenoh::Session,
    fleet: &str,
    robots: &[String],
    clock: NodeClock,
    channel: Channel,
    json_mirror: bool,
) -> zenoh::Result<zenoh::pubsub::Subscriber<()>> {
    let mut publishers = std::collections::BTreeMap::new();
    for robot in robots {
        let key = keys::time_pong(fleet, robot);
        let p = session
            .declare_publisher(key.clone())
            .encoding(wire::encoding::<ClockPong>())
            .express(true)
            .priority(zenoh::qos::Priority::RealTime)
            .congestion_control(zenoh::qos::CongestionControl::Drop)
            .await?;
        publishers.insert(robot.clone(), (p, JsonMirror::declare(session, &key, json_mirror)));
    }
    let publishers = Arc::new(publishers);
    let channel = Arc::new(channel);
    session
        .declare_subscriber(keys::time_ping(fleet, "*"))
        .callback(move |sample| {
            let publishers = publishers.clone();
            channel.deliver(move || answer_ping(&clock, &publishers, &sample));
        })
        .await
}

/// The pong publisher of one robot and its JSON mirror.
type PongPublisher = (zenoh::pubsub::Publisher<'static>, JsonMirror<ClockPong>);

/// The master's side of one exchange: t2 on arrival, t3 when the pong leaves.
fn answer_ping(
    clock: &NodeClock,
    publishers: &std::collections::BTreeMap<String, PongPublisher>,
    sample: &zenoh::sample::Sample,
) {
    let t2 = clock.local_now();
    let key = sample.key_expr().as_str();
    let Some((p, mirror)) = publishers.get(keys::last_chunk(key)) else { return };
    let Ok(ping) = wire::decode::<ClockPing>(&sample.payload().to_bytes(), key) else { return };
    let t3 = clock.local_now();
    let pong = ClockPong { t1_us: ping.t1_us, t2_us: t2, t3_us: t3 };
    if let Ok(bytes) = wire::encode(&pong) {
        let _ = zenoh::Wait::wait(p.put(bytes));
        mirror.put(&pong);
    }
}

/// Who follows the master's clock, and how.
#[derive(Debug, Clone)]
pub struct Follower {
    /// Fleet name.
    pub fleet: String,
    /// The following robot.
    pub robot: String,
    /// Time between exchanges once the first burst is done.
    pub period: Duration,
    /// Also publish pings and estimates as JSON (`--json-mirror`).
    pub json_mirror: bool,
}

/// Keeps the clock fit fed: bursts every 5 ms at start, then one every `period`; each burst is a
/// warm-up exchange and two that are used. This task owns the estimator; the cycle loop reads
/// only the fit it stores. Once a second it publishes the estimate on `mprd/<fleet>/clock/<robot>`
/// for tools.
pub async fn follow_master(
    session: zenoh::Session,
    follower: Follower,
    clock: NodeClock,
    fit: SharedClockFit,
    channel: Channel,
) {
    let Follower { fleet, robot, period, json_mirror } = follower;
    let (tx, mut rx) = tokio::sync::mpsc::channel::<(f64, f64, f64, f64)>(16);
    let _pongs = session
        .declare_subscriber(keys::time_pong(&fleet, &robot))
        .callback(move |sample| {
            let tx = tx.clone();
            channel.deliver(move || {
                let t4 = clock.local_now();
                if let Ok(p) = wire::decode::<ClockPong>(&sample.payload().to_bytes(), sample.key_expr().as_str()) {
                    let _ = tx.try_send((p.t1_us, p.t2_us, p.t3_us, t4));
                }
            });
        })
        .await;
    let ping_key = keys::time_ping(&fleet, &robot);
    let Ok(ping) =
        session.declare_publisher(ping_key.clone()).encoding(wire::encoding::<ClockPing>()).express(true).await
    else {
        return;
    };
    let ping_mirror = JsonMirror::<ClockPing>::declare(&session, &ping_key, json_mirror);
    // The estimate for tools, once a second.
    let report_key = keys::clock(&fleet, &robot);
    let report = session
        .declare_publisher(report_key.clone())
        .encoding(wire::encoding::<ClockReport>())
        .congestion_control(zenoh::qos::CongestionControl::Drop)
        .await
        .ok();
    let report_mirror = JsonMirror::<ClockReport>::declare(&session, &report_key, json_mirror);
    // On a one-second grid, not a second after the last report: the bursts between them would
    // stretch every interval by up to a period.
    let mut report_due = tokio::time::Instant::now() + Duration::from_secs(1);
    let mut estimator = ClockEstimator::new(64);
    let mut n = 0u32;
    loop {
        let now = tokio::time::Instant::now();
        if now >= report_due {
            report_due += Duration::from_secs(1);
            if report_due <= now {
                report_due = now + Duration::from_secs(1);
            }
            if let (Some(p), Some(e)) = (&report, estimator.estimate(clock.local_now())) {
                let r =
                    ClockReport { offset_us: e.offset_us, uncertainty_us: e.uncertainty_us, drift_ppm: e.drift_ppm };
                if let Ok(bytes) = wire::encode(&r) {
                    let _ = p.put(bytes).await;
                    report_mirror.put(&r);
                }
            }
        }
        // A burst: the first exchange wakes the threads of both legs and is not used (its ping
        // leaves a node that slept and carries the cold path's asymmetry, 150 µs on this
        // machine's loopback); the ones right after it cross warm paths in both directions.
        for used in [false, true, true] {
            let Some(e) = exchange(&clock, &ping, &ping_mirror, &mut rx).await else { break };
            if used {
                estimator.add(e);
                if let Some(f) = estimator.fit() {
                    fit.store(Some(Arc::new(f)));
                }
                n += 1;
            }
        }
        let wait = if n < 16 { Duration::from_millis(5) } else { period };
        tokio::time::sleep(wait).await;
    }
}

/// One two-way exchange: sends a ping and waits up to 500 ms for its pong (pongs of earlier,
/// timed-out pings are skipped); `None` if it did not come.
async fn exchange(
    clock: &NodeClock,
    ping: &zenoh::pubsub::Publisher<'_>,
    mirror: &JsonMirror<ClockPing>,
    pongs: &mut tokio::sync::mpsc::Receiver<(f64, f64, f64, f64)>,
) -> Option<Exchange> {
    let t1 = clock.local_now();
    let msg = ClockPing { t1_us: t1 };
    if let Ok(bytes) = wire::encode(&msg) {
        let _ = ping.put(bytes).await;
        mirror.put(&msg);
    }
    let deadline = tokio::time::Instant::now() + Duration::from_millis(500);
    while let Ok(Some((a, t2, t3, t4))) = tokio::time::timeout_at(deadline, pongs.recv()).await {
        if a == t1 {
            return Some(Exchange { t1, t2, t3, t4 });
        }
    }
    None
}
