//! The wheel-cell driver: the low-level interface of SPEC §8 for all wheel cells on one bus.
//!
//! - `init`: NMT start, TPDO1 remap, the heartbeat consumer (0x1016: this node's heartbeat,
//!   [`DriverConfig::heartbeat_consumer`]), PT-table parameterisation (MO=0, UM=5, PX=0, MP[1]=1,
//!   MP[2]=10, MP[3]=1, MP[4]=N with T_d = N × 0.4 ms, QP[1..3]=0, PT=1, MO=1), a coarse clock
//!   preset (TM), then SYNC/time-stamp pairs until every drive clock is locked; the residual is
//!   reported.
//! - `reference`: every steering axis jogs to its light barrier, which becomes position 0, then
//!   moves to β = 0, i.e. drive angle β_os.
//! - `arm_start`: fills the first rows with the current positions and arms a time-triggered begin
//!   (BT) at a master time; drive clocks are locked to the master's, so all axes begin together.
//! - `cycle`: once per T_d: SYNC + time stamp, actual values from every TPDO1, then the next PT row
//!   of every axis, written exactly when the drive needs it (three cycles before it is reached)
//!   plus a guard copy behind it, so a late or missing cycle holds position instead of replaying
//!   a row of the previous lap. Underruns (rows the drive read before they were written) and
//!   following errors are reported as [`DriveFault`]s. The row accounting is a pure value per
//!   axis, [`crate::ledger::RowLedger`].
//!
//! Positions on the drive: steering counts = drive angle (β + β_os) × steer counts per rad, zero
//! at the light barrier; wheel counts integrate speed, inc_k = inc_{k−1} + ω·T_d × counts per rad.
//!
//! An axis whose model says `profile = "cia402_csp"` is a CiA 402 drive in cyclic synchronous
//! position instead (`csp`): mapped, enabled and homed by SDO, one target per cycle in its RPDO1,
//! taken over at the next SYNC. Every axis's commands pass a [`delay::Delay`] that holds it back
//! to [`DriverConfig::lag_cycles`], so that axes of different profiles move in step.

mod csp;
pub mod delay;

use crate::bus::CanBus;
use crate::canopen::{self, NmtCommand};
use crate::client::{CanOpenError, DriveBus, DriveFault};
use crate::elmo::{self, Request, Value};
use mprd_common::model::{DriveConstants, DriveProfile, SteerHoming};
use mprd_common::RobotModel;
use std::f64::consts::TAU;
use std::time::Duration;
use tokio::time::Instant;

pub use crate::ledger::TABLE_ROWS;
use crate::ledger::{RowCommand, RowLedger, ROWS_AT_BEGIN};
use mprd_common::messages::MAX_LEAD_ROWS;

/// Settings of the driver.
#[derive(Debug, Clone, PartialEq)]
pub struct DriverConfig {
    /// Cycle time T_d: a whole number (1 to 256) of 0.4 ms steps.
    pub cycle: Duration,
    /// How long to wait for a binary-interpreter answer.
    pub answer_timeout: Duration,
    /// How long to wait for an SDO answer.
    pub sdo_timeout: Duration,
    /// Most SYNC/time-stamp pairs to spend on locking the clocks.
    pub max_sync_pairs: u32,
    /// |drive − master| at SYNC (µs) below which a clock counts as locked.
    pub lock_threshold_us: f64,
    /// Consecutive pairs within the threshold that make a lock.
    pub lock_pairs: u32,
    /// Interval between pairs while locking.
    pub pair_interval: Duration,
    /// Steering speed while searching the light barrier (rad/s of the cage).
    pub reference_speed: f64,
    /// Following error of a steering axis that counts as a fault (rad).
    pub steer_following_limit: f64,
    /// Following error of a wheel axis that counts as a fault (rad).
    pub wheel_following_limit: f64,
    /// Cycles a following error must last to be reported.
    pub following_cycles: u32,
    /// Write a guard copy of each row behind it (holds position if a cycle is late).
    pub guard_row: bool,
    /// Delay of the cycle's SYNC after the drives' row boundary.
    pub sync_phase: Duration,
    /// Extra rows written ahead of the one the drive reads next: each adds one cycle of
    /// latency and one cycle of tolerance to a late writer (0: the SPEC's three-cycle lag).
    pub lead_rows: u64,
    /// The CANopen node id of this node's own heartbeat (no drive may use it).
    pub heartbeat_node: u8,
    /// Consumer time given to every drive for that heartbeat (0x1016): a drive that hears none
    /// for longer quick-stops on its own and sends EMCY 0x8130. 1 to 65 535 ms.
    pub heartbeat_consumer: Duration,
    /// Cycles from the cycle a command is issued for to its effect, for every axis: the
    /// formation's (`Settings::drive_lag_cycles`). Faster axes are held back to it. `None`: the
    /// slowest axis's of this robot.
    pub lag_cycles: Option<usize>,
    /// How long a CiA 402 drive may take to reach a state the controlword asked for.
    pub state_timeout: Duration,
}

impl DriverConfig {
    /// Defaults for cycle time `cycle`.
    pub fn new(cycle: Duration) -> Self {
        DriverConfig {
            cycle,
            answer_timeout: Duration::from_millis(20),
            sdo_timeout: Duration::from_millis(50),
            max_sync_pairs: 200,
            lock_threshold_us: 5.0,
            lock_pairs: 5,
            pair_interval: Duration::from_millis(2),
            reference_speed: 0.5,
            steer_following_limit: 0.15,
            wheel_following_limit: 0.5,
            following_cycles: 3,
            guard_row: true,
            sync_phase: cycle / 10,
            lead_rows: 0,
            heartbeat_node: canopen::CONTROLLER_NODE,
            heartbeat_consumer: crate::heartbeat::default_consumer_time(cycle),
            lag_cycles: None,
            state_timeout: Duration::from_millis(200),
        }
    }

