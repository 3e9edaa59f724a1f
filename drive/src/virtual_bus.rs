//! An in-process CAN bus for tests and simulation: any number of endpoints, frames transmitted
//! one at a time in arbitration order (lowest identifier first), each occupying the bus for its
//! exact bit time at the configured bit rate, and fault injection (drop, delay, corrupt,
//! bus-off).
//!
//! The bus keeps its own timeline with nanosecond resolution: a frame starts when the bus is
//! free (or when it was queued, if later) and ends its exact bit time later; receive and
//! transmit time stamps are those ends. tokio's timers only have millisecond resolution, so the
//! scheduler lets the bus timeline run up to one millisecond ahead of tokio's clock and never
//! further: frames may be handed over a little before their time stamp, but every time stamp,
//! and the order of frames on the bus, is exact. Tests may run it with tokio's paused clock.
//! The scheduler task runs until the runtime shuts down.

use crate::bus::{BusError, CanBus, TimedFrame};
use crate::frame::CanFrame;
use std::ops::RangeInclusive;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;
use tokio::sync::{mpsc, oneshot, Notify};
use tokio::time::Instant;

/// What a fault rule does to a matching frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FaultAction {
    /// No receiver gets the frame (the sender believes it was sent).
    Drop,
    /// Receivers get the frame this much later than it was on the bus.
    Delay(Duration),
    /// The frame is destroyed by an error frame and retransmitted (costs bus time).
    Corrupt,
}

/// A fault injection rule: frames with an identifier in `ids` are hit with `probability`,
/// at most `remaining` times (unlimited if `None`).
#[derive(Debug, Clone, PartialEq)]
pub struct FaultRule {
    /// Identifiers the rule applies to.
    pub ids: RangeInclusive<u16>,
    /// What happens to a hit frame.
    pub action: FaultAction,
    /// Chance (0 to 1) that a matching frame is hit.
    pub probability: f64,
    /// How many more frames the rule may hit.
    pub remaining: Option<u32>,
}

/// Counters of the bus since it was created.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BusStats {
    /// Frames transmitted (retransmissions included).
    pub frames: u64,
    /// Bits transmitted, stuff bits and error frames included.
    pub bits: u64,
    /// Time the bus was busy.
    pub busy: Duration,
    /// Frames dropped by fault rules.
    pub dropped: u64,
    /// Frames corrupted (and retransmitted) by fault rules.
    pub corrupted: u64,
}

/// Bits of an error frame: 6 flag bits, up to 6 echoed flag bits, 8 delimiter bits, 3 IFS bits.
const ERROR_FRAME_BITS: u32 = 23;

struct Pending {
    frame: CanFrame,
    from: usize,
    seq: u64,
    queued: Instant,
    done: oneshot::Sender<Result<Instant, BusError>>,
}

struct State {
    bitrate: u32,
    receivers: Vec<Option<mpsc::UnboundedSender<TimedFrame>>>,
    bus_off: Vec<bool>,
    pending: Vec<Pending>,
    seq: u64,
    rules: Vec<FaultRule>,
    rng: u64,
    stats: BusStats,
    /// End of the last transmission on the bus timeline.
    free_at: Instant,
}

impl State {
    fn random(&mut self) -> f64 {
        // xorshift64*: deterministic for a given seed.
        let mut x = self.rng;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.rng = x;
        (x.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    }

    fn fault_for(&mut self, frame: &CanFrame) -> Option<FaultAction> {
        for i in 0..self.rules.len() {
            let rule = &self.rules[i];
            if !rule.ids.contains(&frame.id()) || rule.remaining == Some(0) {
                continue;
            }
            let p = rule.probability;
            if self.random() < p {
                let rule = &mut self.rules[i];
                if let Some(n) = rule.remaining.as_mut() {
                    *n -= 1;
                }
                return Some(rule.action);
            }
        }
        None
    }
}

struct Shared {
    state: Mutex<State>,
    wake: Notify,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        // A panic while holding the lock cannot leave the state inconsistent in a way that
        // matters for a simulation; keep going with the inner value.
        self.state.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
    }
}

/// The bus: create endpoints from it, inject faults, read statistics.
#[derive(Clone)]
pub struct VirtualBus {
    shared: Arc<Shared>,
}

impl VirtualBus {
    /// A bus at `bitrate` bit/s. Must be called inside a tokio runtime (it spawns the scheduler).
    pub fn new(bitrate: u32) -> Self {
        let shared = Arc::new(Shared {
            state: Mutex::new(State {
                bitrate: bitrate.max(1),
                receivers: Vec::new(),
                bus_off: Vec::new(),
                pending: Vec::new(),
                seq: 0,
                rules: Vec::new(),
                rng: 0x9E37_79B9_7F4A_7C15,
                stats: BusStats::default(),
                free_at: Instant::now(),
            }),
            wake: Notify::new(),
        });
        tokio::spawn(schedule(shared.clone()));
        VirtualBus { shared }
    }

