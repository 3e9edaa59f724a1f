//! The control cycle (SPEC §7, §8): a dedicated thread that owns the robot's drives and runs
//! every cycle on the master-time grid t_k = T0 + k·T_d. It runs under `SCHED_FIFO` where
//! permitted, with its own single-threaded tokio runtime that runs nothing else (simulated
//! drives tick on a thread of their own, see `robot::RobotDrive`). Nothing in it waits on the
//! network or on a lock that a network handler holds:
//!
//! - requests from the node's actor ([`CycleRequest`]) and inputs from the network ([`Inbound`]:
//!   ξ_m, teleop inputs, fused odometry) arrive on queues it drains without waiting;
//! - what it sends (ξ_m ahead, its robot's state) is encoded into fixed buffers and handed to a
//!   publisher thread ([`Outbox`]), dropped if that is busy;
//! - what the actor needs (counters, the state for the recorder and status) goes back as
//!   [`CycleEvent`]s on a bounded queue, dropped if the actor is behind.
//!
//! A slave executes the ξ_m it has for cycle k and holds (zero twist) when it has none — never
//! an old one; when ξ_m has been missing for more than `state_timeout_cycles` it stops its wheels
//! and says why. The master plans ξ_m `lookahead` cycles ahead with its [`Planner`].

use super::lease::{Holder, LeaseNote};
use super::outbox::{Encoded, Outbox, Publication, RobotStateView, Topic, XiWindowView};
use super::phases::Lanes;
use super::planner::Planner;
use crate::clock::MasterTime;
use crate::quiet::RateLimited;
use crate::realtime::{make_thread_realtime, Scheduling};
use crate::robot::{DriveSpec, RobotDrive};
use crate::stall::{Held, StallWatch};
use mprd_common::messages::{CycleCommand, Settings, TeleopCommand, COMMAND_RING, MAX_LOOKAHEAD};
use mprd_common::motion::CommandSpace;
use mprd_common::{Pose2, RobotModel, Twist, TwistShift};
use mprd_drive::driver::DriverError;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, oneshot};

/// Hold cycles after the last drive cycle before the drives are stopped.
const RUN_OUT: u64 = 6;
/// Consecutive failed cycles that end the drive.
const MAX_FAILURES: u32 = 5;
/// Network inputs queued for the cycle thread.
pub const INBOX: usize = 256;

/// What the actor asks of the cycle thread.
pub enum CycleRequest {
    /// New settings: the robot's pose in the formation, and the master's planner.
    Configure {
        /// The settings (validated).
        settings: Box<Settings>,
        /// This robot's pose in Σ_R,m.
        pose: Pose2,
        /// The master's plan (`None` on a slave, and for robots on their own paths).
        planner: Option<Box<Planner>>,
        /// The master's plans of robots on their own paths, one per robot.
        lanes: Option<Box<Lanes>>,
        /// Cycles of the drive ([`Settings::drive_cycles`], computed before: never in the cycle).
        drive_cycles: u64,
    },
    /// Parameterise the drives and lock their clocks; the answer is a summary. Any stop after
    /// stop count `epoch` ends it.
    Init {
        /// The stop count when it was asked for.
        epoch: u64,
        /// The summary, or why it failed or was stopped.
        done: oneshot::Sender<Result<String, String>>,
    },
    /// Reference the steering; any stop after stop count `epoch` halts it.
    Reference {
        /// The stop count when it was asked for.
        epoch: u64,
        /// Done, or why it failed or was stopped.
        done: oneshot::Sender<Result<(), String>>,
    },
    /// Arm the time-triggered begin at master time `at_us` and run the cycles from it, until the
    /// drive ends or any stop after stop count `epoch`.
    Align {
        /// Master µs of cycle 0.
        at_us: u64,
        /// The stop count when it was asked for.
        epoch: u64,
        /// Answered once armed (the cycles then run).
        armed: oneshot::Sender<Result<(), String>>,
    },
    /// The drive starts at cycle `k` (counted from align).
    Start {
        /// First drive cycle.
        k: u64,
    },
    /// The formation's B_m (master).
    CommandSpace(Box<CommandSpace>),
    /// A wheel fault changed B_m during the drive (master): go on inside the new one, or brake.
    Fault(FaultResponse),
    /// Stop every motion; answered when the drives are stopped.
    Stop(Option<oneshot::Sender<()>>),
}