    /// Interpolation steps per row, N = T_d / 0.4 ms.
    pub fn steps_per_row(&self) -> Result<u32, DriverError> {
        let us = self.cycle.as_micros().min(u64::MAX as u128) as u64;
        mprd_common::timing::steps_per_row(us).map_err(|e| DriverError::Config(e.to_string()))
    }

    /// Cycles between the cycle a command is written for and an axis of profile `profile`
    /// standing at it, before any delay (Elmo PT: three plus the lead rows; CSP: two).
    pub fn profile_lag_cycles(&self, profile: DriveProfile) -> usize {
        mprd_common::timing::profile_lag_cycles(profile, self.lead_rows)
    }
}

/// Errors of the driver.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DriverError {
    /// A CANopen transaction failed.
    #[error(transparent)]
    CanOpen(#[from] CanOpenError),
    /// The model or the settings cannot be driven.
    #[error("configuration: {0}")]
    Config(String),
    /// A drive missed this node's heartbeat and quick-stopped on its own.
    #[error(
        "node {node} stopped on its own: it heard no heartbeat of this node for more than {consumer_ms} ms \
         (the node's process or its bus was held that long)"
    )]
    HeartbeatMissed {
        /// The drive's node id.
        node: u8,
        /// Its consumer time (ms).
        consumer_ms: u64,
    },
    /// A drive clock did not lock.
    #[error("node {node}: drive clock not locked after {pairs} SYNC/time-stamp pairs (residual {residual_us:.1} µs)")]
    ClockNotLocked {
        /// Node.
        node: u8,
        /// Pairs spent.
        pairs: u32,
        /// Last |drive − master| (µs).
        residual_us: f64,
    },
    /// The light barrier of a steering axis was not found within one and a half cage turns.
    #[error("wheel {wheel} (steering node {node}): light barrier not found")]
    ReferenceNotFound {
        /// Wheel id.
        wheel: u32,
        /// Steering node.
        node: u8,
    },
    /// An operation needs a state the driver is not in.
    #[error("driver: {0}")]
    State(String),
}

/// Setpoint of one wheel cell for one cycle.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WheelCommand {
    /// Drive angle β + β_os of the steering (rad).
    pub drive_angle: f64,
    /// Wheel speed ω (rad/s).
    pub omega: f64,
}

/// Actual values of one wheel cell, from the TPDO1s of the last SYNC.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WheelActual {
    /// Wheel (cell) id.
    pub id: u32,
    /// Steering angle β (rad).
    pub beta: f64,
    /// Drive angle β + β_os (rad).
    pub drive_angle: f64,
    /// Wheel speed ω (rad/s) over the last cycle.
    pub omega: f64,
    /// Wheel angle (rad) since init.
    pub wheel_angle: f64,
}

/// Clock lock result of one drive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockLock {
    /// Node.
    pub node: u8,
    /// |drive − master| at the last SYNC (µs).
    pub residual_us: f64,
}

/// Result of `init`.
#[derive(Debug, Clone, PartialEq)]
pub struct InitReport {
    /// SYNC/time-stamp pairs used to lock all clocks.
    pub pairs: u32,
    /// Residual per node.
    pub clocks: Vec<ClockLock>,
}

/// Result of one cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleReport {
    /// Transmit time of this cycle's SYNC.
    pub sync_at: Instant,
    /// Whether table rows were written (false before the armed start).
    pub wrote: bool,
    /// Rows the drives read that were not (yet) written, summed over all axes, this cycle.
    pub underruns: u64,
    /// The most such rows of any one axis this cycle: the cycles of motion the robot lost (its
    /// wheels held or replayed old rows instead of following the commands).
    pub rows_lost: u64,
    /// Whether position was held (setpoints missing or an underrun).
    pub held: bool,
}

#[derive(Debug, Clone, Copy)]
struct Axis {
    node: u8,
    /// The drive's profile.
    profile: DriveProfile,
    /// Its commands, held back to the formation's lag.
    delay: delay::Delay,
    /// CSP: the raw drive position (counts) of this axis's zero (its home, found by the node).
    origin: i32,
    /// CSP: the target (counts from `origin`) of the last cycle, and the one before it: the
    /// drive stands at the older at this SYNC.
    targets: [f64; 2],
    counts_per_rad: f64,
    following_limit_counts: f64,
    /// Which table rows are written and read (see [`RowLedger`]).
    rows: RowLedger,
    position: i32,
    /// Master time (µs) of the SYNC at which `position` was latched.
    position_at_us: u64,
    /// The position before, and the master time (µs) of its SYNC.
    previous_position: Option<(i32, u64)>,
    following_count: u32,
    following_reported: bool,
    /// Its drive faulted (EMCY, motor off): no rows are written to it, nothing is checked.
    retired: bool,
}

impl Axis {
    fn new(node: u8, profile: DriveProfile, counts_per_rad: f64, limit_rad: f64) -> Self {
        Axis {
            node,
            profile,
            delay: delay::Delay::new(0),
            origin: 0,
            targets: [0.0; 2],
            counts_per_rad,
            following_limit_counts: limit_rad * counts_per_rad,
            rows: RowLedger::default(),
            position: 0,
            position_at_us: 0,
            previous_position: None,
            following_count: 0,
            following_reported: false,
            retired: false,
        }
    }

