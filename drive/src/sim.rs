//! A simulated Elmo servo axis: a CANopen slave on the virtual bus that behaves like one axis
//! of the "DUO Whistle" as mprd drives it (SPEC §8).
//!
//! - NMT states; an SDO server for the objects used (TPDO1 mapping and transmission type,
//!   heartbeat time, device type, position actual value); TPDO1 on every SYNC once mapped.
//! - A µs clock with configurable offset and drift. At SYNC it latches its clock; the time stamp
//!   on 0x100 that follows tells it the master's time of that SYNC, and it corrects its phase by
//!   at most `max_sync_step_us` per pair and its rate by a fraction of the observed drift.
//! - The binary interpreter: MO, PX, MP[1..4], QP[n], PT, BG, BT (begin at drive time), ST, UM,
//!   SR, EC, IP (bit 16: light barrier), JV, PA, SP, TM (set: coarse preset; TM[1]: clock at the
//!   last SYNC). Sets are answered by their echo, queries by their value, refusals with the error
//!   bit and an error code.
//! - Position-time (PT) execution on a 0.4 ms position loop. Between rows k and k+1 the
//!   reference follows the Catmull–Rom cubic through rows k−1, k, k+1, k+2 (u = step / MP[4]
//!   ∈ [0, 1)): r(u) = ½·[2p_k + (p_{k+1} − p_{k−1})·u + (2p_{k−1} − 5p_k + 4p_{k+1} − p_{k+2})·u² +
//!   (−p_{k−1} + 3p_k − 3p_{k+1} + p_{k+2})·u³].
//!   Entering segment k the drive reads row k+2; a row read before it was rewritten since its
//!   last read is *stale*: the drive replays it, exactly like the real cyclic table, and the
//!   simulator counts it. So a row written now is reached about three cycles later.
//! - A motor: position loop with feed-forward and a first-order lag, speed and acceleration
//!   limits, integer encoder counts. A light barrier at a configurable position.
//! - Fault injection: blocked axis, free-rolling axis, drive fault (EMCY, motor off), no answer.

use crate::bus::{CanBus, TimedFrame};
use crate::canopen::{self, CobKind, Emergency, NmtCommand, NmtState, SdoRequest, Tpdo1};
use crate::elmo::{self, Answer, Request, Value};
use crate::frame::CanFrame;
use crate::virtual_bus::{VirtualBus, VirtualEndpoint};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;
use tokio::sync::watch;
use tokio::time::Instant;

/// Position loop period of the drive (s).
pub const LOOP_PERIOD: f64 = 0.0004;
/// Largest PT row index the simulator supports.
pub const MAX_ROWS: usize = 63;

/// Motor and mechanics of one axis, in encoder counts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorParams {
    /// Largest speed (counts/s).
    pub max_speed: f64,
    /// Largest acceleration (counts/s²).
    pub max_accel: f64,
    /// Lag of the position loop (s).
    pub time_constant: f64,
}

impl Default for MotorParams {
    fn default() -> Self {
        // A 70 W motor at about 5000 rpm: 5000/60 × 2000 counts ≈ 170 000 counts/s.
        MotorParams { max_speed: 170_000.0, max_accel: 2_000_000.0, time_constant: 0.002 }
    }
}

/// A light barrier that is dark while the axis is between `at` and `at + width` counts: its
/// edge, met when turning in the positive direction, is the steering reference β_ref.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LightBarrier {
    /// Position of the edge (counts from the power-up position).
    pub at: f64,
    /// Width of the dark zone (counts).
    pub width: f64,
    /// Counts per turn of the steering cage: the barrier comes round again every turn.
    pub period: f64,
}

/// Configuration of a simulated axis.
#[derive(Debug, Clone, PartialEq)]
pub struct SimAxisConfig {
    /// CANopen node id (1..127).
    pub node: u8,
    /// Offset of the drive clock against the master clock at start (µs).
    pub clock_offset_us: f64,
    /// Rate error of the drive clock (ppm).
    pub clock_drift_ppm: f64,
    /// Largest phase correction per SYNC/time-stamp pair (µs).
    pub max_sync_step_us: f64,
    /// Motor model.
    pub motor: MotorParams,
    /// Light barrier, for steering axes.
    pub light_barrier: Option<LightBarrier>,
}

