//! Rate-limited warnings: a flood of bad or dropped samples logs one line per interval and
//! place, with the count of those it did not log, instead of one line each.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// How often one place may log.
pub const INTERVAL: Duration = Duration::from_secs(5);

/// One place that warns (a subscription's key, a channel), at most once per [`INTERVAL`].
#[derive(Debug)]
pub struct RateLimited {
    origin: Instant,
    /// ms since `origin` of the last line logged, plus one (0: never logged).
    last_ms: AtomicU64,
    suppressed: AtomicU64,
}

impl Default for RateLimited {
    fn default() -> Self {
        RateLimited { origin: Instant::now(), last_ms: AtomicU64::new(0), suppressed: AtomicU64::new(0) }
    }
}

impl RateLimited {
    /// Logs `message()` as a warning unless this place logged within the interval; the line
    /// says how many warnings it stands for. Returns whether it logged.
    pub fn warn(&self, message: impl FnOnce() -> String) -> bool {
        let now_ms = self.origin.elapsed().as_millis() as u64 + 1;
        let last = self.last_ms.load(Ordering::Relaxed);
        let due = last == 0 || now_ms.saturating_sub(last) >= INTERVAL.as_millis() as u64;
        if !due || self.last_ms.compare_exchange(last, now_ms, Ordering::Relaxed, Ordering::Relaxed).is_err() {
            self.suppressed.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        let more = self.suppressed.swap(0, Ordering::Relaxed);
        if more > 0 {
            tracing::warn!("{} (and {more} more like it in the last {} s)", message(), INTERVAL.as_secs());
        } else {
            tracing::warn!("{}", message());
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_flood_logs_once_per_interval() {
        let r = RateLimited::default();
        let logged = (0..20_000).filter(|i| r.warn(|| format!("dropped {i}"))).count();
        assert_eq!(logged, 1);
        assert_eq!(r.suppressed.load(Ordering::Relaxed), 19_999);
    }
}