    /// A new endpoint (controller) on the bus.
    pub fn endpoint(&self) -> VirtualEndpoint {
        let (tx, rx) = mpsc::unbounded_channel();
        let mut s = self.shared.lock();
        s.receivers.push(Some(tx));
        s.bus_off.push(false);
        VirtualEndpoint { index: s.receivers.len() - 1, shared: self.shared.clone(), rx }
    }

    /// Bit rate (bit/s).
    pub fn bitrate(&self) -> u32 {
        self.shared.lock().bitrate
    }

    /// Adds a fault rule (rules are tried in the order added).
    pub fn add_fault(&self, rule: FaultRule) {
        self.shared.lock().rules.push(rule);
    }

    /// Removes all fault rules.
    pub fn clear_faults(&self) {
        self.shared.lock().rules.clear();
    }

    /// Puts endpoint `index` into (or out of) the bus-off state: its sends fail.
    pub fn set_bus_off(&self, index: usize, off: bool) {
        if let Some(slot) = self.shared.lock().bus_off.get_mut(index) {
            *slot = off;
        }
    }

    /// Seeds the fault-injection random numbers.
    pub fn seed(&self, seed: u64) {
        self.shared.lock().rng = seed | 1;
    }

    /// Counters since the bus was created.
    pub fn stats(&self) -> BusStats {
        self.shared.lock().stats
    }
}

/// One endpoint of a [`VirtualBus`].
pub struct VirtualEndpoint {
    index: usize,
    shared: Arc<Shared>,
    rx: mpsc::UnboundedReceiver<TimedFrame>,
}

impl VirtualEndpoint {
    /// This endpoint's index (for [`VirtualBus::set_bus_off`]).
    pub fn index(&self) -> usize {
        self.index
    }
}

impl Drop for VirtualEndpoint {
    fn drop(&mut self) {
        if let Some(slot) = self.shared.lock().receivers.get_mut(self.index) {
            *slot = None;
        }
    }
}

impl CanBus for VirtualEndpoint {
    async fn send(&self, frame: CanFrame) -> Result<Instant, BusError> {
        let (done, wait) = oneshot::channel();
        {
            let mut s = self.shared.lock();
            if s.bus_off.get(self.index).copied().unwrap_or(true) {
                return Err(BusError::BusOff);
            }
            let seq = s.seq;
            s.seq += 1;
            s.pending.push(Pending { frame, from: self.index, seq, queued: Instant::now(), done });
        }
        self.shared.wake.notify_one();
        wait.await.unwrap_or(Err(BusError::Closed))
    }

    async fn recv(&mut self) -> Result<TimedFrame, BusError> {
        self.rx.recv().await.ok_or(BusError::Closed)
    }
}

fn bit_time(bits: u32, bitrate: u32) -> Duration {
    Duration::from_nanos(bits as u64 * 1_000_000_000 / bitrate as u64)
}

/// How far the bus timeline may run ahead of tokio's clock.
const AHEAD: Duration = Duration::from_millis(1);

async fn schedule(shared: Arc<Shared>) {
    loop {
        let notified = shared.wake.notified();
        let next = {
            let mut s = shared.lock();
            let earliest = s.pending.iter().map(|p| p.queued).min();
            earliest.map(|earliest| {
                // The bus starts the next frame when it is free and something is queued; every
                // frame queued by then competes, and the lowest identifier wins arbitration.
                let start = s.free_at.max(earliest);
                let best = s
                    .pending
                    .iter()
                    .enumerate()
                    .filter(|(_, p)| p.queued <= start)
                    .min_by_key(|(_, p)| (p.frame.id(), p.seq))
                    .map(|(i, _)| i)
                    .unwrap_or(0);
                let p = s.pending.swap_remove(best);
                let bits = p.frame.wire_bits();
                let end = start + bit_time(bits, s.bitrate);
                s.free_at = end;
                (p, bits, s.bitrate, end)
            })
        };
        let Some((pending, bits, bitrate, end)) = next else {
            notified.await;
            continue;
        };
        if end > Instant::now() + AHEAD {
            tokio::time::sleep_until(end - AHEAD).await;
        }
        match deliver(&shared, pending, bits, bitrate, end) {
            Outcome::Delayed { targets, frame, delay, done } => {
                let _ = done.send(Ok(end));
                tokio::spawn(async move {
                    tokio::time::sleep_until(end + delay).await;
                    for t in targets {
                        let _ = t.send(TimedFrame { frame, at: end + delay });
                    }
                });
            }
            Outcome::Retransmit | Outcome::Done => {}
        }
    }
}

enum Outcome {
    Retransmit,
    Delayed {
        targets: Vec<mpsc::UnboundedSender<TimedFrame>>,
        frame: CanFrame,
        delay: Duration,
        done: oneshot::Sender<Result<Instant, BusError>>,
    },
    Done,
}