/// The master's decision on a wheel fault, for its planner.
pub enum FaultResponse {
    /// The rest of the plan lies in the new B_m: every later ξ_m is checked against it.
    Continue(Box<CommandSpace>),
    /// It does not: brake to a standstill within the limits.
    Brake,
}

/// A slave's cycle that woke this late (µs) and finds no ξ_m waits for it at most
/// [`CATCH_UP_WAIT`].
const LATE_WAKE_US: u64 = 2_000;
/// How long a late cycle waits for its ξ_m that arrived while the process was held.
const CATCH_UP_WAIT: Duration = Duration::from_millis(2);

/// Inputs from the network, forwarded by the Zenoh callbacks.
#[derive(Debug, Clone, Copy)]
pub enum Inbound {
    /// ξ_m of a cycle (slave); `newest` for the newest command of its window (only that one can
    /// be late: the others repeat commands sent before).
    Xi {
        /// The command.
        command: CycleCommand,
        /// Whether it is the newest of its window.
        newest: bool,
    },
    /// An operator session's input (the operator named by its key) and when it arrived (master).
    Teleop(Holder, TeleopCommand, Instant),
    /// The newest odometry (master): of the formation (lane 0), or of robot `lane` (fleet
    /// order) on its own path; cycle and pose in Σ_I.
    Odometry {
        /// The formation (0), or the robot on its own path.
        lane: usize,
        /// The cycle (from align) it is the pose after.
        k: u64,
        /// The pose in Σ_I.
        pose: Pose2,
    },
}

/// Counters of the cycle loop, for the status and the report.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Counters {
    /// Cycles executed.
    pub cycles: u64,
    /// Commands that arrived after their cycle ran.
    pub late: u64,
    /// Cycles without a command (held).
    pub missing: u64,
    /// Underruns of the drives' position tables.
    pub underruns: u64,
    /// Cycles of motion lost.
    pub rows_behind: u64,
    /// Largest bus load over ten-cycle windows.
    pub bus_load_max: Option<f64>,
    /// Longest process stall (µs).
    pub stall_max_us: u64,
    /// Cycles with a stall longer than T_d.
    pub stalls: u64,
    /// The latest the loop woke after a cycle's instant (µs).
    pub cycle_late_max_us: u64,
    /// The largest lateness not explained by a process stall (µs).
    pub cycle_blocked_max_us: u64,
    /// The machine's hold of this process (µs, all CPUs) in the cycle its drives began and the
    /// next one (which hears of holds the watch threads report late).
    pub start_held_us: u64,
    /// Publications the publisher thread could not take in time.
    pub dropped_publications: u64,
    /// Cycles whose ξ_m the master reconfigured onto B_m.
    pub reconfigured: u64,
    /// The largest change (m/s, weighted metric) of a reconfigured ξ_m.
    pub reconfigured_max_distance: f64,
    /// The feedback law of the master's path tracking, chosen from B_m.
    pub tracking_law: Option<&'static str>,
    /// The master braked the formation to a standstill after a wheel fault.
    pub braked: bool,
}

/// What the cycle thread tells the actor. The state travels by value, inline: boxing it would
/// allocate in every cycle.
#[allow(clippy::large_enum_variant)]
pub enum CycleEvent {
    /// A cycle ran.
    Cycle {
        /// Its number (from align).
        k: u64,
        /// The command it executed (`None`: held).
        command: Option<CycleCommand>,
        /// The counters after it.
        counters: Counters,
        /// The robot's state of the cycle, encoded as on the wire.
        state: Encoded,
        /// True time (µs) at which the drives began the table motion, once known.
        began_true_us: Option<f64>,
        /// The master's first reconfigured command (cycle, requested, executed).
        first_reconfiguration: Option<(u64, [f64; 3], [f64; 3])>,
        /// How long the machine held this process during this cycle (its longest hold, µs): the
        /// robots' states may have been held up by the same stall.
        held_us: u64,
    },
    /// The drives reported faults (the whole list so far).
    DriveFaults(Vec<String>),
    /// A cycle failed (the drives did not answer in time, a CAN error); the loop goes on until
    /// several fail in a row.
    CycleFailed(String),
    /// The teleop lease changed (master).
    Lease(LeaseNote),
    /// The cycles ended; `reason` when the loop stopped on its own for a fault or a timeout.
    Ended {
        /// Why, if not the end of the drive or a stop.
        reason: Option<String>,
    },
}

