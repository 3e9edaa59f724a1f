//! The simulated drive's heartbeat consumer (object 0x1016, CiA 301) and the quick stop it
//! triggers. Monitoring of the configured node begins with the first heartbeat heard after it
//! was configured. When no heartbeat has come for longer than the consumer time, at the first
//! position-loop tick past it, the drive:
//! - sends an EMCY with code 0x8130 (heartbeat error);
//! - ends any table, time-triggered begin or motion;
//! - and, if its motor is on, ramps its speed down to 0 at its largest acceleration (the
//!   quick-stop deceleration), then holds position there, motor on.
//!
//! Monitoring resumes with the next heartbeat. The times are the position loop's: a drive whose
//! thread was held catches up tick by tick, so the detection and the braking happen when they
//! would have happened on an independent drive.

use super::{lock, Axis, Motion, LOOP_PERIOD};
use crate::canopen;
use tokio::time::Instant;

/// Below this speed (counts/s) a quick-stopping axis counts as standing still.
pub const STANDSTILL_COUNTS_PER_S: f64 = 50.0;

/// A quick stop in progress: when the heartbeat was last heard and when it was missed.
#[derive(Debug, Clone, Copy)]
pub(super) struct QuickStop {
    pub(super) heard: Instant,
    pub(super) detected: Instant,
}

impl Axis {
    /// The monitored node and consumer time (ms), if monitoring is configured.
    pub(super) fn consumer(&self) -> Option<(u8, u16)> {
        canopen::parse_heartbeat_consumer_entry(self.consumer_entry)
    }

    /// A heartbeat of `node` arrived at `at`.
    pub(super) fn heard_heartbeat(&mut self, node: u8, at: Instant) {
        if self.consumer().is_some_and(|(n, _)| n == node) {
            self.heard = Some(at);
        }
    }

    /// When the consumer time since the last heartbeat runs out (monitoring active only).
    pub(super) fn heartbeat_deadline(&self) -> Option<Instant> {
        let (_, ms) = self.consumer()?;
        Some(self.heard? + std::time::Duration::from_millis(ms as u64))
    }

    /// At tick time `t`: misses the heartbeat if the consumer time has run out.
    pub(super) fn check_heartbeat(&mut self, t: Instant) {
        let (Some(deadline), Some(heard), Some((_, ms))) = (self.heartbeat_deadline(), self.heard, self.consumer())
        else {
            return;
        };
        if t <= deadline {
            return;
        }
        self.heard = None;
        self.pending_emcy = Some(canopen::EMCY_HEARTBEAT);
        self.table = None;
        self.begin_at = None;
        self.pending = None;
        self.reference = self.x;
        if self.motor_on {
            // A CiA 402 drive shows it: quick stop active, then switch on disabled.
            self.set_state(crate::cia402::State::QuickStopActive);
        }
        let mut o = lock(&self.obs);
        o.pt_running = false;
        o.heartbeat_losses += 1;
        o.heartbeat_consumer_ms = ms;
        o.heartbeat_silence_s = t.saturating_duration_since(heard).as_secs_f64();
        // A motor that is off has nothing to stop (a node that ended its drive and then exited).
        if self.motor_on {
            self.motion = Motion::QuickStop;
            self.quick_stop = Some(QuickStop { heard, detected: t });
            o.quick_stops += 1;
            o.quick_stop_from_counts_per_s = self.v;
            o.quick_stop_s = None;
            o.standstill_after_heartbeat_s = None;
        } else {
            self.motion = Motion::Hold;
        }
    }

    /// The speed (counts/s) of a quick stop one tick after `speed`: down by the largest
    /// acceleration, to exactly 0.
    pub(super) fn quick_stop_speed(&self, speed: f64) -> f64 {
        let dv = self.cfg.motor.max_accel * LOOP_PERIOD;
        if speed.abs() <= dv {
            0.0
        } else {
            speed - dv * speed.signum()
        }
    }

    /// After the motor's tick at `t`: notes the standstill that ends a quick stop.
    pub(super) fn note_standstill(&mut self, t: Instant) {
        let Some(q) = self.quick_stop else { return };
        if self.motion != Motion::QuickStop && self.v.abs() < STANDSTILL_COUNTS_PER_S {
            self.quick_stop = None;
            let mut o = lock(&self.obs);
            o.quick_stop_s = Some(t.saturating_duration_since(q.detected).as_secs_f64());
            o.standstill_after_heartbeat_s = Some(t.saturating_duration_since(q.heard).as_secs_f64());
        }
    }
}