impl SimAxisConfig {
    /// An axis with node id `node` and defaults: perfect clock, default motor, no barrier.
    pub fn new(node: u8) -> Self {
        SimAxisConfig {
            node,
            clock_offset_us: 0.0,
            clock_drift_ppm: 0.0,
            max_sync_step_us: 5000.0,
            motor: MotorParams::default(),
            light_barrier: None,
        }
    }
}

/// Faults that can be injected into a running axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SimFault {
    /// Healthy.
    #[default]
    None,
    /// The axis cannot move (steering or wheel blocked).
    Blocked,
    /// The motor gives no torque; the axis coasts (wheel free-rolling).
    FreeRolling,
    /// A drive fault: EMCY with this code, motor off, MO=1 refused.
    DriveFault(u16),
    /// The drive answers nothing and sends nothing.
    NoAnswer,
}

/// What a test can observe of a simulated axis.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SimObservation {
    /// True axis position (counts from power-up).
    pub position: f64,
    /// Position the drive reports (counts, after PX).
    pub reported: i64,
    /// Stale PT rows read: replays of old setpoints.
    pub stale_rows: u64,
    /// PT rows read in total.
    pub rows_read: u64,
    /// True time at which PT motion began.
    pub began_at: Option<Instant>,
    /// SYNC/time-stamp pairs received.
    pub sync_pairs: u64,
    /// The last clock error the drive saw (master − drive at SYNC, µs).
    pub last_sync_error_us: f64,
    /// Whether PT motion is running.
    pub pt_running: bool,
    /// NMT state.
    pub operational: bool,
}

#[derive(Debug, Clone, Copy)]
struct Clock {
    anchor: Instant,
    anchor_local: f64,
    rate: f64,
    correction: f64,
    last_pair_local: Option<f64>,
}

impl Clock {
    fn at(&self, t: Instant) -> f64 {
        let dt = if t >= self.anchor {
            t.duration_since(self.anchor).as_secs_f64() * 1e6
        } else {
            -(self.anchor.duration_since(t).as_secs_f64() * 1e6)
        };
        self.anchor_local + dt * self.rate * (1.0 + self.correction)
    }