/// The actor's handle on the cycle thread.
pub struct CycleHandle {
    /// Requests.
    pub requests: mpsc::Sender<CycleRequest>,
    /// Network inputs (for the callbacks).
    pub inbox: SyncSender<Inbound>,
    /// The stop count: every stop adds one, and nothing ever takes it back. An operation asked
    /// for at count e (init, reference, arm, the cycles) ends as soon as the count differs from
    /// e (read every cycle, and every millisecond while the drives are being set up).
    pub stops: Arc<AtomicU64>,
    /// How the thread is scheduled.
    pub scheduling: Scheduling,
}

/// What the cycle thread needs.
pub struct CycleConfig {
    /// Robot name.
    pub robot: String,
    /// Its model.
    pub model: RobotModel,
    /// Its drives.
    pub drive: DriveSpec,
    /// Where the drives' bus traffic is logged (`--can-log`).
    pub can_log: Option<mprd_drive::can_log::CanLogTap>,
    /// Master time.
    pub time: Arc<MasterTime>,
    /// Whether this is the master (plans and publishes ξ_m).
    pub master: bool,
    /// `SCHED_FIFO` priority (0: normal scheduling).
    pub rt_priority: i32,
    /// The process's stall watch.
    pub stall: Option<Arc<StallWatch>>,
    /// Where publications go.
    pub outbox: Outbox,
    /// Where events for the actor go.
    pub events: mpsc::Sender<CycleEvent>,
    /// Which robot's commands of a ξ window this slave executes: its place in a drive of robots
    /// on their own paths ([`mprd_common::messages::XiWindow::robots`]), or [`FORMATION`]. Set
    /// at every configure, read by the ξ callback.
    pub xi_lane: Arc<std::sync::atomic::AtomicUsize>,
}

/// [`CycleConfig::xi_lane`] of a formation's drive: the window's `commands` are ξ_m.
pub const FORMATION: usize = usize::MAX;

/// The commands of window `w` that a slave at `lane` ([`CycleConfig::xi_lane`]) executes: a
/// formation's slave ξ_m, a robot on its own path its own commands; nothing from a window of
/// the other kind, or one whose robots do not fit it (the slave then holds and says so).
pub fn own_commands(w: &mprd_common::messages::XiWindow, lane: usize) -> &[CycleCommand] {
    let n = w.commands.len();
    match lane {
        FORMATION if w.robots.is_empty() => &w.commands,
        FORMATION => &[],
        lane => w.robots.get(lane.saturating_mul(n)..lane.saturating_add(1).saturating_mul(n)).unwrap_or(&[]),
    }
}

/// Starts the cycle thread.
pub fn spawn(cfg: CycleConfig) -> std::io::Result<CycleHandle> {
    let (req_tx, req_rx) = mpsc::channel(16);
    let (in_tx, in_rx) = std::sync::mpsc::sync_channel(INBOX);
    let stops = Arc::new(AtomicU64::new(0));
    let (sched_tx, sched_rx) = std::sync::mpsc::channel();
    let flag = stops.clone();
    std::thread::Builder::new().name("mprd-cycle".into()).spawn(move || {
        let scheduling = make_thread_realtime(cfg.rt_priority);
        let _ = sched_tx.send(scheduling);
        let rt = match tokio::runtime::Builder::new_current_thread().enable_all().build() {
            Ok(rt) => rt,
            Err(e) => {
                tracing::error!("{}: cannot start the cycle thread's runtime: {e}", cfg.robot);
                return;
            }
        };
        let mut cycle = CycleThread::new(cfg, in_rx, flag);
        rt.block_on(cycle.serve(req_rx));
    })?;
    let scheduling = sched_rx.recv().unwrap_or_else(|_| Scheduling::Normal("the cycle thread did not start".into()));
    Ok(CycleHandle { requests: req_tx, inbox: in_tx, stops, scheduling })
}

struct CycleThread {
    cfg: CycleConfig,
    inbox: Receiver<Inbound>,
    stops: Arc<AtomicU64>,
    drive: Option<RobotDrive>,
    settings: Option<Box<Settings>>,
    /// Cycles of the configured drive.
    drive_cycles: u64,
    shift: TwistShift,
    planner: Option<Box<Planner>>,
    lanes: Option<Box<Lanes>>,
    /// ξ_m received for the cycles ahead (slave).
    ring: [Option<CycleCommand>; COMMAND_RING],
    /// The newest cycle executed.
    consumed: Option<u64>,
    start_k: Option<u64>,
    odometry: Option<(u64, Pose2)>,
    counters: Counters,
    faults_seen: usize,
    reported_first_reconfiguration: bool,
}

