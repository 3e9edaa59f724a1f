//! Clocks (SPEC §9): a model of a node's clock against true time (for simulation and tests), and
//! the estimator of a node's offset to the master's clock from two-way exchanges (NTP-style four
//! time stamps), keeping minimum-delay samples, estimating drift and reporting the uncertainty.

use std::collections::VecDeque;

/// A node clock that runs `drift_ppm` fast and reads `offset_us` ahead of true time, counted
/// from `origin_true_us` (a true time near the node's start, so that drift stays small).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockModel {
    /// True time (µs) the model is anchored at.
    pub origin_true_us: f64,
    /// Offset of the clock at the anchor (µs).
    pub offset_us: f64,
    /// Rate error (ppm).
    pub drift_ppm: f64,
}

impl ClockModel {
    /// The clock reading (µs) at true time `true_us`.
    pub fn local(&self, true_us: f64) -> f64 {
        self.origin_true_us + self.offset_us + (true_us - self.origin_true_us) * (1.0 + self.drift_ppm * 1e-6)
    }

    /// The true time (µs) at which the clock reads `local_us`.
    pub fn true_at(&self, local_us: f64) -> f64 {
        self.origin_true_us + (local_us - self.origin_true_us - self.offset_us) / (1.0 + self.drift_ppm * 1e-6)
    }
}

/// One two-way exchange: t1 sent (local), t2 received (master), t3 replied (master),
/// t4 received (local), all µs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Exchange {
    /// Local send time.
    pub t1: f64,
    /// Master receive time.
    pub t2: f64,
    /// Master reply time.
    pub t3: f64,
    /// Local receive time.
    pub t4: f64,
}

impl Exchange {
    /// Offset master − local: ((t2 − t1) + (t3 − t4)) / 2.
    pub fn offset(&self) -> f64 {
        ((self.t2 - self.t1) + (self.t3 - self.t4)) / 2.0
    }

    /// Round-trip delay (t4 − t1) − (t3 − t2).
    pub fn delay(&self) -> f64 {
        (self.t4 - self.t1) - (self.t3 - self.t2)
    }
}

/// The current estimate of master − local.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockEstimate {
    /// Offset master − local (µs) at the local time it was asked for.
    pub offset_us: f64,
    /// Drift of the master against the local clock (ppm).
    pub drift_ppm: f64,
    /// Bound on the error of the offset (µs).
    pub uncertainty_us: f64,
    /// Samples used.
    pub samples: usize,
}

/// Estimates the offset to the master from exchanges. The fit (offset and drift) uses the
/// least-delayed exchange of each eighth of the window (those nearly as fast as the fastest):
/// their offsets are least disturbed by queueing, and they span the window in time.
#[derive(Debug, Clone)]
pub struct ClockEstimator {
    window: VecDeque<(f64, f64, f64)>,
    capacity: usize,
}

impl ClockEstimator {
    /// An estimator over the last `capacity` exchanges (at least 8).
    pub fn new(capacity: usize) -> Self {
        let capacity = capacity.max(8);
        ClockEstimator { window: VecDeque::with_capacity(capacity), capacity }
    }

    /// Adds an exchange; exchanges with a negative delay or non-finite stamps are ignored.
    pub fn add(&mut self, e: Exchange) {
        let (o, d) = (e.offset(), e.delay());
        if !(o.is_finite() && d.is_finite() && e.t4.is_finite()) || d < 0.0 {
            return;
        }
        if self.window.len() == self.capacity {
            self.window.pop_front();
        }
        self.window.push_back((e.t4, o, d));
    }

    /// Exchanges in the window.
    pub fn len(&self) -> usize {
        self.window.len()
    }

    /// Whether no exchange was added.
    pub fn is_empty(&self) -> bool {
        self.window.is_empty()
    }

    /// The estimate at local time `at_local_us`, once there are at least four exchanges.
    pub fn estimate(&self, at_local_us: f64) -> Option<ClockEstimate> {
        self.fit().map(|f| f.at(at_local_us))
    }

