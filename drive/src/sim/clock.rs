//! The simulated drive's µs clock: an anchor on true time, a rate (injected drift) and the
//! correction that SYNC/time-stamp pairs steer.

use tokio::time::Instant;

#[derive(Debug, Clone, Copy)]
pub(super) struct Clock {
    pub(super) anchor: Instant,
    pub(super) anchor_local: f64,
    pub(super) rate: f64,
    pub(super) correction: f64,
    pub(super) last_pair_local: Option<f64>,
}

impl Clock {
    pub(super) fn at(&self, t: Instant) -> f64 {
        let dt = if t >= self.anchor {
            t.duration_since(self.anchor).as_secs_f64() * 1e6
        } else {
            -(self.anchor.duration_since(t).as_secs_f64() * 1e6)
        };
        self.anchor_local + dt * self.rate * (1.0 + self.correction)
    }

    pub(super) fn set(&mut self, t: Instant, local: f64) {
        self.anchor = t;
        self.anchor_local = local;
    }
}