impl CycleThread {
    fn new(cfg: CycleConfig, inbox: Receiver<Inbound>, stops: Arc<AtomicU64>) -> Self {
        CycleThread {
            cfg,
            inbox,
            stops,
            drive: None,
            settings: None,
            drive_cycles: 0,
            shift: TwistShift::formation_to_robot(Pose2::IDENTITY),
            planner: None,
            lanes: None,
            ring: [None; COMMAND_RING],
            consumed: None,
            start_k: None,
            odometry: None,
            counters: Counters::default(),
            faults_seen: 0,
            reported_first_reconfiguration: false,
        }
    }

    /// Serves requests until the actor goes away.
    async fn serve(&mut self, mut requests: mpsc::Receiver<CycleRequest>) {
        while let Some(request) = requests.recv().await {
            match request {
                CycleRequest::Align { at_us, epoch, armed } => {
                    let stops = self.stops.clone();
                    let result = match self.drive.as_mut() {
                        Some(d) => {
                            until_stopped(&stops, epoch, d.arm(at_us), "align").await.map_err(|e| in_phase(e, d))
                        }
                        None => Err("drives not initialised".into()),
                    };
                    let ok = result.is_ok();
                    if !ok {
                        self.halt_drives().await;
                    }
                    let _ = armed.send(result);
                    if ok {
                        let reason = self.run(at_us, epoch, &mut requests).await;
                        if let Some(d) = self.drive.as_mut() {
                            let _ = d.stop().await;
                        }
                        let _ = self.cfg.events.try_send(CycleEvent::Ended { reason });
                    }
                }
                other => self.handle(other).await,
            }
        }
        if let Some(d) = self.drive.as_mut() {
            let _ = d.stop().await;
        }
    }

    /// A request outside the cycles (or one that needs no cycle to run).
    async fn handle(&mut self, request: CycleRequest) {
        match request {
            CycleRequest::Configure { settings, pose, planner, lanes, drive_cycles } => {
                self.drive_cycles = drive_cycles;
                self.shift = TwistShift::formation_to_robot(pose);
                let lane = settings.own_lane(&self.cfg.robot);
                self.cfg.xi_lane.store(lane.unwrap_or(FORMATION), Ordering::SeqCst);
                self.lanes = lanes;
                self.settings = Some(settings);
                self.planner = planner;
                self.ring = [None; COMMAND_RING];
                self.consumed = None;
                self.start_k = None;
                self.odometry = None;
                self.counters = Counters::default();
                self.reported_first_reconfiguration = false;
                // Stalls count from the settings of this drive on.
                if let Some(w) = &self.cfg.stall {
                    w.take();
                }
                while self.inbox.try_recv().is_ok() {}
            }
            CycleRequest::Init { epoch, done } => {
                let stops = self.stops.clone();
                let result = match self.init(&stops, epoch).await {
                    Err(e) => {
                        self.halt_drives().await;
                        Err(e)
                    }
                    ok => ok,
                };
                let _ = done.send(result);
            }
            CycleRequest::Reference { epoch, done } => {
                let stops = self.stops.clone();
                let result = match self.drive.as_mut() {
                    Some(d) => {
                        until_stopped(&stops, epoch, d.reference(), "reference").await.map_err(|e| in_phase(e, d))
                    }
                    None => Err("drives not initialised".into()),
                };
                if result.is_err() {
                    self.halt_drives().await;
                }
                let _ = done.send(result);
            }
            CycleRequest::Align { armed, .. } => {
                let _ = armed.send(Err("already running".into()));
            }
            CycleRequest::Start { k } => self.start_k = Some(k),
            CycleRequest::CommandSpace(space) => {
                if let Some(p) = self.planner.as_mut() {
                    p.set_command_space(*space);
                }
            }
            CycleRequest::Fault(response) => {
                let brake = matches!(response, FaultResponse::Brake);
                if let Some(p) = self.planner.as_mut() {
                    match response {
                        FaultResponse::Continue(space) => p.update_command_space(*space),
                        FaultResponse::Brake => p.brake(),
                    }
                }
                if let Some(l) = self.lanes.as_mut().filter(|_| brake) {
                    l.brake();
                }
            }
            CycleRequest::Stop(done) => {
                self.halt_drives().await;
                if let Some(done) = done {
                    let _ = done.send(());
                }
            }
        }
    }

    /// Halts every axis and switches the motors off (a failed or stopped operation, a stop).
    async fn halt_drives(&mut self) {
        if let Some(d) = self.drive.as_mut() {
            if let Err(e) = d.stop().await {
                tracing::warn!("{}: stopping the drives: {e}", self.cfg.robot);
            }
        }
    }