    /// The current fit of offset and drift, once there are at least four exchanges: a plain
    /// value that answers for any local time without the window (and without allocating), so
    /// that a node can hand it to its cycle loop.
    pub fn fit(&self) -> Option<ClockFit> {
        if self.window.len() < 4 {
            return None;
        }
        // The least-delayed exchange of each eighth of the window, if it is nearly as fast as
        // the fastest of all: low-delay samples spread over the window, so that the drift fit
        // has a time base and busy periods (long, asymmetric delays) stay out.
        let all: Vec<(f64, f64, f64)> = self.window.iter().copied().collect();
        let fastest = all.iter().map(|s| s.2).fold(f64::INFINITY, f64::min);
        let chunk = all.len().div_ceil(8).max(1);
        let mut best: Vec<(f64, f64, f64)> = all
            .chunks(chunk)
            .filter_map(|part| part.iter().copied().min_by(|a, b| a.2.total_cmp(&b.2)))
            .filter(|s| s.2 <= 2.0 * fastest + 100.0)
            .collect();
        if best.len() < 4 {
            best = all;
            best.sort_by(|a, b| a.2.total_cmp(&b.2));
            best.truncate((self.window.len() / 4).max(4));
        }
        let n = best.len() as f64;
        let t_mean = best.iter().map(|s| s.0).sum::<f64>() / n;
        let o_mean = best.iter().map(|s| s.1).sum::<f64>() / n;
        let stt: f64 = best.iter().map(|s| (s.0 - t_mean).powi(2)).sum();
        let span = best.iter().map(|s| s.0).fold(f64::NEG_INFINITY, f64::max)
            - best.iter().map(|s| s.0).fold(f64::INFINITY, f64::min);
        // Fit a drift only over a span long enough for it to show above the jitter.
        let slope = if span > 500_000.0 && stt > 0.0 {
            best.iter().map(|s| (s.0 - t_mean) * (s.1 - o_mean)).sum::<f64>() / stt
        } else {
            0.0
        };
        let residual = (best.iter().map(|s| (s.1 - o_mean - slope * (s.0 - t_mean)).powi(2)).sum::<f64>() / n).sqrt();
        let min_delay = best.iter().map(|s| s.2).fold(f64::INFINITY, f64::min);
        let last_us = self.window.back().map_or(t_mean, |s| s.0);
        Some(ClockFit {
            t_mean_us: t_mean,
            offset_mean_us: o_mean,
            slope,
            // Half the shortest round trip bounds the asymmetry; add the scatter of the fit.
            base_uncertainty_us: min_delay / 2.0 + 2.0 * residual,
            last_us,
            samples: best.len(),
        })
    }
}

/// A fit of master − local as a line in local time, from [`ClockEstimator::fit`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockFit {
    /// Mean local time (µs) of the exchanges fitted.
    pub t_mean_us: f64,
    /// Mean offset master − local (µs) at that time.
    pub offset_mean_us: f64,
    /// Drift as a slope (µs of offset per µs of local time).
    pub slope: f64,
    /// Uncertainty (µs) of the offset at the last exchange.
    pub base_uncertainty_us: f64,
    /// Local time (µs) of the last exchange.
    pub last_us: f64,
    /// Exchanges used.
    pub samples: usize,
}

impl ClockFit {
    /// The estimate at local time `at_local_us`; the uncertainty grows with the time since the
    /// last exchange by what an unknown drift of 100 ppm (none fitted yet) or a tenth of the
    /// fitted drift could add.
    pub fn at(&self, at_local_us: f64) -> ClockEstimate {
        let age = (at_local_us - self.last_us).max(0.0);
        let drift_margin = if self.slope == 0.0 { 100e-6 * age } else { 0.1 * self.slope.abs() * age };
        ClockEstimate {
            offset_us: self.offset_mean_us + self.slope * (at_local_us - self.t_mean_us),
            drift_ppm: self.slope * 1e6,
            uncertainty_us: self.base_uncertainty_us + drift_margin,
            samples: self.samples,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn model_round_trips() {
        let m = ClockModel { origin_true_us: 1e12, offset_us: -500_000.0, drift_ppm: 100.0 };
        let t = 1e12 + 3.7e6;
        assert!((m.true_at(m.local(t)) - t).abs() < 1e-3);
        assert!((m.local(t) - t - (-500_000.0 + 370.0)).abs() < 1e-3);
    }

    #[test]
    fn estimator_finds_offset_and_drift_despite_jitter() {
        // Master clock = local + 500 ms + 100 ppm·t; symmetric 100 µs paths with queueing jitter.
        let master = |local: f64| local + 500_000.0 + 100e-6 * local;
        let mut e = ClockEstimator::new(64);
        let mut jitter = 1u64;
        for k in 0..64 {
            let t1 = k as f64 * 50_000.0;
            jitter = jitter.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let extra = (jitter >> 40) as f64 / (1u64 << 24) as f64 * 500.0;
            let t2 = master(t1 + 100.0 + extra);
            let t3 = t2 + 20.0;
            let t4 = t1 + 100.0 + extra + 20.0 + 100.0;
            e.add(Exchange { t1, t2, t3, t4 });
        }
        let at = 64.0 * 50_000.0;
        let est = e.estimate(at).expect("estimate");
        let truth = master(at) - at;
        assert!((est.offset_us - truth).abs() < est.uncertainty_us, "{est:?} vs {truth}");
        assert!(est.uncertainty_us < 300.0, "{est:?}");
        assert!((est.drift_ppm - 100.0).abs() < 30.0, "{est:?}");
    }

    #[test]
    fn needs_four_samples_and_rejects_nonsense() {
        let mut e = ClockEstimator::new(8);
        e.add(Exchange { t1: 0.0, t2: 10.0, t3: 11.0, t4: 0.5 });
        e.add(Exchange { t1: 0.0, t2: f64::NAN, t3: 1.0, t4: 2.0 });
        assert_eq!(e.len(), 0, "negative delay and NaN are ignored");
        assert!(e.estimate(0.0).is_none());
    }
}
