//! Node clocks (SPEC §9): the node's own clock (true time through an injectable offset and
//! drift), the master's time service (a queryable answering two-way exchanges), and the client
//! that keeps estimating master − local from those exchanges.

use crate::keys;
use crate::wire;
use mprd_common::clock::{ClockEstimate, ClockEstimator, ClockModel, Exchange};
use mprd_drive::client::TimeBase;
use std::sync::{Arc, Mutex};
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
        let anchor_true_us = true_now_us();
        let anchor = Instant::now();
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

/// The master's view of time for this node: its own clock plus the current estimate of
/// master − local (zero on the master itself).
#[derive(Clone)]
pub struct MasterTime {
    clock: NodeClock,
    estimator: Option<Arc<Mutex<ClockEstimator>>>,
}

impl MasterTime {
    /// On the master: master time is the local clock.
    pub fn master(clock: NodeClock) -> Self {
        MasterTime { clock, estimator: None }
    }

    /// On a slave: local clock corrected by the estimator.
    pub fn follower(clock: NodeClock, estimator: Arc<Mutex<ClockEstimator>>) -> Self {
        MasterTime { clock, estimator: Some(estimator) }
    }

    /// The node's own clock.
    pub fn clock(&self) -> &NodeClock {
        &self.clock
    }

    /// The estimate at local time `local_us` (exact zero offset on the master).
    pub fn estimate(&self, local_us: f64) -> Option<ClockEstimate> {
        match &self.estimator {
            None => Some(ClockEstimate { offset_us: 0.0, drift_ppm: 0.0, uncertainty_us: 0.0, samples: 0 }),
            Some(e) => e.lock().ok().and_then(|e| e.estimate(local_us)),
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

/// Serves the master's clock: a query carries nothing; the reply carries (t2, t3), the master
/// times at which the query arrived and the reply left.
pub async fn serve_time(
    session: &zenoh::Session,
    fleet: &str,
    clock: NodeClock,
) -> zenoh::Result<zenoh::query::Queryable<()>> {
    session
        .declare_queryable(keys::time(fleet))
        .callback(move |query| {
            let t2 = clock.local_now();
            let t3 = clock.local_now();
            if let Ok(bytes) = wire::encode(&(t2, t3)) {
                let _ = zenoh::Wait::wait(query.reply(query.key_expr().clone(), bytes));
            }
        })
        .await
}

/// One two-way exchange with the master's time service.
pub async fn exchange(session: &zenoh::Session, fleet: &str, clock: &NodeClock) -> Option<Exchange> {
    let t1 = clock.local_now();
    let replies = session.get(keys::time(fleet)).timeout(Duration::from_millis(500)).await.ok()?;
    let reply = replies.recv_async().await.ok()?;
    let t4 = clock.local_now();
    let sample = reply.result().ok()?;
    let (t2, t3): (f64, f64) = wire::decode(&sample.payload().to_bytes(), sample.key_expr().as_str()).ok()?;
    Some(Exchange { t1, t2, t3, t4 })
}

/// Keeps the estimator fed: a burst of exchanges at start, then one every `period`.
pub async fn follow_master(
    session: zenoh::Session,
    fleet: String,
    clock: NodeClock,
    estimator: Arc<Mutex<ClockEstimator>>,
    period: Duration,
) {
    let mut n = 0u32;
    loop {
        if let Some(e) = exchange(&session, &fleet, &clock).await {
            if let Ok(mut est) = estimator.lock() {
                est.add(e);
            }
            n += 1;
        }
        let wait = if n < 16 { Duration::from_millis(5) } else { period };
        tokio::time::sleep(wait).await;
    }
}