    async fn init(&mut self, stops: &AtomicU64, epoch: u64) -> Result<String, String> {
        let Some(settings) = &self.settings else { return Err("no settings".into()) };
        let cycle = Duration::from_micros(settings.cycle_us as u64);
        // A new drive object (simulated axes get a thread of their own).
        self.drive = None;
        let mut driver_config = crate::robot::driver_config(
            cycle,
            settings.lead_rows,
            Some(Duration::from_millis(settings.heartbeat_consumer_ms() as u64)),
        );
        // Every axis moves with the formation's lag, the faster ones held back to it.
        driver_config.lag_cycles = Some(settings.drive_lag_for(&self.cfg.model));
        let mut drive = RobotDrive::new(
            &self.cfg.model,
            &self.cfg.drive,
            driver_config,
            self.cfg.time.clone(),
            self.cfg.rt_priority,
            self.cfg.can_log.clone(),
        )
        .map_err(|e| e.to_string())?;
        let summary = until_stopped(stops, epoch, drive.init(), "init").await.map_err(|e| in_phase(e, &drive));
        // The drives stay reachable, to be halted, whether init finished or not.
        self.drive = Some(drive);
        summary
    }

    /// Drains the network inputs: ξ_m into the ring (counting late ones), teleop inputs and
    /// odometry into the planner's inputs.
    fn drain_inbox(&mut self) {
        while let Ok(input) = self.inbox.try_recv() {
            match input {
                Inbound::Xi { command: c, newest } => {
                    // A command that is not finite is not the master's: the cycle holds instead.
                    if !c.xi.iter().all(|v| v.is_finite()) {
                        continue;
                    }
                    if self.consumed.is_some_and(|done| c.k <= done) {
                        if !newest {
                            continue;
                        }
                        self.counters.late += 1;
                        let late_ms = self.cfg.time.master_now().map_or(f64::NAN, |now| (now - c.t_us as f64) / 1000.0);
                        tracing::warn!(
                            "{}: ξ_m of cycle {} arrived {late_ms:.1} ms after its execution time",
                            self.cfg.robot,
                            c.k
                        );
                    } else {
                        let slot = &mut self.ring[(c.k % COMMAND_RING as u64) as usize];
                        if slot.is_none_or(|old| old.k != c.k) {
                            *slot = Some(c);
                        }
                    }
                }
                Inbound::Teleop(from, c, at) => {
                    let note = self.planner.as_mut().and_then(|p| p.teleop_input(from, c, at));
                    if let Some(note) = note {
                        let _ = self.cfg.events.try_send(CycleEvent::Lease(note));
                    }
                }
                Inbound::Odometry { lane, k, pose } => {
                    if let Some(l) = self.lanes.as_mut() {
                        l.odometry(lane, k, pose);
                        continue;
                    }
                    let finite = [pose.x, pose.y, pose.theta].iter().all(|v| v.is_finite());
                    if finite && lane == 0 && self.odometry.is_none_or(|(old, _)| k > old) {
                        self.odometry = Some((k, pose));
                    }
                }
            }
        }
    }

    /// Requests that arrive while the cycles run.
    async fn drain_requests(&mut self, requests: &mut mpsc::Receiver<CycleRequest>) {
        while let Ok(request) = requests.try_recv() {
            self.handle(request).await;
        }
    }

    /// The master's ξ_m for cycle `k`.
    fn plan(&mut self, k: u64, align_at_us: u64) -> Option<CycleCommand> {
        let (start_k, odometry) = (self.start_k, self.odometry);
        if let Some(l) = self.lanes.as_mut() {
            return Some(l.own_command(k, align_at_us, start_k, Instant::now()));
        }
        let p = self.planner.as_mut()?;
        let c = p.command(k, align_at_us, start_k, odometry, Instant::now());
        if let Some(note) = p.take_lease_note() {
            let _ = self.cfg.events.try_send(CycleEvent::Lease(note));
        }
        Some(c)
    }

    /// The command of cycle `j`: the master plans it (once; a planned cycle's command is
    /// fixed), a slave finds it in its ring if it has arrived.
    fn command_of(&mut self, j: u64, align_at_us: u64) -> Option<CycleCommand> {
        if self.cfg.master {
            self.plan(j, align_at_us)
        } else {
            self.ring[(j % COMMAND_RING as u64) as usize].filter(|c| c.k == j)
        }
    }