/// Accounts for a transmitted frame and hands it to the receivers (or to a fault).
fn deliver(shared: &Shared, pending: Pending, bits: u32, bitrate: u32, now: Instant) -> Outcome {
    let mut s = shared.lock();
    s.stats.frames += 1;
    s.stats.bits += bits as u64;
    s.stats.busy += bit_time(bits, bitrate);
    match s.fault_for(&pending.frame) {
        Some(FaultAction::Corrupt) => {
            s.stats.corrupted += 1;
            s.stats.bits += ERROR_FRAME_BITS as u64;
            s.stats.busy += bit_time(ERROR_FRAME_BITS, bitrate);
            // The error frame occupies the bus, then the frame competes again.
            s.free_at = now + bit_time(ERROR_FRAME_BITS, bitrate);
            s.pending.push(pending);
            Outcome::Retransmit
        }
        Some(FaultAction::Drop) => {
            s.stats.dropped += 1;
            let _ = pending.done.send(Ok(now));
            Outcome::Done
        }
        Some(FaultAction::Delay(delay)) => {
            let targets = s
                .receivers
                .iter()
                .enumerate()
                .filter(|(i, _)| *i != pending.from)
                .filter_map(|(_, r)| r.clone())
                .collect();
            Outcome::Delayed { targets, frame: pending.frame, delay, done: pending.done }
        }
        None => {
            for (i, r) in s.receivers.iter().enumerate() {
                if let (true, Some(r)) = (i != pending.from, r) {
                    let _ = r.send(TimedFrame { frame: pending.frame, at: now });
                }
            }
            let _ = pending.done.send(Ok(now));
            Outcome::Done
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(id: u16, data: &[u8]) -> CanFrame {
        CanFrame::new(id, data).expect("valid frame")
    }

    #[tokio::test(start_paused = true)]
    async fn delivers_to_others_after_its_bit_time() {
        let bus = VirtualBus::new(1_000_000);
        let a = bus.endpoint();
        let mut b = bus.endpoint();
        let f = frame(0x181, &[1, 2, 3, 4, 5, 6, 7, 8]);
        let start = Instant::now();
        let sent = a.send(f).await.expect("sent");
        let got = b.recv().await.expect("received");
        assert_eq!(got.frame, f);
        assert_eq!(got.at, sent);
        assert_eq!(sent - start, Duration::from_micros(f.wire_bits() as u64));
        assert_eq!(bus.stats().frames, 1);
    }

    #[tokio::test(start_paused = true)]
    async fn lowest_identifier_wins_arbitration() {
        let bus = VirtualBus::new(500_000);
        let a = bus.endpoint();
        let c = bus.endpoint();
        let mut b = bus.endpoint();
        // The first frame grabs the idle bus; the two queued behind it go by identifier.
        let first = frame(0x700, &[]);
        let high = frame(0x600, &[1]);
        let low = frame(0x080, &[]);
        let first_send = tokio::spawn(async move { a.send(first).await.map(|_| a) });
        for _ in 0..10 {
            tokio::task::yield_now().await;
        }
        let d = bus.endpoint();
        let (r2, r3) = tokio::join!(d.send(high), c.send(low));
        assert!(r2.is_ok() && r3.is_ok());
        assert!(matches!(first_send.await, Ok(Ok(_))));
        let order: Vec<u16> = vec![
            b.recv().await.expect("1").frame.id(),
            b.recv().await.expect("2").frame.id(),
            b.recv().await.expect("3").frame.id(),
        ];
        assert_eq!(order, vec![0x700, 0x080, 0x600]);
    }

    #[tokio::test(start_paused = true)]
    async fn faults_drop_delay_corrupt_and_bus_off() {
        let bus = VirtualBus::new(1_000_000);
        let a = bus.endpoint();
        let mut b = bus.endpoint();
        bus.add_fault(FaultRule {
            ids: 0x100..=0x100,
            action: FaultAction::Drop,
            probability: 1.0,
            remaining: Some(1),
        });
        a.send(frame(0x100, &[1])).await.expect("sent");
        a.send(frame(0x100, &[2])).await.expect("sent");
        assert_eq!(b.recv().await.expect("second").frame.data(), &[2]);
        assert_eq!(bus.stats().dropped, 1);

        bus.clear_faults();
        bus.add_fault(FaultRule {
            ids: 0x200..=0x200,
            action: FaultAction::Delay(Duration::from_millis(5)),
            probability: 1.0,
            remaining: None,
        });
        let sent = a.send(frame(0x200, &[])).await.expect("sent");
        let got = b.recv().await.expect("delayed");
        assert_eq!(got.at - sent, Duration::from_millis(5));

        bus.clear_faults();
        bus.add_fault(FaultRule {
            ids: 0x300..=0x300,
            action: FaultAction::Corrupt,
            probability: 1.0,
            remaining: Some(2),
        });
        let f = frame(0x300, &[9; 8]);
        let busy_before = bus.stats().busy;
        a.send(f).await.expect("eventually sent");
        assert_eq!(b.recv().await.expect("retransmitted").frame, f);
        assert_eq!(bus.stats().corrupted, 2);
        let cost = Duration::from_micros(3 * f.wire_bits() as u64 + 2 * ERROR_FRAME_BITS as u64);
        assert_eq!(bus.stats().busy - busy_before, cost, "two error frames and three transmissions");

        bus.set_bus_off(a.index(), true);
        assert_eq!(a.send(f).await, Err(BusError::BusOff));
    }
}
