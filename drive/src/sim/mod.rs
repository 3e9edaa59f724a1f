//! A simulated Elmo servo axis: a CANopen slave on the virtual bus that behaves like one axis
//! of the "DUO Whistle" as mprd drives it (SPEC §8).
//!
//! - NMT states; an SDO server for the objects used (TPDO1 mapping and transmission type,
//!   heartbeat producer time and consumer entry, device type, identity, position actual value)
//!   that aborts with CiA 301's codes for other objects; TPDO1 on every SYNC once mapped.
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
//! - A heartbeat consumer (0x1016): when the node's heartbeat stops for longer than the consumer
//!   time, an EMCY 0x8130 and a quick stop to standstill (`consumer`).
//! - Fault injection: blocked axis, free-rolling axis, drive fault (EMCY, motor off), no answer.
//! - Or, with [`DriveProfile::Cia402Csp`], a CiA 402 drive in cyclic synchronous position
//!   instead of the binary interpreter and the table (`csp`).
//!
//! Modules along the same seams: `clock` (the drifting drive clock), `table` (the cyclic PT
//! table and its interpolation), `motor` (the position loop's tick and the motor), and
//! `interpreter` (binary interpreter and SDO server); this file holds the axis, its CAN frame
//! handling and the task that runs it.

mod clock;
mod consumer;
mod csp;
mod interpreter;
mod motor;
mod table;

use crate::bus::{BusError, CanBus, TimedFrame};
use crate::canopen::{self, CobKind, Emergency, NmtCommand, NmtState, SdoRequest, Tpdo1};
use crate::elmo::{self, Answer, Request, Value};
use crate::frame::CanFrame;
use crate::virtual_bus::VirtualBus;
use clock::Clock;
pub use consumer::STANDSTILL_COUNTS_PER_S;
pub use interpreter::{ELMO_VENDOR_ID, SIM_PRODUCT_CODE, SIM_REVISION};
pub use mprd_common::model::DriveProfile;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;
use table::{Motion, TableRun};
use tokio::sync::watch;
use tokio::time::Instant;

/// Position loop period of the drive (s).
pub const LOOP_PERIOD: f64 = mprd_common::timing::PT_TICK_US as f64 * 1e-6;
/// The position loop period (µs of the drive clock).
const TICK_US: f64 = mprd_common::timing::PT_TICK_US as f64;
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
    /// The drive's profile: an Elmo axis with the binary interpreter and PT tables, or a
    /// CiA 402 CSP drive.
    pub profile: DriveProfile,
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
            profile: DriveProfile::ElmoPt,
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
    /// Heartbeats of the monitored node missed (quick stops of the heartbeat consumer).
    pub heartbeat_losses: u64,
    /// At the last miss: the consumer time it ran out of (ms).
    pub heartbeat_consumer_ms: u16,
    /// At the last miss: the time since the last heartbeat heard (s).
    pub heartbeat_silence_s: f64,
    /// Quick stops the misses caused (those with the motor on).
    pub quick_stops: u64,
    /// At the last quick stop: the axis speed it braked from (counts/s).
    pub quick_stop_from_counts_per_s: f64,
    /// The last quick stop's time from the miss to standstill (s); `None` while braking.
    pub quick_stop_s: Option<f64>,
    /// The last quick stop's time from the last heartbeat heard to standstill (s).
    pub standstill_after_heartbeat_s: Option<f64>,
    /// A CSP drive's CiA 402 states, in the order it entered them.
    pub cia402_states: Vec<&'static str>,
    /// SYNCs a CSP drive received.
    pub csp_syncs: u64,
    /// RPDO1s a CSP drive took over at a SYNC.
    pub csp_rpdos: u64,
    /// The target (counts) of the last RPDO1 taken over.
    pub csp_last_target: Option<i32>,
}

struct Axis {
    cfg: SimAxisConfig,
    state: NmtState,
    mapping: [u32; 4],
    transmission: u32,
    heartbeat_ms: u32,
    /// Object 0x1016:1, the heartbeat consumer entry (node, consumer time in ms).
    consumer_entry: u32,
    /// When the monitored node's heartbeat was last heard (monitoring active).
    heard: Option<Instant>,
    /// A quick stop braking towards standstill.
    quick_stop: Option<consumer::QuickStop>,
    /// An EMCY code to send after the ticks that raised it.
    pending_emcy: Option<u16>,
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
    /// The CiA 402 profile's state (a CSP drive only).
    csp: Option<csp::Csp>,
    obs: Arc<Mutex<SimObservation>>,
}