    /// Runs the cycles from align at master time `at_us` until the drive ends, a stop, or a
    /// fault; returns why it stopped on its own, if it did.
    async fn run(&mut self, at_us: u64, epoch: u64, requests: &mut mpsc::Receiver<CycleRequest>) -> Option<String> {
        let settings = self.settings.clone()?;
        let lookahead = settings.lookahead as u64;
        let cycle = Duration::from_micros(settings.cycle_us as u64);
        let timeout = settings.state_timeout_cycles.max(1) as u64;
        let robot = self.cfg.robot.clone();
        let mut ended_at: Option<u64> = None;
        let mut failures = 0u32;
        let mut missing_run = 0u64;
        let mut lateness = crate::stall::LatenessJudge::default();
        // The cycle in which the drives began the time-triggered motion, once they have.
        let mut began_cycle: Option<u64> = None;
        let ends_refused = RateLimited::default();
        let mut k = 0u64;
        loop {
            self.drain_requests(requests).await;
            if self.stops.load(Ordering::SeqCst) != epoch {
                return None;
            }
            self.drain_inbox();
            // The master plans cycle k + lookahead and publishes the window of every cycle from k
            // (at the start: from 0) to it: each command goes out `lookahead` times.
            if self.cfg.master {
                let mut window = [CycleCommand::default(); MAX_LOOKAHEAD as usize + 1];
                let mut n = 0;
                for j in k..=k + lookahead {
                    if let Some(c) = self.plan(j, at_us) {
                        window[n] = c;
                        n += 1;
                    }
                }
                let start_k = self.start_k;
                let robots = match self.lanes.as_mut() {
                    Some(l) => l.window(k, k + lookahead, at_us, start_k, Instant::now()),
                    None => &[],
                };
                publish_window(&self.cfg, &window[..n], robots);
            }
            let at = self.drive.as_mut().and_then(|d| d.cycle_instant(k))?;
            sleep_until_precisely(at).await;
            let woke_late_us = tokio::time::Instant::now().saturating_duration_since(at).as_micros() as u64;
            self.drain_inbox();
            let mut command = self.command_of(k, at_us);
            if command.is_none() && !self.cfg.master && woke_late_us >= LATE_WAKE_US {
                // Woken late: the machine held this process, and its receiving threads (not
                // real-time) have not yet handed over what arrived meanwhile. Give them the CPU
                // for a bounded moment before the cycle counts its command as missing.
                let until = std::time::Instant::now() + CATCH_UP_WAIT;
                while command.is_none() && std::time::Instant::now() < until {
                    std::thread::sleep(Duration::from_micros(200));
                    self.drain_inbox();
                    command = self.command_of(k, at_us);
                }
            }
            self.consumed = Some(k);
            match command {
                None => {
                    self.counters.missing += 1;
                    missing_run += 1;
                }
                Some(c) => {
                    missing_run = 0;
                    if c.last && ended_at.is_none() {
                        if settings.may_end_at(self.start_k, &c, self.drive_cycles) {
                            ended_at = Some(k);
                        } else {
                            ends_refused.warn(|| {
                                format!("{robot}: cycle {k}: an end of the drive before its planned end: ignored")
                            });
                        }
                    }
                }
            }
            let roll = command.is_some_and(|c| c.roll);
            // The next cycle's ξ_m if it is here already (the slaves get `lookahead` cycles
            // ahead; the master has planned them with the window, and plans none early): the
            // steering rows lead towards it.
            let next = if !self.cfg.master || lookahead >= 1 { self.command_of(k + 1, at_us) } else { None };
            let own_twist = |c: CycleCommand| self.shift.apply(Twist::new(c.xi[0], c.xi[1], c.xi[2]));
            let (xi_i, next_xi_i) = (command.map(own_twist), next.map(own_twist));
            let drive = self.drive.as_mut()?;
            let drive_s = self.start_k.filter(|&s| k >= s).map(|s| (k - s) as f64 * cycle.as_secs_f64());
            drive.inject_due(drive_s);
            let step = drive.step(xi_i, next_xi_i, roll).await;
            // Bus load over windows of ten cycles (a single cycle's frames may straddle the
            // cycle boundary).
            // The first window (k = 0..9) also holds what init and arm sent: read, not counted.
            if k % 10 == 9 {
                if let Some(load) = drive.bus_load(cycle * 10).filter(|_| k >= 10) {
                    self.counters.bus_load_max = Some(self.counters.bus_load_max.map_or(load, |m| m.max(load)));
                }
            }
            let began_true_us = drive.began_at().map(|b| self.cfg.time.clock().true_at(b));
            if drive.faults().len() != self.faults_seen {
                self.faults_seen = drive.faults().len();
                let _ = self.cfg.events.try_send(CycleEvent::DriveFaults(drive.faults().to_vec()));
            }
            let step = match step {
                Ok(s) => {
                    failures = 0;
                    s
                }
                // The drives stopped on their own: nothing this node writes moves them now.
                Err(e @ DriverError::HeartbeatMissed { .. }) => {
                    tracing::error!("{robot}: cycle {k}: {e}");
                    return Some(format!("cycle {k}: {e}"));
                }
                Err(e) => {
                    tracing::error!("{robot}: cycle {k}: {e}");
                    let _ = self.cfg.events.try_send(CycleEvent::CycleFailed(format!("cycle {k}: {e}")));
                    failures += 1;
                    if failures >= MAX_FAILURES {
                        return Some(format!("{MAX_FAILURES} cycles in a row failed; the last, cycle {k}: {e}"));
                    }
                    k += 1;
                    continue;
                }
            };
            let c = &mut self.counters;
            c.cycles += 1;
            c.underruns += step.underruns;
            c.rows_behind += step.rows_lost;
            c.cycle_late_max_us = c.cycle_late_max_us.max(woke_late_us);
            let held = self.cfg.stall.as_ref().map_or_else(Held::default, |w| w.take());
            let held_us = held.longest_us;
            c.stall_max_us = c.stall_max_us.max(held_us);
            // What the machine held of any CPU during this cycle and the previous one may have
            // delayed this wake (one CPU after the other; the previous cycle's step waited on
            // drives that ran on a held CPU): all of it explains lateness, and so does what the
            // watch threads report only in the next cycle (`LatenessJudge`).
            let held_now_us = held.total_us.max(held_us);
            if let Some(blocked) = lateness.cycle(woke_late_us, held_now_us) {
                c.cycle_blocked_max_us = c.cycle_blocked_max_us.max(blocked);
            }
            match began_cycle {
                None if began_true_us.is_some() => {
                    began_cycle = Some(k);
                    c.start_held_us = held_now_us;
                }
                Some(b) if k == b + 1 => c.start_held_us = c.start_held_us.max(held_now_us),
                _ => {}
            }
            if held_us > cycle.as_micros() as u64 {
                c.stalls += 1;
                tracing::warn!(
                    "{robot}: cycle {k}: this process was not run for {:.1} ms (operating system)",
                    held_us as f64 / 1000.0
                );
            }
            c.dropped_publications = self.cfg.outbox.dropped();
            let lanes = self.lanes.as_deref();
            c.reconfigured =
                lanes.map_or_else(|| self.planner.as_ref().map_or(0, |p| p.reconfigured()), Lanes::reconfigured);
            c.reconfigured_max_distance = lanes.map_or_else(
                || self.planner.as_ref().map_or(0.0, |p| p.reconfigured_max_distance()),
                Lanes::reconfigured_max_distance,
            );
            c.tracking_law = self.planner.as_deref().or(lanes.and_then(Lanes::own)).and_then(|p| p.tracking_law());
            c.braked = match lanes {
                Some(l) => l.braked_by(k, self.start_k),
                None => self.planner.as_ref().is_some_and(|p| p.braked_by(k)),
            };
            let first = lanes.map_or_else(
                || self.planner.as_ref().and_then(|p| p.first_reconfiguration()),
                |l| l.first_reconfiguration(),
            );
            let first_reconfiguration = match first {
                Some(f) if !self.reported_first_reconfiguration => {
                    self.reported_first_reconfiguration = true;
                    Some(f)
                }
                _ => None,
            };
            let drive = self.drive.as_ref()?;
            let view = RobotStateView {
                robot: &robot,
                k,
                t_us: command.map_or(0, |c| c.t_us),
                xi: xi_i.map_or([0.0; 3], |t| [t.vx, t.vy, t.omega]),
                held: command.is_none(),
                wheels: drive.samples(),
                odometry_twist: [step.odometry.vx, step.odometry.vy, step.odometry.omega],
                rows_behind: self.counters.rows_behind,
            };
            if let Ok(state) = Encoded::encode(&view) {
                self.cfg.outbox.send(Publication { topic: Topic::State, payload: state.clone() });
                let event = CycleEvent::Cycle {
                    k,
                    command,
                    counters: self.counters,
                    state,
                    began_true_us,
                    first_reconfiguration,
                    held_us,
                };
                if let Err(mpsc::error::TrySendError::Full(_)) = self.cfg.events.try_send(event) {
                    tracing::debug!("{robot}: cycle {k}: the actor is behind; its cycle report dropped");
                }
            }
            if !self.cfg.master && missing_run > timeout {
                return Some(format!(
                    "no ξ_m for {missing_run} cycles (up to cycle {k}; at most {timeout} allowed): wheels stopped"
                ));
            }
            if ended_at.is_some_and(|e| k >= e + RUN_OUT) {
                return None;
            }
            k += 1;
        }
    }
}

