//! One tick of the simulated position loop (0.4 ms): the reference (hold, jog, point to point,
//! or the table's Catmull–Rom interpolation), then the motor — feed-forward plus a first-order
//! lag, limited in speed and acceleration — and the injected faults.

use super::{Axis, Motion, SimFault, LOOP_PERIOD};
use crate::canopen;
use tokio::time::Instant;

impl Axis {
    pub(super) fn tick(&mut self, t: Instant) {
        if let Some(at) = self.begin_at {
            if canopen::wrapping_diff_us(self.clock.at(t) as i64 as u32, at) >= 0 {
                self.begin_at = None;
                self.begin(t);
            }
        }
        let previous = self.reference;
        self.homing_tick();
        match self.motion {
            Motion::Hold => {}
            Motion::Csp { from, to, step, steps } => {
                let step = step + 1;
                if step >= steps {
                    self.reference = to;
                    self.motion = Motion::Hold;
                } else {
                    self.reference = from + (to - from) * step as f64 / steps as f64;
                    self.motion = Motion::Csp { from, to, step, steps };
                }
            }
            Motion::Jog { speed } => self.reference += speed * LOOP_PERIOD,
            Motion::PointToPoint { target, speed } => {
                let step = speed.abs() * LOOP_PERIOD;
                let d = target - self.reference;
                if d.abs() <= step {
                    self.reference = target;
                    self.motion = Motion::Hold;
                } else {
                    self.reference += step * d.signum();
                }
            }
            // The drive brakes the motor itself (below), not through the position loop.
            Motion::QuickStop => {}
            Motion::Table => {
                if let Some(mut run) = self.table {
                    let n = self.mp[4].max(1) as u32;
                    let u = run.step as f64 / n as f64;
                    let [pm, p0, p1, p2] = run.p;
                    let r = 0.5
                        * (2.0 * p0
                            + (p1 - pm) * u
                            + (2.0 * pm - 5.0 * p0 + 4.0 * p1 - p2) * u * u
                            + (-pm + 3.0 * p0 - 3.0 * p1 + p2) * u * u * u);
                    self.reference = r - self.px_offset;
                    run.step += 1;
                    if run.step >= n {
                        run.step = 0;
                        run.row = self.next_row(run.row);
                        let ahead = self.next_row(self.next_row(run.row));
                        let p3 = self.read_row(ahead);
                        run.p = [p0, p1, p2, p3];
                    }
                    self.table = Some(run);
                }
            }
        }
        // Motor: feed-forward plus a first-order lag, limited in speed and acceleration.
        let m = self.cfg.motor;
        match self.fault {
            SimFault::Blocked => self.v = 0.0,
            SimFault::FreeRolling => {
                self.v *= 0.995;
                self.x += self.v * LOOP_PERIOD;
            }
            _ if !self.motor_on => self.v = 0.0,
            _ if self.motion == Motion::QuickStop => {
                // A quick stop ramps the speed down at the largest deceleration and holds where
                // the axis comes to stand.
                self.v = self.quick_stop_speed(self.v);
                self.x += self.v * LOOP_PERIOD;
                self.reference = self.x;
                if self.v == 0.0 {
                    self.motion = Motion::Hold;
                    self.quick_stop_ended();
                }
            }
            _ => {
                // Feed-forward of the reference speed plus a proportional correction, the latter
                // no faster than the axis can still brake from within the remaining error.
                let feed_forward = (self.reference - previous) / LOOP_PERIOD;
                let error = self.reference - self.x;
                let braking = (2.0 * m.max_accel * error.abs()).sqrt();
                let correction = (error / m.time_constant).clamp(-braking, braking);
                let wanted = (feed_forward + correction).clamp(-m.max_speed, m.max_speed);
                let dv = (wanted - self.v).clamp(-m.max_accel * LOOP_PERIOD, m.max_accel * LOOP_PERIOD);
                self.v += dv;
                self.x += self.v * LOOP_PERIOD;
            }
        }
    }
}