    fn set(&mut self, t: Instant, local: f64) {
        self.anchor = t;
        self.anchor_local = local;
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Motion {
    Hold,
    Jog { speed: f64 },
    PointToPoint { target: f64, speed: f64 },
    Table,
}

#[derive(Debug, Clone, Copy)]
struct TableRun {
    row: usize,
    step: u32,
    p: [f64; 4],
}

struct Axis {
    cfg: SimAxisConfig,
    state: NmtState,
    mapping: [u32; 4],
    transmission: u32,
    heartbeat_ms: u32,
    clock: Clock,
    latched: Option<f64>,
    motor_on: bool,
    unit_mode: i32,
    x: f64,
    v: f64,
    reference: f64,
    px_offset: f64,
    motion: Motion,
    pending: Option<Motion>,
    jog_speed: f64,
    ptp_speed: f64,
    mp: [i32; 5],
    rows: [i32; MAX_ROWS + 1],
    fresh: [bool; MAX_ROWS + 1],
    start_row: usize,
    tail: usize,
    table: Option<TableRun>,
    begin_at: Option<u32>,
    error_code: i32,
    fault: SimFault,
    last_tick: Instant,
    /// Drive-clock time (µs, a multiple of 400) of the last loop tick.
    last_tick_local: Option<f64>,
    obs: Arc<Mutex<SimObservation>>,
}

fn lock(m: &Mutex<SimObservation>) -> MutexGuard<'_, SimObservation> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Axis {
    fn next_row(&self, r: usize) -> usize {
        let (first, last) = (self.mp[1].max(1) as usize, (self.mp[2].max(1) as usize).min(MAX_ROWS));
        if r >= last || r < first {
            first
        } else {
            r + 1
        }
    }

    fn read_row(&mut self, r: usize) -> f64 {
        let mut o = lock(&self.obs);
        o.rows_read += 1;
        if !self.fresh[r] {
            o.stale_rows += 1;
        }
        self.fresh[r] = false;
        self.rows[r] as f64
    }

    fn head(&self) -> usize {
        match self.table {
            Some(t) => self.next_row(self.next_row(self.next_row(t.row))),
            None => self.start_row,
        }
    }

    fn begin(&mut self, t: Instant) {
        let Some(motion) = self.pending.take() else { return };
        if !self.motor_on {
            return;
        }
        self.motion = motion;
        if motion == Motion::Table {
            let k = self.start_row.clamp(1, MAX_ROWS);
            let p0 = self.read_row(k);
            let k1 = self.next_row(k);
            let p1 = self.read_row(k1);
            let k2 = self.next_row(k1);
            let p2 = self.read_row(k2);
            self.table = Some(TableRun { row: k, step: 0, p: [p0, p0, p1, p2] });
            let mut o = lock(&self.obs);
            o.began_at = Some(t);
            o.pt_running = true;
        }
    }

    fn tick(&mut self, t: Instant) {
        if let Some(at) = self.begin_at {
            if canopen::wrapping_diff_us(self.clock.at(t) as i64 as u32, at) >= 0 {
                self.begin_at = None;
                self.begin(t);
            }
        }
        let previous = self.reference;
        match self.motion {
            Motion::Hold => {}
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

    /// Runs the position loop up to true time `t`. The loop ticks when the drive clock passes
    /// a multiple of 0.4 ms, so drives whose clocks are locked to one master tick together.
    fn advance_to(&mut self, t: Instant) {
        // The loop runs on the drive clock's 0.4 ms grid: tick n happens when the clock reads
        // n·400 µs. A phase correction of the clock therefore moves the motion with it: after a
        // step forward the missed ticks run at once, after a step back the loop waits, so the
        // table's segments stay locked to the corrected clock (as a disciplined drive's do).
        loop {
            let now_local = self.clock.at(t);
            let rate = self.clock.rate * (1.0 + self.clock.correction);
            let elapsed = if t >= self.last_tick { t.duration_since(self.last_tick).as_secs_f64() * 1e6 } else { 0.0 };
            let last = match self.last_tick_local {
                // A clock jump of more than 100 ms (a coarse preset) restarts the grid; idle
                // time without frames is caught up tick by tick.
                Some(l) if (now_local - l - elapsed * rate).abs() <= 100_000.0 => l,
                _ => {
                    self.last_tick_local = Some((now_local / 400.0).floor() * 400.0);
                    self.last_tick = t;
                    break;
                }
            };
            let next_local = last + 400.0;
            if next_local > now_local {
                break;
            }
            let behind = Duration::from_nanos(((now_local - next_local) / rate * 1000.0).max(0.0) as u64);
            let at = t.checked_sub(behind).unwrap_or(t).max(self.last_tick);
            self.last_tick = at;
            self.last_tick_local = Some(next_local);
            self.tick(at);
        }
        let mut o = lock(&self.obs);
        o.position = self.x;
        o.reported = self.reported();
    }

    fn reported(&self) -> i64 {
        (self.x + self.px_offset).floor() as i64
    }

    fn barrier_dark(&self) -> bool {
        self.cfg.light_barrier.is_some_and(|b| {
            let from_edge = if b.period > 0.0 { (self.x - b.at).rem_euclid(b.period) } else { self.x - b.at };
            (0.0..=b.width).contains(&from_edge)
        })
    }

    fn status(&self) -> i32 {
        let mut sr = 0;
        if self.motor_on {
            sr |= elmo::SR_MOTOR_ON;
        }
        if self.motion != Motion::Hold || self.begin_at.is_some() {
            sr |= elmo::SR_MOVING;
        }
        if matches!(self.fault, SimFault::DriveFault(_)) {
            sr |= elmo::SR_FAULT;
        }
        sr
    }

    fn refuse(&mut self, r: &Request, code: i32) -> Answer {
        self.error_code = code;
        Answer { mnemonic: r.mnemonic, index: r.index, value: Value::Int(code), error: true }
    }

    /// Executes one binary-interpreter request at true time `t`.
    fn interpret(&mut self, r: &Request, t: Instant) -> Answer {
        let ok = |value: Value| Answer { mnemonic: r.mnemonic, index: r.index, value, error: false };
        let echo = r.value.unwrap_or(Value::Int(0));
        let int = r.value.map(Value::as_int);
        let idx = r.index as usize;
        match (r.mnemonic, int) {
            (elmo::MO, Some(on)) => {
                if on != 0 && matches!(self.fault, SimFault::DriveFault(_)) {
                    return self.refuse(r, elmo::EC_MOTOR_OFF);
                }
                self.motor_on = on != 0;
                self.motion = Motion::Hold;
                self.table = None;
                self.reference = self.x;
                lock(&self.obs).pt_running = false;
                ok(echo)
            }
            (elmo::MO, None) => ok(Value::Int(self.motor_on as i32)),
            (elmo::PX, Some(p)) => {
                self.px_offset = p as f64 - self.x.floor();
                ok(echo)
            }
            (elmo::PX, None) => ok(Value::Int(self.reported() as i32)),
            (elmo::UM, Some(m)) => {
                if self.motor_on {
                    return self.refuse(r, elmo::EC_MOTOR_ON);
                }
                self.unit_mode = m;
                ok(echo)
            }
            (elmo::UM, None) => ok(Value::Int(self.unit_mode)),
            (elmo::MP, Some(v)) => {
                let valid = match idx {
                    1 | 2 => (1..=MAX_ROWS as i32).contains(&v),
                    3 => v == 0 || v == 1,
                    4 => (1..=256).contains(&v),
                    _ => return self.refuse(r, elmo::EC_BAD_INDEX),
                };
                if !valid {
                    return self.refuse(r, elmo::EC_RANGE);
                }
                if self.table.is_some() {
                    return self.refuse(r, elmo::EC_MOTOR_ON);
                }
                self.mp[idx] = v;
                ok(echo)
            }
            (elmo::MP, None) if (1..=4).contains(&idx) => ok(Value::Int(self.mp[idx])),
            (elmo::QP, Some(v)) if (1..=MAX_ROWS).contains(&idx) => {
                self.rows[idx] = v;
                self.fresh[idx] = true;
                self.tail = self.next_row(idx);
                ok(echo)
            }
            (elmo::QP, None) if (1..=MAX_ROWS).contains(&idx) => ok(Value::Int(self.rows[idx])),
            (elmo::QP, _) => self.refuse(r, elmo::EC_BAD_INDEX),
            (elmo::PT, Some(row)) => {
                if !(1..=MAX_ROWS as i32).contains(&row) {
                    return self.refuse(r, elmo::EC_RANGE);
                }
                self.start_row = row as usize;
                self.pending = Some(Motion::Table);
                ok(echo)
            }
            (elmo::JV, Some(v)) => {
                self.jog_speed = v as f64;
                self.pending = Some(Motion::Jog { speed: v as f64 });
                ok(echo)
            }
            (elmo::SP, Some(v)) => {
                self.ptp_speed = v as f64;
                ok(echo)
            }
            (elmo::PA, Some(p)) => {
                self.pending = Some(Motion::PointToPoint { target: p as f64 - self.px_offset, speed: self.ptp_speed });
                ok(echo)
            }
            (elmo::BG, _) => {
                if !self.motor_on {
                    return self.refuse(r, elmo::EC_MOTOR_OFF);
                }
                self.reference = self.x;
                self.begin(t);
                ok(echo)
            }
            (elmo::BT, Some(at)) => {
                if !self.motor_on {
                    return self.refuse(r, elmo::EC_MOTOR_OFF);
                }
                self.reference = self.x;
                self.begin_at = Some(at as u32);
                ok(echo)
            }
            (elmo::ST, _) => {
                self.motion = Motion::Hold;
                self.table = None;
                self.pending = None;
                self.begin_at = None;
                lock(&self.obs).pt_running = false;
                ok(echo)
            }
            (elmo::SR, None) => ok(Value::Int(self.status())),
            (elmo::EC, None) => ok(Value::Int(self.error_code)),
            (elmo::IP, None) => ok(Value::Int(if self.barrier_dark() { elmo::IP_LIGHT_BARRIER } else { 0 })),
            (elmo::TM, Some(v)) if idx == 0 => {
                self.clock.set(t, v as u32 as f64);
                ok(echo)
            }
            (elmo::TM, None) if idx == 0 => ok(Value::Int(self.clock.at(t) as i64 as u32 as i32)),
            (elmo::TM, None) if idx == 1 => match self.latched {
                Some(l) => ok(Value::Int(l as i64 as u32 as i32)),
                None => self.refuse(r, elmo::EC_RANGE),
            },
            _ => self.refuse(r, elmo::EC_BAD_COMMAND),
        }
    }

    fn sdo(&mut self, req: SdoRequest) -> CanFrame {
        let node = self.cfg.node;
        match req {
            SdoRequest::Download { index, sub, value } => {
                let slot = match (index, sub) {
                    (canopen::TPDO1_MAPPING, 0..=3) => &mut self.mapping[sub as usize],
                    (canopen::TPDO1_COMM, 2) => &mut self.transmission,
                    (canopen::HEARTBEAT_TIME, 0) => &mut self.heartbeat_ms,
                    (canopen::TPDO1_MAPPING | canopen::TPDO1_COMM, _) => {
                        return canopen::sdo_abort(node, index, sub, canopen::ABORT_NO_SUBINDEX)
                    }
                    _ => return canopen::sdo_abort(node, index, sub, canopen::ABORT_NO_OBJECT),
                };
                *slot = value;
                canopen::sdo_download_ok(node, index, sub)
            }
            SdoRequest::Upload { index, sub } => {
                let value = match (index, sub) {
                    (0x1000, 0) => 0x0002_0192, // device type: DS402 servo drive
                    (canopen::TPDO1_MAPPING, 0..=3) => self.mapping[sub as usize],
                    (canopen::TPDO1_COMM, 2) => self.transmission,
                    (canopen::HEARTBEAT_TIME, 0) => self.heartbeat_ms,
                    (0x6064, 0) => self.reported() as i32 as u32,
                    _ => return canopen::sdo_abort(node, index, sub, canopen::ABORT_NO_OBJECT),
                };
                canopen::sdo_upload_ok(node, index, sub, value)
            }
        }
    }

    fn tpdo_enabled(&self) -> bool {
        self.state == NmtState::Operational
            && self.transmission == 1
            && self.mapping[0] == 3
            && self.mapping[1..] == [canopen::MAP_POSITION_ACTUAL, canopen::MAP_PT_HEAD, canopen::MAP_PT_TAIL]
    }

    /// Handles one received frame; returns the frames to send in reply.
    fn handle(&mut self, tf: &TimedFrame, out: &mut Vec<CanFrame>) {
        let f = &tf.frame;
        let node = self.cfg.node;
        match canopen::classify(f.id()) {
            CobKind::Nmt => {
                let d = f.data();
                if d.len() == 2 && (d[1] == 0 || d[1] == node) {
                    match NmtCommand::from_byte(d[0]) {
                        Some(NmtCommand::Start) => self.state = NmtState::Operational,
                        Some(NmtCommand::Stop) => self.state = NmtState::Stopped,
                        Some(NmtCommand::PreOperational) => self.state = NmtState::PreOperational,
                        Some(NmtCommand::ResetNode | NmtCommand::ResetCommunication) => {
                            self.state = NmtState::PreOperational;
                            out.push(canopen::heartbeat(node, NmtState::BootUp));
                        }
                        None => {}
                    }
                    lock(&self.obs).operational = self.state == NmtState::Operational;
                }
            }
            CobKind::Sync => {
                self.latched = Some(self.clock.at(tf.at).floor());
                if self.tpdo_enabled() {
                    let t =
                        Tpdo1 { position: self.reported() as i32, head: self.head() as u16, tail: self.tail as u16 };
                    out.push(canopen::tpdo1(node, &t));
                }
            }
            CobKind::TimeStamp => {
                if let (Some(master), Some(latched)) = (canopen::parse_time_stamp(f), self.latched) {
                    let error = canopen::wrapping_diff_us(master, latched as i64 as u32) as f64;
                    let step = error.clamp(-self.cfg.max_sync_step_us, self.cfg.max_sync_step_us);
                    let now_local = self.clock.at(tf.at);
                    if let Some(last) = self.clock.last_pair_local {
                        let interval = now_local - last;
                        if interval > 0.0 && error.abs() < self.cfg.max_sync_step_us {
                            // Frequency: remove a fraction of the drift the error shows.
                            self.clock.correction = (self.clock.correction + 0.2 * error / interval).clamp(-1e-3, 1e-3);
                        }
                    }
                    self.clock.set(tf.at, now_local + step);
                    self.clock.last_pair_local = Some(now_local + step);
                    let mut o = lock(&self.obs);
                    o.sync_pairs += 1;
                    o.last_sync_error_us = error;
                }
            }
            CobKind::SdoRx(n) if n == node => match canopen::parse_sdo_request(f) {
                Ok(req) => out.push(self.sdo(req)),
                Err((index, sub, code)) => out.push(canopen::sdo_abort(node, index, sub, code)),
            },
            CobKind::Rpdo2(n) if n == node && self.state == NmtState::Operational => {
                if let Some(req) = Request::parse(f) {
                    let answer = self.interpret(&req, tf.at);
                    out.push(answer.frame(node));
                }
            }
            _ => {}
        }
    }

    fn inject(&mut self, fault: SimFault, out: &mut Vec<CanFrame>) {
        self.fault = fault;
        if let SimFault::DriveFault(code) = fault {
            self.motor_on = false;
            self.motion = Motion::Hold;
            self.table = None;
            lock(&self.obs).pt_running = false;
            out.push(canopen::emergency(self.cfg.node, &Emergency { code, register: 0x01, vendor: [0; 5] }));
        }
    }
}

/// A handle on a running simulated axis: observe it, inject faults.
#[derive(Clone)]
pub struct SimAxisHandle {
    obs: Arc<Mutex<SimObservation>>,
    faults: watch::Sender<SimFault>,
    clock: Arc<Mutex<Clock>>,
}

impl SimAxisHandle {
    /// A snapshot of the axis.
    pub fn observe(&self) -> SimObservation {
        lock(&self.obs).clone()
    }

    /// Injects a fault (or heals with `SimFault::None`).
    pub fn set_fault(&self, fault: SimFault) {
        let _ = self.faults.send(fault);
    }

    /// The drive clock (µs) at true time `t`, as of the last frame the axis handled.
    pub fn drive_time_at(&self, t: Instant) -> f64 {
        self.clock.lock().map(|c| c.at(t)).unwrap_or(f64::NAN)
    }
}

/// Starts a simulated axis on `bus`.
pub fn spawn_axis(bus: &VirtualBus, cfg: SimAxisConfig) -> SimAxisHandle {
    let endpoint = bus.endpoint();
    let obs = Arc::new(Mutex::new(SimObservation::default()));
    let (faults, fault_rx) = watch::channel(SimFault::None);
    let now = Instant::now();
    let clock = Clock {
        anchor: now,
        anchor_local: cfg.clock_offset_us,
        rate: 1.0 + cfg.clock_drift_ppm * 1e-6,
        correction: 0.0,
        last_pair_local: None,
    };
    let shared_clock = Arc::new(Mutex::new(clock));
    let axis = Axis {
        cfg,
        state: NmtState::PreOperational,
        mapping: [0; 4],
        transmission: 0,
        heartbeat_ms: 0,
        clock,
        latched: None,
        motor_on: false,
        unit_mode: 5,
        x: 0.0,
        v: 0.0,
        reference: 0.0,
        px_offset: 0.0,
        motion: Motion::Hold,
        pending: None,
        jog_speed: 0.0,
        ptp_speed: 10_000.0,
        mp: [0, 1, 10, 1, 250],
        rows: [0; MAX_ROWS + 1],
        fresh: [false; MAX_ROWS + 1],
        start_row: 1,
        tail: 1,
        table: None,
        begin_at: None,
        error_code: 0,
        fault: SimFault::None,
        last_tick: now,
        last_tick_local: None,
        obs: obs.clone(),
    };
    tokio::spawn(run_axis(axis, endpoint, fault_rx, shared_clock.clone()));
    SimAxisHandle { obs, faults, clock: shared_clock }
}

async fn run_axis(
    mut axis: Axis,
    mut endpoint: VirtualEndpoint,
    mut faults: watch::Receiver<SimFault>,
    clock: Arc<Mutex<Clock>>,
) {
    let mut out: Vec<CanFrame> = Vec::with_capacity(4);
    let mut next_heartbeat = Instant::now();
    loop {
        let heartbeat_period = Duration::from_millis(axis.heartbeat_ms as u64);
        tokio::select! {
            received = endpoint.recv() => {
                let Ok(tf) = received else { return };
                axis.advance_to(tf.at);
                if axis.fault != SimFault::NoAnswer {
                    axis.handle(&tf, &mut out);
                }
            }
            changed = faults.changed() => {
                if changed.is_err() { return; }
                let fault = *faults.borrow_and_update();
                axis.advance_to(Instant::now());
                axis.inject(fault, &mut out);
            }
            _ = tokio::time::sleep_until(next_heartbeat), if axis.heartbeat_ms > 0 && axis.fault != SimFault::NoAnswer => {
                axis.advance_to(Instant::now());
                out.push(canopen::heartbeat(axis.cfg.node, axis.state));
                next_heartbeat += heartbeat_period;
            }
        }
        if axis.heartbeat_ms == 0 {
            next_heartbeat = Instant::now() + Duration::from_millis(1);
        }
        if let Ok(mut c) = clock.lock() {
            *c = axis.clock;
        }
        for f in out.drain(..) {
            if endpoint.send(f).await.is_err() {
                return;
            }
        }
    }
}