/// Publishes the master's window: ξ_m (or its own robot's commands) and, for robots on their
/// own paths, every robot's.
fn publish_window(cfg: &CycleConfig, commands: &[CycleCommand], robots: &[CycleCommand]) {
    match Encoded::encode(&XiWindowView { commands, robots }) {
        Ok(payload) => cfg.outbox.send(Publication { topic: Topic::Xi, payload }),
        Err(e) => tracing::error!("{}: cannot encode the ξ_m window: {e}", cfg.robot),
    }
}

/// How far ahead of a cycle's instant the tokio timer (1 ms resolution) hands over to a precise
/// sleep of the thread.
const PRECISE_SLEEP: Duration = Duration::from_micros(1500);

/// Sleeps until `at`: on the runtime's timer until shortly before, then the thread sleeps the
/// rest precisely (the cycle thread's runtime runs nothing else: the simulated drives have a
/// thread of their own). The timer alone wakes up to a millisecond late.
async fn sleep_until_precisely(at: tokio::time::Instant) {
    if let Some(coarse) = at.checked_sub(PRECISE_SLEEP) {
        if coarse > tokio::time::Instant::now() {
            tokio::time::sleep_until(coarse).await;
        }
    }
    let left = at.saturating_duration_since(tokio::time::Instant::now());
    if !left.is_zero() {
        std::thread::sleep(left);
    }
}