    fn is_csp(&self) -> bool {
        self.profile == DriveProfile::Cia402Csp
    }
}

#[derive(Debug, Clone, Copy)]
struct Cell {
    id: u32,
    offset: f64,
    /// Drive angle (rad) the reference run ends at: the wheel's rest β plus β_os.
    rest: f64,
    steer: Axis,
    wheel: Axis,
}

/// The driver of all wheel cells on one bus.
pub struct WheelCellDriver<B: CanBus> {
    bus: DriveBus<B>,
    cfg: DriverConfig,
    steps: u32,
    cells: Vec<Cell>,
    actual: Vec<WheelActual>,
    batch: Vec<(u8, Request)>,
    /// This cycle's RPDO1s to the CSP drives.
    rpdos: Vec<crate::frame::CanFrame>,
    /// How the steering axes find their reference.
    homing: SteerHoming,
    /// Master time (µs) of the last SYNC, for the cycles a CSP drive went without one.
    last_sync_us: Option<u64>,
    /// The SYNC of the drive's first cycle on the armed schedule, if it has CSP axes: when they
    /// began the drive (they have no time-triggered begin).
    csp_began: Option<Instant>,
    start_us: Option<u64>,
    initialised: bool,
    /// Consecutive cycles in which some TPDO1 missed its deadline.
    late_actuals: u32,
    /// What the driver is doing or did last, for a report when a stop interrupts it.
    phase: &'static str,
}

/// Consecutive cycles a drive's actual values may miss their deadline (its rows are written on
/// from the time-triggered schedule meanwhile) before the cycle fails naming it.
const LATE_ACTUALS_LIMIT: u32 = 3;

fn int(v: i32) -> Value {
    Value::Int(v)
}

impl<B: CanBus> WheelCellDriver<B> {
    /// A driver for the wheels of `model` (steered wheels with both node ids) on `bus`.
    pub fn new(bus: B, model: &RobotModel, cfg: DriverConfig) -> Result<Self, DriverError> {
        let steps = cfg.steps_per_row()?;
        let DriveConstants { wheel_counts_per_rev, steer_counts_per_rev, homing, .. } = model.drive;
        let mut cells = Vec::new();
        for w in &model.wheels {
            let (Some(drive), Some(steer)) = (w.drive_node, w.steer_node) else {
                if w.drive_node.is_some() || w.steer_node.is_some() {
                    return Err(DriverError::Config(format!("wheel {} needs both drive_node and steer_node", w.id)));
                }
                continue;
            };
            let (steer_profile, drive_profile) =
                (w.steer_axis_profile(&model.drive), w.drive_axis_profile(&model.drive));
            cells.push(Cell {
                id: w.id,
                offset: w.offset,
                rest: w.rest_beta() + w.offset,
                steer: Axis::new(steer, steer_profile, steer_counts_per_rev / TAU, cfg.steer_following_limit),
                wheel: Axis::new(drive, drive_profile, wheel_counts_per_rev / TAU, cfg.wheel_following_limit),
            });
        }
        // Every axis moves with one lag: the faster ones are held back to the slowest (or to the
        // formation's, which is never shorter).
        let slowest = cells
            .iter()
            .flat_map(|c| [c.steer.profile, c.wheel.profile])
            .map(|p| cfg.profile_lag_cycles(p))
            .max()
            .unwrap_or(0);
        let lag = cfg.lag_cycles.unwrap_or(slowest);
        if lag < slowest {
            return Err(DriverError::Config(format!(
                "robot '{}': the formation's drive lag of {lag} cycles is shorter than its own drives' {slowest}",
                model.name
            )));
        }
        for c in &mut cells {
            for a in [&mut c.steer, &mut c.wheel] {
                let hold_back = lag - cfg.profile_lag_cycles(a.profile);
                if hold_back > delay::MAX_DELAY_CYCLES {
                    return Err(DriverError::Config(format!(
                        "robot '{}': node {} would have to be held back {hold_back} cycles (at most {})",
                        model.name,
                        a.node,
                        delay::MAX_DELAY_CYCLES
                    )));
                }
                a.delay = delay::Delay::new(hold_back);
            }
        }
        if cells.is_empty() {
            return Err(DriverError::Config(format!("robot '{}' has no wheel with CANopen node ids", model.name)));
        }
        if let Some(c) = cells.iter().find(|c| c.steer.node == cfg.heartbeat_node || c.wheel.node == cfg.heartbeat_node)
        {
            return Err(DriverError::Config(format!(
                "robot '{}': wheel {} uses CANopen node id {}, which is the node's own (its heartbeat)",
                model.name, c.id, cfg.heartbeat_node
            )));
        }
        let consumer_ms = cfg.heartbeat_consumer.as_millis();
        if !(1..=u16::MAX as u128).contains(&consumer_ms) {
            return Err(DriverError::Config(format!(
                "heartbeat consumer time {consumer_ms} ms: must be 1 to {} ms",
                u16::MAX
            )));
        }
        let actual = cells.iter().map(|c| WheelActual { id: c.id, ..WheelActual::default() }).collect();
        let batch = Vec::with_capacity(4 * cells.len());
        let rpdos = Vec::with_capacity(2 * cells.len());
        let mut bus = DriveBus::new(bus);
        for a in cells.iter().flat_map(|c| [c.steer, c.wheel]).filter(|a| a.is_csp()) {
            bus.set_tpdo1_layout(a.node, canopen::Tpdo1Layout::Cia402);
        }
        Ok(WheelCellDriver {
            bus,
            cfg,
            steps,
            cells,
            actual,
            batch,
            rpdos,
            homing,
            last_sync_us: None,
            csp_began: None,
            start_us: None,
            initialised: false,
            phase: "idle",
            late_actuals: 0,
        })
    }