fn lock(m: &Mutex<SimObservation>) -> MutexGuard<'_, SimObservation> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Axis {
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
                    self.last_tick_local = Some((now_local / TICK_US).floor() * TICK_US);
                    self.last_tick = t;
                    break;
                }
            };
            let next_local = last + TICK_US;
            if next_local > now_local {
                break;
            }
            let behind = Duration::from_nanos(((now_local - next_local) / rate * 1000.0).max(0.0) as u64);
            let at = t.checked_sub(behind).unwrap_or(t).max(self.last_tick);
            self.last_tick = at;
            self.last_tick_local = Some(next_local);
            self.check_heartbeat(at);
            self.tick(at);
            self.note_standstill(at);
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
                            // Communication objects back to their defaults: no heartbeat produced
                            // or consumed.
                            self.state = NmtState::PreOperational;
                            self.heartbeat_ms = 0;
                            self.consumer_entry = 0;
                            self.heard = None;
                            if self.is_csp() {
                                self.set_state(crate::cia402::State::SwitchOnDisabled);
                                self.csp = Some(csp::Csp::new(node));
                                self.mapping = [0; 4];
                                self.transmission = 0;
                            }
                            out.push(canopen::heartbeat(node, NmtState::BootUp));
                        }
                        None => {}
                    }
                    lock(&self.obs).operational = self.state == NmtState::Operational;
                }
            }
            CobKind::Sync if self.is_csp() => {
                self.latched = Some(self.clock.at(tf.at).floor());
                if let Some(f) = self.csp_tpdo1() {
                    out.push(f);
                }
                self.csp_sync();
            }
            CobKind::Rpdo1(n) if n == node => self.receive_rpdo1(f),
            CobKind::Sync => {
                self.latched = Some(self.clock.at(tf.at).floor());
                if self.tpdo_enabled() {
                    let t = Tpdo1 {
                        position: self.reported() as i32,
                        head: self.head() as u16,
                        tail: self.tail as u16,
                        statusword: 0,
                    };
                    out.push(canopen::tpdo1(node, &t));
                }
            }
            // A CSP drive's loop follows the SYNCs, not a clock set by time stamps: stepping its
            // tick grid would stretch or cut the interpolation of each target.
            CobKind::TimeStamp if self.is_csp() => {}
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
            CobKind::Heartbeat(n) => self.heard_heartbeat(n, tf.at),
            CobKind::SdoRx(n) if n == node => match canopen::parse_sdo_request(f) {
                Ok(req) => out.push(self.sdo(req)),
                Err((index, sub, code)) => out.push(canopen::sdo_abort(node, index, sub, code)),
            },
            CobKind::Rpdo2(n) if n == node && self.state == NmtState::Operational && !self.is_csp() => {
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
            self.set_state(crate::cia402::State::Fault);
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
    /// Whether the axis has stopped running (its bus failed or closed).
    pub fn ended(&self) -> bool {
        self.faults.is_closed()
    }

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
    spawn_axis_on(bus.endpoint(), cfg)
}

/// Starts a simulated axis on its own bus endpoint (a virtual bus's, or a connection to a
/// socketcand server such as `mprd-can-hub`); it runs until the endpoint fails or its handle
/// and fault sender are gone.
pub fn spawn_axis_on<B: CanBus + 'static>(endpoint: B, cfg: SimAxisConfig) -> SimAxisHandle {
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
    let csp = (cfg.profile == DriveProfile::Cia402Csp).then(|| csp::Csp::new(cfg.node));
    let axis = Axis {
        csp,
        cfg,
        state: NmtState::PreOperational,
        mapping: [0; 4],
        transmission: 0,
        heartbeat_ms: 0,
        consumer_entry: 0,
        heard: None,
        quick_stop: None,
        pending_emcy: None,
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

async fn run_axis<B: CanBus>(
    mut axis: Axis,
    mut endpoint: B,
    mut faults: watch::Receiver<SimFault>,
    clock: Arc<Mutex<Clock>>,
) {
    let mut out: Vec<CanFrame> = Vec::with_capacity(4);
    let mut next_heartbeat = Instant::now();
    loop {
        let heartbeat_period = Duration::from_millis(axis.heartbeat_ms as u64);
        // One tick past the consumer time's end; every 2 ms while a quick stop brakes.
        let tick = Duration::from_micros(TICK_US as u64);
        let wake = match (axis.quick_stop.is_some(), axis.heartbeat_deadline()) {
            (true, _) => Some(Instant::now() + Duration::from_millis(2)),
            (false, deadline) => deadline.map(|d| d + tick),
        };
        let watch_needed = wake.is_some();
        let wake_at = wake.unwrap_or_else(Instant::now);
        // Received frames first: after the thread was held, a SYNC already on the bus must latch
        // the position of its own time. A heartbeat due meanwhile would advance the axis to now
        // first, and the SYNC would then report where the axis is after the hold (the measured
        // speeds of the next cycles jumped by ±6 rad/s after a 26 ms hold of the machine).
        tokio::select! {
            biased;
            received = endpoint.recv() => {
                let tf = match received {
                    Ok(tf) => tf,
                    Err(BusError::Closed) => return,
                    Err(e) => {
                        tracing::warn!("simulated axis {}: {e}", axis.cfg.node);
                        return;
                    }
                };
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
            // Nothing arrives once the node is gone: the consumer time's end and the quick stop
            // that follows run on timers of their own.
            _ = tokio::time::sleep_until(wake_at), if watch_needed => {
                axis.advance_to(Instant::now());
            }
        }
        if let Some(code) = axis.pending_emcy.take() {
            if axis.fault != SimFault::NoAnswer {
                out.push(canopen::emergency(axis.cfg.node, &Emergency { code, register: 0x11, vendor: [0; 5] }));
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