/// Runs a drive operation (`what`: init, reference, align) until it ends or the stop count
/// leaves `epoch`, whichever comes first; a stop drops the operation where it stands (the
/// caller then halts the axes) and says what it was doing.
async fn until_stopped<T>(
    stops: &AtomicU64,
    epoch: u64,
    operation: impl std::future::Future<Output = Result<T, mprd_drive::driver::DriverError>>,
    what: &str,
) -> Result<T, String> {
    let stopped = async {
        while stops.load(Ordering::SeqCst) == epoch {
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
    };
    tokio::select! {
        biased;
        () = stopped => Err(format!("{what} stopped by a stop")),
        r = operation => r.map_err(|e| e.to_string()),
    }
}

/// An operation's error with the step the drives were in.
fn in_phase(e: String, drive: &RobotDrive) -> String {
    format!("{e} (the drives were {}; every axis halted)", drive.phase())
}

/// Sends an input to the cycle thread without waiting; false when its queue is full.
pub fn forward(inbox: &SyncSender<Inbound>, input: Inbound) -> bool {
    !matches!(inbox.try_send(input), Err(TrySendError::Full(_) | TrySendError::Disconnected(_)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use mprd_common::messages::XiWindow;

    #[test]
    fn a_slave_executes_only_its_own_commands_of_a_window() {
        let at = |k: u64, x: f64| CycleCommand { k, xi: [x, 0.0, 0.0], ..CycleCommand::default() };
        let formation = XiWindow { commands: vec![at(4, 0.1), at(5, 0.1)], robots: Vec::new() };
        assert_eq!(own_commands(&formation, FORMATION), &formation.commands[..]);
        assert!(own_commands(&formation, 0).is_empty(), "a robot on its own path takes no ξ_m");
        // Three robots, two cycles each: robot 1 gets its own two.
        let robots = (0..3).flat_map(|r| [at(4, r as f64), at(5, r as f64)]).collect();
        let own = XiWindow { commands: vec![at(4, 0.0), at(5, 0.0)], robots };
        assert_eq!(own_commands(&own, 1), &[at(4, 1.0), at(5, 1.0)]);
        assert!(own_commands(&own, FORMATION).is_empty(), "a formation's slave takes no robot's commands");
        assert!(own_commands(&own, 3).is_empty(), "a robot the window has no commands for holds");
        let short = XiWindow { commands: vec![at(4, 0.0), at(5, 0.0)], robots: vec![at(4, 0.0)] };
        assert!(own_commands(&short, 0).is_empty());
    }
}