    /// The driver's settings.
    pub fn config(&self) -> &DriverConfig {
        &self.cfg
    }

    /// The CANopen bus (for its clock and fault queue).
    pub fn bus(&mut self) -> &mut DriveBus<B> {
        &mut self.bus
    }

    /// Actual values of every wheel cell, in model order, as of the last cycle.
    pub fn actuals(&self) -> &[WheelActual] {
        &self.actual
    }

    /// Retires the axis of node `node` for the rest of the drive (its drive faulted: EMCY,
    /// amplifier off): no more table rows are written to it, its underruns and following errors
    /// are not checked, and the cycle does not wait for its actual values (they are still read
    /// when they come). False if no axis has that node id.
    pub fn retire(&mut self, node: u8) -> bool {
        let axis = self.cells.iter_mut().flat_map(|c| [&mut c.steer, &mut c.wheel]).find(|a| a.node == node);
        match axis {
            Some(a) => {
                a.retired = true;
                true
            }
            None => false,
        }
    }

    /// Takes the next reported fault.
    pub fn take_fault(&mut self) -> Option<DriveFault> {
        self.bus.take_fault()
    }

    fn nodes(&self) -> impl Iterator<Item = u8> + '_ {
        self.cells.iter().flat_map(|c| [c.steer.node, c.wheel.node])
    }

    /// The nodes of the Elmo PT axes (the binary interpreter's).
    fn pt_nodes(&self) -> impl Iterator<Item = u8> + '_ {
        self.cells.iter().flat_map(|c| [c.steer, c.wheel]).filter(|a| !a.is_csp()).map(|a| a.node)
    }

    /// Every Elmo PT axis gets `request`.
    async fn all(&mut self, request: Request) -> Result<(), DriverError> {
        self.batch.clear();
        let nodes: Vec<u8> = self.pt_nodes().collect();
        self.batch.extend(nodes.into_iter().map(|n| (n, request)));
        self.bus.elmo_batch(&self.batch, self.cfg.answer_timeout).await?;
        Ok(())
    }

    /// When to start cycle `k` (0 = the first cycle after the armed start): the SYNC goes out
    /// `sync_phase` after the drives' row boundary, so that read pointers are never sampled
    /// at a boundary. `None` before a start is armed.
    pub fn cycle_instant(&self, k: u64) -> Option<Instant> {
        let start = self.start_us?;
        let at = start + k * self.cfg.cycle.as_micros() as u64 + self.cfg.sync_phase.as_micros() as u64;
        Some(self.bus.instant_of(at))
    }

    /// The armed start time (master µs), if any.
    pub fn start_us(&self) -> Option<u64> {
        self.start_us
    }

    /// Parameterises every drive and locks its clock.
    pub async fn init(&mut self) -> Result<InitReport, DriverError> {
        self.phase = "parameterising the drives and locking their clocks";
        self.last_sync_us = None;
        let nodes: Vec<u8> = self.pt_nodes().collect();
        let csp_nodes: Vec<u8> = self.csp_nodes().collect();
        // PDOs are mapped in pre-operational, then every drive is started.
        self.bus.nmt(NmtCommand::PreOperational, 0).await?;
        // Every drive consumes this node's heartbeat: when the node stops, they stop.
        let consumer_ms = self.cfg.heartbeat_consumer.as_millis().min(u16::MAX as u128) as u16;
        let consumer = canopen::heartbeat_consumer_entry(self.cfg.heartbeat_node, consumer_ms);
        for &node in &nodes {
            for (index, sub, value, size) in canopen::TPDO1_REMAP {
                self.bus.sdo_write(node, index, sub, value, size, self.cfg.sdo_timeout).await?;
            }
        }
        self.configure_csp(&csp_nodes).await?;
        for node in self.nodes().collect::<Vec<_>>() {
            self.bus.sdo_write(node, canopen::HEARTBEAT_CONSUMER, 1, consumer, 4, self.cfg.sdo_timeout).await?;
        }
        self.bus.nmt(NmtCommand::Start, 0).await?;
        // A drive that missed the heartbeat while this node was re-initialising (its last drive
        // object gone, the new producer not yet beating) sent its EMCY before it answered the
        // write above: that miss is over.
        let forgotten = self.bus.forget_heartbeat_misses();
        if forgotten > 0 {
            tracing::info!("{forgotten} drives had missed the heartbeat before init configured them again");
        }
        let steps = self.steps as i32;
        let sequence = [
            Request::set(elmo::MO, 0, int(0)),
            Request::set(elmo::UM, 0, int(5)),
            Request::set(elmo::PX, 0, int(0)),
            Request::set(elmo::MP, 1, int(1)),
            Request::set(elmo::MP, 2, int(TABLE_ROWS as i32)),
            Request::set(elmo::MP, 3, int(1)),
            Request::set(elmo::MP, 4, int(steps)),
            Request::set(elmo::QP, 1, int(0)),
            Request::set(elmo::QP, 2, int(0)),
            Request::set(elmo::QP, 3, int(0)),
            Request::set(elmo::PT, 0, int(1)),
            Request::set(elmo::MO, 0, int(1)),
        ];
        if !nodes.is_empty() {
            for r in sequence {
                self.all(r).await?;
            }
        }
        self.enable_csp(&csp_nodes).await?;
        // CSP drives act on SYNC: they have no clock to lock.
        let report = if nodes.is_empty() {
            InitReport { pairs: 0, clocks: Vec::new() }
        } else {
            self.lock_clocks(&nodes).await?
        };
        for c in &mut self.cells {
            for a in [&mut c.steer, &mut c.wheel] {
                a.rows = RowLedger::default();
                a.previous_position = None;
                self.late_actuals = 0;
            }
        }
        self.initialised = true;
        Ok(report)
    }

    async fn lock_clocks(&mut self, nodes: &[u8]) -> Result<InitReport, DriverError> {
        // Coarse preset: the master time the frame will have when it is on the bus.
        let preset_lead = Duration::from_micros(200);
        for &node in nodes {
            let at = self.bus.micros_at(Instant::now() + preset_lead) as u32;
            self.bus.elmo(node, Request::set(elmo::TM, 0, int(at as i32)), self.cfg.answer_timeout).await?;
        }
        let mut in_lock = vec![0u32; nodes.len()];
        let mut residual = vec![f64::INFINITY; nodes.len()];
        let query = Request::query(elmo::TM, 1);
        for pair in 1..=self.cfg.max_sync_pairs {
            let sync_at = self.bus.sync_with_time_stamp().await?;
            let master = self.bus.micros_at(sync_at) as u32;
            for (i, &node) in nodes.iter().enumerate() {
                let latched = self.bus.elmo(node, query, self.cfg.answer_timeout).await?.as_int() as u32;
                let error = canopen::wrapping_diff_us(latched, master) as f64;
                residual[i] = error.abs();
                in_lock[i] = if error.abs() <= self.cfg.lock_threshold_us { in_lock[i] + 1 } else { 0 };
            }
            if in_lock.iter().all(|&n| n >= self.cfg.lock_pairs) {
                let clocks =
                    nodes.iter().zip(&residual).map(|(&node, &r)| ClockLock { node, residual_us: r }).collect();
                return Ok(InitReport { pairs: pair, clocks });
            }
            tokio::time::sleep_until(sync_at + self.cfg.pair_interval).await;
        }
        let (i, worst) =
            residual.iter().enumerate().fold((0, 0.0f64), |acc, (i, &r)| if r > acc.1 { (i, r) } else { acc });
        Err(DriverError::ClockNotLocked { node: nodes[i], pairs: self.cfg.max_sync_pairs, residual_us: worst })
    }

    /// Homes every steering axis on its light barrier and moves it to its rest angle
    /// ([`mprd_common::model::Wheel::rest_beta`]).
    pub async fn reference(&mut self) -> Result<(), DriverError> {
        if !self.initialised {
            return Err(DriverError::State("reference before init".into()));
        }
        let t = self.cfg.answer_timeout;
        let speeds: Vec<(u8, f64)> =
            self.cells.iter().filter(|c| !c.steer.is_csp()).map(|c| (c.steer.node, c.steer.counts_per_rad)).collect();
        let poll = Duration::from_millis(2);
        self.phase = "backing the steering out of the light barriers";
        // An axis that starts inside the barrier first backs out of it, so that every axis
        // meets the barrier's edge turning in the positive direction.
        for &(node, k) in &speeds {
            if self.bus.elmo(node, Request::query(elmo::IP, 0), t).await?.as_int() & elmo::IP_LIGHT_BARRIER == 0 {
                continue;
            }
            let jog = -(self.cfg.reference_speed * k).round() as i32;
            self.bus.elmo(node, Request::set(elmo::JV, 0, int(jog)), t).await?;
            self.bus.elmo(node, Request::set(elmo::BG, 0, int(0)), t).await?;
            let deadline = Instant::now() + Duration::from_secs_f64(TAU / self.cfg.reference_speed);
            while self.bus.elmo(node, Request::query(elmo::IP, 0), t).await?.as_int() & elmo::IP_LIGHT_BARRIER != 0 {
                if Instant::now() > deadline {
                    let wheel = self.cells.iter().find(|c| c.steer.node == node).map_or(0, |c| c.id);
                    return Err(DriverError::ReferenceNotFound { wheel, node });
                }
                tokio::time::sleep(poll).await;
            }
            self.bus.elmo(node, Request::set(elmo::ST, 0, int(0)), t).await?;
        }
        for &(node, k) in &speeds {
            let jog = (self.cfg.reference_speed * k).round() as i32;
            self.bus.elmo(node, Request::set(elmo::JV, 0, int(jog)), t).await?;
            self.bus.elmo(node, Request::set(elmo::BG, 0, int(0)), t).await?;
        }
        self.phase = "turning the steering towards the light barriers";
        let mut start = vec![None; speeds.len()];
        let mut found = vec![false; speeds.len()];
        let search_limit = |k: f64| 1.5 * TAU * k;
        let deadline = Instant::now() + Duration::from_secs_f64(1.5 * TAU / self.cfg.reference_speed + 1.0);
        while found.iter().any(|f| !f) {
            if Instant::now() > deadline {
                break;
            }
            for (i, &(node, k)) in speeds.iter().enumerate() {
                if found[i] {
                    continue;
                }
                let ip = self.bus.elmo(node, Request::query(elmo::IP, 0), t).await?.as_int();
                let px = self.bus.elmo(node, Request::query(elmo::PX, 0), t).await?.as_int();
                let origin = *start[i].get_or_insert(px);
                if ip & elmo::IP_LIGHT_BARRIER != 0 {
                    self.bus.elmo(node, Request::set(elmo::ST, 0, int(0)), t).await?;
                    let now = self.bus.elmo(node, Request::query(elmo::PX, 0), t).await?.as_int();
                    self.bus.elmo(node, Request::set(elmo::PX, 0, int(now - px)), t).await?;
                    found[i] = true;
                } else if ((px - origin) as f64).abs() > search_limit(k) {
                    self.bus.elmo(node, Request::set(elmo::ST, 0, int(0)), t).await?;
                    return Err(DriverError::ReferenceNotFound { wheel: self.cells[i].id, node });
                }
            }
            tokio::time::sleep(poll).await;
        }
        if let Some(i) = found.iter().position(|f| !f) {
            let node = speeds[i].0;
            let wheel = self.cells.iter().find(|c| c.steer.node == node).map_or(0, |c| c.id);
            return Err(DriverError::ReferenceNotFound { wheel, node });
        }
        self.phase = "moving the steering to its rest angles";
        // A profiled move (the drive's own speed limit SP) to the rest angle: β = 0 for a wheel
        // that steers, the fixed or blocked angle for one that does not (never a table step).
        let targets: Vec<(u8, i32, i32)> = self
            .cells
            .iter()
            .filter(|c| !c.steer.is_csp())
            .map(|c| {
                let k = c.steer.counts_per_rad;
                (c.steer.node, (c.rest * k).round() as i32, (self.cfg.reference_speed * 4.0 * k).round() as i32)
            })
            .collect();
        for &(node, target, speed) in &targets {
            self.bus.elmo(node, Request::set(elmo::SP, 0, int(speed)), t).await?;
            self.bus.elmo(node, Request::set(elmo::PA, 0, int(target)), t).await?;
            self.bus.elmo(node, Request::set(elmo::BG, 0, int(0)), t).await?;
        }
        let move_deadline = Instant::now() + Duration::from_secs(10);
        for &(node, target, _) in &targets {
            loop {
                let sr = self.bus.elmo(node, Request::query(elmo::SR, 0), t).await?.as_int();
                let px = self.bus.elmo(node, Request::query(elmo::PX, 0), t).await?.as_int();
                if sr & elmo::SR_MOVING == 0 && (px - target).abs() <= 50 {
                    break;
                }
                if Instant::now() > move_deadline {
                    return Err(DriverError::State(format!(
                        "steering node {node} did not reach its rest angle (at {px}, target {target})"
                    )));
                }
                tokio::time::sleep(poll).await;
            }
        }
        self.reference_csp().await
    }

    /// Arms a time-triggered begin of every axis at master time `start_us` (µs of this bus's
    /// master clock): the first rows hold the current positions.
    pub async fn arm_start(&mut self, start_us: u64) -> Result<(), DriverError> {
        self.phase = "arming the time-triggered begin";
        if !self.initialised {
            return Err(DriverError::State("start before init".into()));
        }
        let t = self.cfg.answer_timeout;
        let lead = Duration::from_micros(start_us.saturating_sub(self.bus.micros()));
        if self.cfg.lead_rows > MAX_LEAD_ROWS as u64 {
            return Err(DriverError::Config(format!(
                "lead_rows {} leaves no room in the 10-row table",
                self.cfg.lead_rows
            )));
        }
        if lead < 2 * self.cfg.cycle {
            return Err(DriverError::State(format!("start time is only {lead:?} ahead; needs at least two cycles")));
        }
        let nodes: Vec<u8> = self.pt_nodes().collect();
        let mut held = Vec::with_capacity(nodes.len());
        for node in nodes {
            let px = self.bus.elmo(node, Request::query(elmo::PX, 0), t).await?.as_int();
            held.push((node, px));
        }
        self.arm_csp().await?;
        let prefill = ROWS_AT_BEGIN as u16 + 1 + self.cfg.lead_rows as u16;
        for &(node, px) in &held {
            for row in 1..=prefill {
                self.bus.elmo(node, Request::set(elmo::QP, row, int(px)), t).await?;
            }
            self.bus.elmo(node, Request::set(elmo::PT, 0, int(1)), t).await?;
            self.bus.elmo(node, Request::set(elmo::BT, 0, int(start_us as u32 as i32)), t).await?;
        }
        for c in &mut self.cells {
            for a in [&mut c.steer, &mut c.wheel] {
                a.delay.clear();
                a.previous_position = None;
                if a.is_csp() {
                    continue;
                }
                let px = held.iter().find(|(n, _)| *n == a.node).map_or(0, |h| h.1);
                a.rows.arm(prefill as u64, px as f64);
                self.late_actuals = 0;
                a.following_count = 0;
                a.following_reported = false;
            }
        }
        self.start_us = Some(start_us);
        self.csp_began = None;
        Ok(())
    }

    /// When the CSP axes began the armed drive: the SYNC of its first cycle (`None` before, or
    /// without CSP axes; the Elmo axes begin at the armed time).
    pub fn csp_began_at(&self) -> Option<Instant> {
        self.csp_began
    }

    /// The master time (µs) before which absolute row `row` must be written: the drive reads it
    /// when it enters segment `row − 2`.
    fn deadline_us(&self, row: u64) -> Option<u64> {
        let start = self.start_us?;
        Some(start + row.saturating_sub(ROWS_AT_BEGIN) * self.cfg.cycle.as_micros() as u64)
    }

    /// One control cycle: [`WheelCellDriver::read_actuals`], then the next table row of every
    /// axis. `setpoints` (one per wheel cell, model order) become the row; `None` (the source
    /// missed this cycle) holds position. Before the armed start no rows are written.
    pub async fn cycle(&mut self, setpoints: Option<&[WheelCommand]>) -> Result<CycleReport, DriverError> {
        if let Some(s) = setpoints {
            if s.len() != self.cells.len() {
                return Err(DriverError::Config(format!("{} setpoints for {} wheel cells", s.len(), self.cells.len())));
            }
        }
        let mut report = self.read_actuals().await?;
        let started = self.start_us.is_some_and(|s| self.bus.micros_at(report.sync_at) >= s);
        if !started {
            return Ok(report);
        }
        report.wrote = true;
        report.held |= setpoints.is_none();
        if self.csp_began.is_none() && self.cells.iter().any(|c| c.steer.is_csp() || c.wheel.is_csp()) {
            self.csp_began = Some(report.sync_at);
        }
        let td = self.cfg.cycle.as_secs_f64();
        let guard = self.cfg.guard_row;
        let lead = self.cfg.lead_rows;
        let phase = self.cfg.sync_phase.as_secs_f64() / self.cfg.cycle.as_secs_f64().max(1e-9);
        self.batch.clear();
        // Whether this cycle sets the next row for the first time (not again, as a cycle repeated
        // before the drive moved on does): only then is a late write an underrun.
        // (Judged on the first axis still driven: a retired one's rows stand still.)
        let pilot = |cells: &[Cell]| cells.iter().flat_map(|c| [c.steer, c.wheel]).find(|a| !a.retired && !a.is_csp());
        let first_setting = pilot(&self.cells).is_some_and(|a| a.rows.first_setting(lead));
        let mut filled = 0u64;
        self.rpdos.clear();
        for (i, cell) in self.cells.iter_mut().enumerate() {
            let command = setpoints.map(|s| s[i]);
            for (axis, steering) in [(&mut cell.steer, true), (&mut cell.wheel, false)] {
                if axis.retired {
                    continue;
                }
                let row_command = match command {
                    Some(c) if steering => RowCommand::Position(c.drive_angle * axis.counts_per_rad),
                    Some(c) => RowCommand::Step(c.omega * td * axis.counts_per_rad),
                    None => RowCommand::Hold,
                };
                let row_command = axis.delay.push(row_command);
                let node = axis.node;
                if axis.is_csp() {
                    self.rpdos.push(csp::next_target(axis, row_command, phase));
                    continue;
                }
                let batch = &mut self.batch;
                let written = axis.rows.write(row_command, lead, guard, axis.position, |row, value| {
                    batch.push((node, Request::set(elmo::QP, row, int(value.round() as i32))));
                });
                report.held |= written.resynchronised;
                filled += written.filled;
            }
        }
        if filled > 0 {
            tracing::warn!("the setpoint writer ran late: {filled} skipped table rows filled");
        }
        // The CSP targets first: no answers to wait for, and the next SYNC takes them over.
        for i in 0..self.rpdos.len() {
            let f = self.rpdos[i];
            self.bus.send(f).await?;
        }
        let last_sent = self.bus.elmo_batch(&self.batch, self.cfg.answer_timeout).await?;
        // A row that reached the drive after it entered that segment was replayed.
        let done_us = self.bus.micros_at(last_sent);
        if let Some(a) = pilot(&self.cells).filter(|_| first_setting) {
            if let Some(deadline) = self.deadline_us(a.rows.next_row(self.cfg.lead_rows)) {
                if done_us > deadline {
                    report.underruns += 1;
                    report.rows_lost = report.rows_lost.max(1);
                    report.held = true;
                    self.bus.report(DriveFault::Underrun { node: a.node, missing_rows: 1 });
                }
            }
        }
        Ok(report)
    }

    /// SYNC and time stamp, then the actual values of every axis from its TPDO1, the drives'
    /// table read pointers, and the checks for underruns and following errors. Writes no rows:
    /// on its own it is what a stalled setpoint writer does.
    pub async fn read_actuals(&mut self) -> Result<CycleReport, DriverError> {
        let sync_at = self.bus.sync_with_time_stamp().await?;
        let deadline = sync_at + self.cfg.cycle / 2;
        let cells = &self.cells;
        let active = |c: &Cell| [c.steer, c.wheel].into_iter().filter(|a| !a.retired).map(|a| a.node);
        let expected = cells.iter().flat_map(active).count();
        let fresh = |b: &DriveBus<B>, n: u8| b.node(n).tpdo1.is_some_and(|(_, at)| at >= sync_at);
        let complete = self
            .bus
            .pump_until(deadline, |b| cells.iter().flat_map(active).filter(|&n| fresh(b, n)).count() == expected)
            .await?;
        if complete {
            self.late_actuals = 0;
        } else {
            // Once the table motion runs, a late answer must not stop the rows: the drives follow
            // the time-triggered schedule, so the rows they have read are known without it. The
            // late axes keep their last values this cycle; a drive silent for several cycles fails.
            let missing = self.cells.iter().flat_map(active).find(|&n| !fresh(&self.bus, n)).unwrap_or(0);
            self.late_actuals += 1;
            if self.start_us.is_none() || self.late_actuals >= LATE_ACTUALS_LIMIT {
                return Err(CanOpenError::Timeout {
                    node: missing,
                    what: "TPDO1 after SYNC".into(),
                    timeout: self.cfg.cycle / 2,
                }
                .into());
            }
            tracing::warn!(
                "node {missing}: no TPDO1 within {:?} of the SYNC; its last values stand",
                self.cfg.cycle / 2
            );
        }
        // Speeds over the true interval between the two SYNCs whose positions were latched (in
        // master time, to which the drives' clocks are locked), not over the nominal T_d: the
        // node's cycle wakes with jitter, and robots must agree on what a speed means.
        let td_nominal = self.cfg.cycle.as_secs_f64();
        let now_us = self.bus.micros_at(sync_at);
        let interval = |since_us: u64| {
            let dt = now_us.saturating_sub(since_us) as f64 * 1e-6;
            if (0.25 * td_nominal..=4.0 * td_nominal).contains(&dt) {
                dt
            } else {
                td_nominal
            }
        };
        let mut underruns = 0;
        let mut rows_lost = 0;
        // A CSP drive moves one cycle per SYNC: the SYNCs that did not come (the node was held)
        // are cycles of motion lost.
        let csp_missed = match (self.last_sync_us.replace(now_us), self.start_us) {
            (Some(last), Some(s)) if last >= s => {
                let cycles = now_us.saturating_sub(last) as f64 / (td_nominal * 1e6);
                if cycles > 1.5 {
                    cycles.round() as u64 - 1
                } else {
                    0
                }
            }
            _ => 0,
        };
        // The rows a drive has read by now, from the time since the armed begin (its clock is
        // locked to master time): the read pointer alone cannot tell laps of the table apart, and
        // a writer held for a lap or more would otherwise count whole laps too few.
        let cycle_us = self.cfg.cycle.as_micros().max(1) as u64;
        let rows_by_time = self.start_us.map(|s| ROWS_AT_BEGIN + now_us.saturating_sub(s) / cycle_us);
        for (cell, actual) in self.cells.iter_mut().zip(self.actual.iter_mut()) {
            for axis in [&mut cell.steer, &mut cell.wheel] {
                let Some((t, at)) = self.bus.node(axis.node).tpdo1 else { continue };
                if at < sync_at {
                    // Late: the rows it has read follow from the schedule.
                    axis.rows.observe_late(rows_by_time);
                    continue;
                }
                axis.previous_position = Some((axis.position, axis.position_at_us));
                axis.position = t.position.wrapping_sub(axis.origin);
                axis.position_at_us = now_us;
                // A drive that sent an emergency stopped its table: its rows are not an underrun.
                axis.retired |= self.bus.node(axis.node).faulted;
                if axis.retired {
                    continue;
                }
                if axis.is_csp() {
                    if csp_missed > 0 {
                        underruns += csp_missed;
                        rows_lost = rows_lost.max(csp_missed);
                        self.bus.report(DriveFault::Underrun { node: axis.node, missing_rows: csp_missed });
                    }
                } else if let Some(missed) = axis.rows.observe_head(t.head, rows_by_time) {
                    let missing_rows = missed.rows();
                    underruns += missing_rows;
                    rows_lost = rows_lost.max(missing_rows);
                    self.bus.report(DriveFault::Underrun { node: axis.node, missing_rows });
                }
                // Following error against the row the drive is interpolating from (CSP: the target
                // it has just reached).
                let expected = match axis.profile {
                    DriveProfile::Cia402Csp => self.start_us.map(|_| axis.targets[0]),
                    DriveProfile::ElmoPt => axis.rows.interpolating_from(),
                };
                if let Some(expected) = expected {
                    let error = (axis.position as f64 - expected).abs();
                    if error > axis.following_limit_counts {
                        axis.following_count += 1;
                        if axis.following_count >= self.cfg.following_cycles && !axis.following_reported {
                            axis.following_reported = true;
                            self.bus.report(DriveFault::FollowingError { node: axis.node, error_counts: error as i64 });
                        }
                    } else {
                        axis.following_count = 0;
                        axis.following_reported = false;
                    }
                }
            }
            let k_s = cell.steer.counts_per_rad;
            let k_w = cell.wheel.counts_per_rad;
            actual.drive_angle = cell.steer.position as f64 / k_s;
            actual.beta = actual.drive_angle - cell.offset;
            actual.wheel_angle = cell.wheel.position as f64 / k_w;
            // Only from a fresh position (a late one keeps the last speed).
            if cell.wheel.position_at_us == now_us {
                actual.omega = match cell.wheel.previous_position {
                    Some((p, at)) => cell.wheel.position.wrapping_sub(p) as f64 / k_w / interval(at),
                    None => 0.0,
                };
            }
        }
        Ok(CycleReport { sync_at, wrote: false, underruns, rows_lost, held: underruns > 0 })
    }

    /// Motor on (true) or off (false) for every axis (a CSP drive: operation enabled, or
    /// switched on).
    pub async fn enable(&mut self, on: bool) -> Result<(), DriverError> {
        self.enable_csp_all(on).await?;
        self.all(Request::set(elmo::MO, 0, int(on as i32))).await
    }

    /// What the driver is doing, or did last (init, reference or arm and their step).
    pub fn phase(&self) -> &'static str {
        self.phase
    }

    /// Stops every motion and switches the motors off.
    pub async fn stop(&mut self) -> Result<(), DriverError> {
        // CSP drives first: a quick stop by SDO, no waiting for the interpreter's answers.
        let csp = self.stop_csp().await;
        self.all(Request::set(elmo::ST, 0, int(0))).await?;
        self.all(Request::set(elmo::MO, 0, int(0))).await?;
        csp?;
        self.start_us = None;
        Ok(())
    }
}
