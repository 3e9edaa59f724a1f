//! Network impairment injected in user space (this machine has no `tc netem`): every message a
//! node receives on an impaired channel is delayed by `delay + U(0, jitter)` and dropped with
//! probability `loss`, before the node sees it. Used by simulated scenarios; all zero (off) in
//! deployment.

use std::sync::Mutex;
use std::time::Duration;

/// What a node's incoming real-time messages suffer.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Impairment {
    /// Fixed delay (ms).
    pub delay_ms: f64,
    /// Extra delay, uniform in [0, jitter] (ms).
    pub jitter_ms: f64,
    /// Probability that a message is lost, in [0, 1].
    pub loss: f64,
    /// Seed of the random draws.
    pub seed: u64,
}

impl Impairment {
    /// Checks the values, naming the bad one.
    pub fn check(&self) -> Result<(), String> {
        if !(self.delay_ms.is_finite() && (0.0..=10_000.0).contains(&self.delay_ms)) {
            return Err(format!("delay {} ms must be within 0 … 10 000 ms", self.delay_ms));
        }
        if !(self.jitter_ms.is_finite() && (0.0..=10_000.0).contains(&self.jitter_ms)) {
            return Err(format!("jitter {} ms must be within 0 … 10 000 ms", self.jitter_ms));
        }
        if !(self.loss.is_finite() && (0.0..=1.0).contains(&self.loss)) {
            return Err(format!("loss {} must be a probability in [0, 1]", self.loss));
        }
        Ok(())
    }

    /// Whether any impairment is set.
    pub fn is_active(&self) -> bool {
        self.delay_ms > 0.0 || self.jitter_ms > 0.0 || self.loss > 0.0
    }
}

/// One impaired channel (its own random sequence), usable from Zenoh callbacks.
pub struct Channel {
    impairment: Impairment,
    state: Mutex<u64>,
    runtime: Option<tokio::runtime::Handle>,
}

impl Channel {
    /// A channel with its own stream of draws (`salt` tells channels of one node apart). Must
    /// be made inside the tokio runtime that is to run the delayed deliveries.
    pub fn new(impairment: Impairment, salt: u64) -> Self {
        let seed = impairment.seed ^ salt.wrapping_mul(0x9E37_79B9_7F4A_7C15);
        Channel { impairment, state: Mutex::new(seed), runtime: tokio::runtime::Handle::try_current().ok() }
    }

    /// A uniform draw in [0, 1) (SplitMix64).
    fn uniform(&self) -> f64 {
        let mut s = self.state.lock().unwrap_or_else(|p| p.into_inner());
        *s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = *s;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Runs `deliver` now (no impairment), later (delayed), or never (lost).
    pub fn deliver(&self, deliver: impl FnOnce() + Send + 'static) {
        let i = self.impairment;
        if !i.is_active() {
            return deliver();
        }
        if i.loss > 0.0 && self.uniform() < i.loss {
            return;
        }
        let ms = i.delay_ms + i.jitter_ms * self.uniform();
        match &self.runtime {
            Some(rt) if ms > 0.0 => {
                rt.spawn(async move {
                    tokio::time::sleep(Duration::from_secs_f64(ms / 1000.0)).await;
                    deliver();
                });
            }
            _ => deliver(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicU32, Ordering};
    use std::sync::Arc;

    #[tokio::test]
    async fn losses_follow_the_probability_and_delays_arrive() {
        let ch = Channel::new(Impairment { delay_ms: 2.0, jitter_ms: 3.0, loss: 0.2, seed: 7 }, 1);
        let got = Arc::new(AtomicU32::new(0));
        let start = tokio::time::Instant::now();
        for _ in 0..1000 {
            let g = got.clone();
            ch.deliver(move || {
                g.fetch_add(1, Ordering::SeqCst);
            });
        }
        assert_eq!(got.load(Ordering::SeqCst), 0, "nothing arrives before the delay");
        tokio::time::sleep(Duration::from_millis(50)).await;
        let n = got.load(Ordering::SeqCst);
        assert!((730..=870).contains(&n), "{n} of 1000 arrived with 20 % loss");
        assert!(start.elapsed() >= Duration::from_millis(2));
    }

    #[test]
    fn no_impairment_delivers_at_once_and_bad_values_are_named() {
        let ch = Channel::new(Impairment::default(), 0);
        let hit = Arc::new(AtomicU32::new(0));
        let h = hit.clone();
        ch.deliver(move || {
            h.fetch_add(1, Ordering::SeqCst);
        });
        assert_eq!(hit.load(Ordering::SeqCst), 1);
        let e = Impairment { loss: 1.5, ..Impairment::default() }.check().unwrap_err();
        assert!(e.contains("loss 1.5"), "{e}");
        let e = Impairment { jitter_ms: -1.0, ..Impairment::default() }.check().unwrap_err();
        assert!(e.contains("jitter -1"), "{e}");
    }
}
