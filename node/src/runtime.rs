//! The node runtime of mprd-master and mprd-slave (SPEC §2, §7, §9): the command state machine,
//! time-triggered align and start, the control cycle, telemetry, recording and liveliness.
//!
//! - Commands arrive on a queryable (host → master on `mprd/<fleet>/master/command`, master →
//!   slaves on `mprd/<fleet>/node/<robot>/command`), are checked against the state machine
//!   idle → configured → initialised → referenced → aligned → driving → stopped, and answered
//!   with a [`Reply`]; the master forwards each to every slave and answers with all results.
//! - After *align* every node runs its control cycle on the master-time grid t_k = T0 + k·T_d.
//!   The master publishes ξ_m of cycle k + lookahead before it executes cycle k itself; a slave
//!   executes the ξ_m it has for k, and holds (zero twist) when it has none — never an old one.
//! - Every robot publishes its wheel states and odometry each cycle; the master records them
//!   with ξ_m and the fused odometry pose of the formation.

use crate::clock::{follow_master, serve_time, true_now_us, MasterTime, NodeClock};
use crate::impair::{Channel, Impairment};
use crate::keys;
use crate::robot::{DriveSpec, RobotDrive};
use crate::stall::StallWatch;
use crate::wire;
use mprd_common::align::{AlignLimits, AlignPlan};
use mprd_common::clock::ClockEstimator;
use mprd_common::fleet::Fleet;
use mprd_common::formation::Formation;
use mprd_common::forward::{forward, WheelMeasurement};
use mprd_common::messages::{
    Command, CycleCommand, CycleRecord, DriveData, NodeState, Reply, RobotState, Role, Settings, SpacesMessage, Status,
    TeleopCommand, TeleopSettings,
};
use mprd_common::model::Wheel;
use mprd_common::motion::{CommandSpace, MotionSpaces};
use mprd_common::subspace::{Subspace, DEFAULT_TOLERANCE};
use mprd_common::tracking::Tracker;
use mprd_common::{Pose2, RobotModel, Twist, TwistShift};
use nalgebra::Vector3;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex as StdMutex};
use std::time::Duration;
use tokio::sync::Mutex;

/// How long the master waits for a slave's answer to a command.
pub const SLAVE_TIMEOUT: Duration = Duration::from_secs(15);
/// Commands kept for the cycles ahead (a ring indexed by k).
const RING: usize = 64;
/// Hold cycles after the last drive cycle before the drives are stopped.
const RUN_OUT: u64 = 6;
/// Cycles between a command and its effect in the fused odometry: the drives reach a row three
/// cycles after it is written, plus the three lead rows the nodes keep.
const DRIVE_LAG: usize = 6;

/// The master's plan of a drive: the align sequence, and the planned poses with the tracking
/// law (none for a trajectory of segments or a teleoperated drive).
struct Plan {
    align: AlignPlan,
    tracker: Option<Tracker>,
    /// Where the formation stands before align (Σ_I): odometry starts here.
    initial: Pose2,
    /// The drive's settings, kept here so that the per-cycle planning neither copies them nor
    /// rebuilds the path.
    settings: Settings,
    /// Cycles of the drive.
    drive_cycles: u64,
}

/// Align limits for a fleet of these robots: the slowest steering decides how long pre-steering
/// takes (a quarter turn with flips, plus the acceleration ramps and a margin); the turn rate
/// keeps every wheel below half its speed limit.
fn align_limits<'a>(models: impl Iterator<Item = (&'a RobotModel, Pose2)>) -> AlignLimits {
    let mut limits = AlignLimits::default();
    let mut steer_time: f64 = 0.3;
    for (m, pose) in models {
        let l = m.limits;
        let t = std::f64::consts::FRAC_PI_2 / l.steer_rate.max(1e-3) + 2.0 * l.steer_rate / l.steer_accel.max(1e-3);
        steer_time = steer_time.max(t + 0.3);
        for w in &m.wheels {
            let (s, c) = pose.theta.sin_cos();
            let reach = (pose.x + c * w.x - s * w.y).hypot(pose.y + s * w.x + c * w.y);
            if reach > 1e-6 {
                limits.turn_rate = limits.turn_rate.min(0.5 * l.wheel_speed * w.radius / reach);
            }
        }
    }
    limits.steer_time = steer_time;
    limits
}

/// What a node needs to run.
pub struct NodeConfig {
    /// Fleet name (key prefix).
    pub fleet: String,
    /// This robot's name.
    pub robot: String,
    /// Role.
    pub role: Role,
    /// This robot's model.
    pub model: RobotModel,
    /// Its drives.
    pub drive: DriveSpec,
    /// Its clock.
    pub clock: NodeClock,
    /// The fleet (master only): the robots and their poses; the first is the master's own.
    pub fleet_def: Option<Fleet>,
    /// Simulated network impairment of the messages this node receives (off in deployment).
    pub impairment: Impairment,
}

/// Errors that end a node.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    /// Zenoh refused a declaration.
    #[error("Zenoh: {0}")]
    Zenoh(String),
    /// The configuration is unusable.
    #[error("{0}")]
    Config(String),
}

fn zerr(e: zenoh::Error) -> NodeError {
    NodeError::Zenoh(e.to_string())
}

#[derive(Default)]
struct Counters {
    cycles: u64,
    late: u64,
    missing: u64,
    underruns: u64,
    bus_load_max: Option<f64>,
    stall_max_us: u64,
    stalls: u64,
    cycle_late_max_us: u64,
    rows_behind: u64,
}

struct Inner {
    state: NodeState,
    settings: Option<Settings>,
    pose: Pose2,
    align_at_us: Option<u64>,
    start_k: Option<u64>,
    counters: Counters,
    began_true_us: Option<f64>,
    last: Vec<mprd_common::messages::WheelSample>,
    /// Faults of the cycle loop itself (failed cycles); the drives' own come from the drive.
    faults: Vec<String>,
    /// The drives' faults, as last copied from the drive.
    drive_faults: Vec<String>,
}

struct Recorder {
    data: DriveData,
    pending: BTreeMap<u64, (CycleCommand, BTreeMap<String, RobotState>)>,
    pose: Pose2,
}

/// The node.
struct Node {
    cfg: NodeConfig,
    session: zenoh::Session,
    time: Arc<MasterTime>,
    inner: StdMutex<Inner>,
    drive: Mutex<Option<RobotDrive>>,
    ring: StdMutex<[Option<CycleCommand>; RING]>,
    consumed: StdMutex<Option<u64>>,
    stop: AtomicBool,
    running: Mutex<Option<tokio::task::JoinHandle<()>>>,
    recorder: StdMutex<Recorder>,
    plan: StdMutex<Option<Plan>>,
    issued: StdMutex<BTreeMap<u64, CycleCommand>>,
    /// The newest operator input of a teleoperated drive and when it arrived.
    teleop: StdMutex<Option<(TeleopCommand, tokio::time::Instant)>>,
    /// The formation's command space B_m (master, from init): every ξ_m is checked against it
    /// and reconfigured when infeasible (SPEC §2, §5).
    command_space: StdMutex<Option<CommandSpace>>,
    /// Cycles whose ξ_m had to be reconfigured.
    reconfigured: std::sync::atomic::AtomicU64,
    /// The watch on this process's scheduling (`None` if its thread could not be started).
    stall: Option<Arc<StallWatch>>,
    /// Why the master must stop the formation (handled by one task; see [`Halt`]).
    halt: std::sync::OnceLock<tokio::sync::mpsc::UnboundedSender<Halt>>,
    /// Whether this drive's formation has been stopped for a robot that fell behind.
    halted_behind: AtomicBool,
}

/// Why the master stops a moving formation.
enum Halt {
    /// The robot's node left (its liveliness token went away).
    Left(String),
    /// The robot lost this many cycles of motion (more than `Settings::max_rows_behind`).
    Behind(String, u64),
}

fn lock<T>(m: &StdMutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

fn arr(t: Twist) -> [f64; 3] {
    [t.vx, t.vy, t.omega]
}

impl Node {
    fn reply(&self, ok: bool, message: impl Into<String>) -> Reply {
        Reply {
            robot: self.cfg.robot.clone(),
            ok,
            state: lock(&self.inner).state,
            message: message.into(),
            spaces: None,
            robots: Vec::new(),
        }
    }

    fn status(&self) -> Status {
        let local = self.time.clock().local_now();
        let true_us = true_now_us();
        let est = self.time.estimate(local);
        let i = lock(&self.inner);
        Status {
            local_us: local,
            true_us,
            robot: self.cfg.robot.clone(),
            role: self.cfg.role,
            state: i.state,
            clock_offset_us: est.map_or(f64::NAN, |e| e.offset_us),
            clock_uncertainty_us: est.map_or(f64::INFINITY, |e| e.uncertainty_us),
            cycles: i.counters.cycles,
            late: i.counters.late,
            missing: i.counters.missing,
            pt_underruns: i.counters.underruns,
            rows_behind: i.counters.rows_behind,
            reconfigured: self.reconfigured.load(Ordering::SeqCst),
            bus_load_max: i.counters.bus_load_max,
            stall_max_us: i.counters.stall_max_us,
            stalls: i.counters.stalls,
            cycle_late_max_us: i.counters.cycle_late_max_us,
            began_true_us: i.began_true_us,
            wheels: i.last.clone(),
            faults: i.drive_faults.iter().chain(&i.faults).cloned().collect(),
        }
    }

    fn check_state(&self, allowed: &[NodeState], command: &str) -> Result<(), Box<Reply>> {
        let state = lock(&self.inner).state;
        if allowed.contains(&state) {
            Ok(())
        } else {
            let names: Vec<&str> = allowed.iter().map(|s| s.name()).collect();
            Err(Box::new(self.reply(
                false,
                format!("refused {command}: the node is {}, {command} needs {}", state.name(), names.join(" or ")),
            )))
        }
    }

    /// Carries out `command` on this node only.
    async fn local(self: &Arc<Self>, command: &Command) -> Reply {
        match command {
            Command::Status => {
                let s = self.status();
                self.reply(true, serde_json::to_string(&s).unwrap_or_default())
            }
            Command::Settings { settings, pose } => {
                if let Err(r) =
                    self.check_state(&[NodeState::Idle, NodeState::Configured, NodeState::Stopped], "settings")
                {
                    return *r;
                }
                let us = settings.cycle_us;
                if us == 0 || us % 400 != 0 || us > 102_400 {
                    return self.reply(
                        false,
                        format!(
                            "refused settings: cycle time {us} µs must be a multiple of 400 µs, at most 102 400 µs"
                        ),
                    );
                }
                if (settings.trajectory.is_empty() && settings.plan.is_none() && settings.teleop.is_none())
                    || settings.lookahead == 0
                {
                    return self.reply(false, "refused settings: no trajectory, path or teleop, or zero lookahead");
                }
                if let Some(t) = &settings.teleop {
                    if let Err(why) = check_teleop(t) {
                        return self.reply(false, format!("refused settings: teleop: {why}"));
                    }
                }
                let dt = us as f64 * 1e-6;
                let limits = match &self.cfg.fleet_def {
                    Some(f) => align_limits(f.robots.iter().map(|r| (&r.model, r.pose))),
                    None => align_limits(std::iter::once((&self.cfg.model, Pose2::IDENTITY))),
                };
                let (align, tracker, initial) = match (&settings.plan, &settings.teleop) {
                    (Some(p), None) => match p.path() {
                        Ok(path) => {
                            let poses = path.sample(dt, p.mode);
                            let tracker = Tracker::new(poses, dt, DRIVE_LAG, p.tracking);
                            let start = tracker.planned(0);
                            let heading = p.initial_heading.unwrap_or(start.theta);
                            if !heading.is_finite() {
                                return self.reply(false, "refused settings: non-finite initial heading");
                            }
                            // Pre-steer for the first motion of the path.
                            let ahead = tracker.cycles().clamp(1, 50);
                            let first = start.twist_to(tracker.planned(ahead), dt * ahead as f64);
                            (
                                AlignPlan::new(heading, start.theta, first, dt, limits),
                                Some(tracker),
                                Pose2::new(start.x, start.y, heading),
                            )
                        }
                        Err(e) => return self.reply(false, format!("refused settings: path: {e}")),
                    },
                    (None, Some(_)) => {
                        (AlignPlan::new(0.0, 0.0, Twist::new(1.0, 0.0, 0.0), dt, limits), None, Pose2::IDENTITY)
                    }
                    (None, None) => {
                        let [x, y, w] = settings.xi(0).unwrap_or([0.0; 3]);
                        (AlignPlan::new(0.0, 0.0, Twist::new(x, y, w), dt, limits), None, Pose2::IDENTITY)
                    }
                    (Some(_), Some(_)) => {
                        return self.reply(false, "refused settings: give a path or teleop, not both")
                    }
                };
                if !pose.iter().all(|v| v.is_finite())
                    || !settings.trajectory.iter().all(|s| s.xi.iter().all(|v| v.is_finite()))
                {
                    return self.reply(false, "refused settings: non-finite pose or twist");
                }
                let plan =
                    Plan { align, tracker, initial, drive_cycles: settings.drive_cycles(), settings: settings.clone() };
                let mut i = lock(&self.inner);
                i.settings = Some(settings.clone());
                i.pose = Pose2::new(pose[0], pose[1], pose[2]);
                i.state = NodeState::Configured;
                i.align_at_us = None;
                i.start_k = None;
                i.counters = Counters::default();
                drop(i);
                // Stalls count from the settings of this drive on.
                if let Some(w) = &self.stall {
                    w.take_longest();
                }
                self.halted_behind.store(false, Ordering::SeqCst);
                // Commands of an earlier drive must not be taken for this one's.
                *lock(&self.consumed) = None;
                *lock(&self.ring) = [None; RING];
                if self.cfg.role == Role::Master {
                    let mut r = lock(&self.recorder);
                    r.data.cycles.clear();
                    r.data.events.clear();
                    r.data.cycle_us = us;
                    r.pending.clear();
                    // Odometry starts where the formation stands.
                    r.pose = plan.initial;
                }
                lock(&self.issued).clear();
                *lock(&self.teleop) = None;
                let turn = if plan.align.turns() { ", align turns the formation" } else { "" };
                let cycles = match settings.teleop {
                    Some(_) => "teleoperated".to_string(),
                    None => format!("{} drive cycles", settings.drive_cycles()),
                };
                *lock(&self.plan) = Some(plan);
                self.reply(true, format!("T_d = {:.1} ms, {cycles}{turn}", us as f64 / 1000.0))
            }
            Command::Init => {
                if let Err(r) =
                    self.check_state(&[NodeState::Configured, NodeState::Initialised, NodeState::Stopped], "init")
                {
                    return *r;
                }
                let Some(settings) = lock(&self.inner).settings.clone() else {
                    return self.reply(false, "refused init: no settings");
                };
                // The clock estimate must be usable before the drives lock to it.
                if self.time.master_now().is_none() {
                    return self.reply(false, "refused init: no estimate of the master clock yet");
                }
                let cycle = Duration::from_micros(settings.cycle_us as u64);
                let mut drive = match RobotDrive::new(&self.cfg.model, &self.cfg.drive, cycle, self.time.clone()) {
                    Ok(d) => d,
                    Err(e) => return self.reply(false, format!("init failed: {e}")),
                };
                let summary = match drive.init().await {
                    Ok(s) => s,
                    Err(e) => return self.reply(false, format!("init failed: {e}")),
                };
                *self.drive.lock().await = Some(drive);
                let spaces = MotionSpaces::of(&self.cfg.model, DEFAULT_TOLERANCE);
                lock(&self.inner).state = NodeState::Initialised;
                let mut r = self.reply(true, summary);
                r.spaces = Some(SpacesMessage { z: spaces.z.basis_arrays(), s_bar: spaces.s_bar.basis_arrays() });
                r
            }
            Command::Reference => {
                if let Err(r) = self.check_state(&[NodeState::Initialised, NodeState::Referenced], "reference") {
                    return *r;
                }
                let mut guard = self.drive.lock().await;
                let Some(drive) = guard.as_mut() else {
                    return self.reply(false, "refused reference: drives not initialised");
                };
                match drive.reference().await {
                    Ok(()) => {
                        lock(&self.inner).state = NodeState::Referenced;
                        self.reply(true, "steering referenced at β = 0")
                    }
                    Err(e) => self.reply(false, format!("reference failed: {e}")),
                }
            }
            Command::Align { at_us } => {
                if let Err(r) = self.check_state(&[NodeState::Referenced], "align") {
                    return *r;
                }
                let Some(settings) = lock(&self.inner).settings.clone() else {
                    return self.reply(false, "no settings");
                };
                if let Err(why) = self.deadline_ok(*at_us, &settings) {
                    return self.reply(false, format!("refused align: {why}"));
                }
                {
                    let mut guard = self.drive.lock().await;
                    let Some(drive) = guard.as_mut() else {
                        return self.reply(false, "refused align: drives not initialised");
                    };
                    if let Err(e) = drive.arm(*at_us).await {
                        return self.reply(false, format!("align failed: {e}"));
                    }
                }
                {
                    let mut i = lock(&self.inner);
                    i.align_at_us = Some(*at_us);
                    i.start_k = None;
                    i.state = NodeState::Aligned;
                }
                self.stop.store(false, Ordering::SeqCst);
                let me = self.clone();
                *self.running.lock().await = Some(tokio::spawn(async move { me.cycle_loop().await }));
                self.reply(true, format!("pre-steering from master time {at_us} µs"))
            }
            Command::Start { at_us } => {
                if let Err(r) = self.check_state(&[NodeState::Aligned], "start") {
                    return *r;
                }
                let (settings, align_at) = {
                    let i = lock(&self.inner);
                    (i.settings.clone(), i.align_at_us)
                };
                let (Some(settings), Some(align_at)) = (settings, align_at) else {
                    return self.reply(false, "refused start: not aligned");
                };
                if let Err(why) = self.deadline_ok(*at_us, &settings) {
                    return self.reply(false, format!("refused start: {why}"));
                }
                let td = settings.cycle_us as u64;
                if *at_us < align_at || (*at_us - align_at) % td != 0 {
                    return self.reply(false, "refused start: start time is not on the cycle grid of align");
                }
                lock(&self.inner).start_k = Some((*at_us - align_at) / td);
                self.reply(true, format!("driving from master time {at_us} µs"))
            }
            Command::Stop => {
                self.stop.store(true, Ordering::SeqCst);
                if let Some(task) = self.running.lock().await.take() {
                    let _ = task.await;
                }
                if let Some(d) = self.drive.lock().await.as_mut() {
                    let _ = d.stop().await;
                }
                lock(&self.inner).state = NodeState::Stopped;
                self.reply(true, "stopped")
            }
        }
    }

    /// A time-triggered command at master time `at_us` is safe if the clock estimate is good
    /// enough and the deadline is far enough ahead.
    fn deadline_ok(&self, at_us: u64, settings: &Settings) -> Result<(), String> {
        let local = self.time.clock().local_now();
        let Some(est) = self.time.estimate(local) else { return Err("no estimate of the master clock".into()) };
        if est.uncertainty_us > settings.max_uncertainty_us {
            return Err(format!(
                "clock uncertainty {:.0} µs exceeds the allowed {:.0} µs",
                est.uncertainty_us, settings.max_uncertainty_us
            ));
        }
        let now = local + est.offset_us;
        let margin = 2.0 * settings.cycle_us as f64 + est.uncertainty_us;
        if (at_us as f64) < now + margin {
            return Err(format!("deadline {at_us} µs is only {:.1} ms ahead", (at_us as f64 - now) / 1000.0));
        }
        Ok(())
    }

    /// ξ_m of cycle k (counted from align), from the align sequence and then the path, the
    /// trajectory or the operator (master side). A drive cycle's command is fixed once issued.
    fn planned(&self, k: u64) -> Option<CycleCommand> {
        if let Some(c) = lock(&self.issued).get(&k) {
            return Some(*c);
        }
        let (align_at, start_k) = {
            let i = lock(&self.inner);
            (i.align_at_us?, i.start_k)
        };
        let mut plan = lock(&self.plan);
        let plan = plan.as_mut()?;
        let (settings, drive_cycles) = (&plan.settings, plan.drive_cycles);
        let t_us = align_at + k * settings.cycle_us as u64;
        match start_k {
            Some(start) if k >= start => {
                let j = k - start;
                let (xi, last) = match (&settings.teleop, plan.tracker.as_mut()) {
                    (Some(t), _) => self.teleop_xi(k, start, t, settings.cycle_us as f64 * 1e-6),
                    (None, Some(tracker)) => {
                        // The latest fused odometry, as a drive cycle index and pose.
                        let odometry = lock(&self.recorder)
                            .data
                            .cycles
                            .last()
                            .filter(|c| c.k >= start)
                            .map(|c| ((c.k - start) as usize, Pose2::new(c.pose[0], c.pose[1], c.pose[2])));
                        (arr(tracker.command(j as usize, odometry)), j + 1 >= drive_cycles)
                    }
                    (None, None) => (settings.xi(j).unwrap_or([0.0; 3]), j + 1 >= drive_cycles),
                };
                let xi = self.feasible(k, xi);
                let c = CycleCommand { k, t_us, xi, align: false, roll: true, last };
                let mut issued = lock(&self.issued);
                issued.insert(k, c);
                // Only the cycles still ahead (and a few behind, for teleop's ramps) are needed.
                while issued.first_key_value().is_some_and(|(&old, _)| old + 2 * (RING as u64) < k) {
                    issued.pop_first();
                }
                Some(c)
            }
            _ => {
                let step = plan.align.step(k as usize);
                let xi = self.feasible(k, arr(step.xi));
                Some(CycleCommand { k, t_us, xi, align: true, roll: step.roll, last: false })
            }
        }
    }

    /// `xi` if the formation can execute it, else its reconfiguration onto B_m (the first one is
    /// recorded as an event, all are counted).
    fn feasible(&self, k: u64, xi: [f64; 3]) -> [f64; 3] {
        let guard = lock(&self.command_space);
        let Some(space) = guard.as_ref() else { return xi };
        let check = space.check(Twist::new(xi[0], xi[1], xi[2]));
        if check.feasible {
            return xi;
        }
        drop(guard);
        if self.reconfigured.fetch_add(1, Ordering::SeqCst) == 0 {
            self.event(format!(
                "cycle {k}: ξ_m ({:.3}, {:.3}, {:.3}) is not in B_m; executing ({:.3}, {:.3}, {:.3}) ({:?}); later ones are counted",
                xi[0], xi[1], xi[2], check.executed.vx, check.executed.vy, check.executed.omega, check.change
            ));
        }
        arr(check.executed)
    }

    /// ξ_m of teleoperated cycle `k`: the newest operator input (zero once it is older than the
    /// timeout, or after the operator ended the drive), limited in size and in change per cycle.
    /// The drive ends when the operator ended it and the formation stands.
    fn teleop_xi(&self, k: u64, start: u64, t: &TeleopSettings, dt: f64) -> ([f64; 3], bool) {
        let previous = if k > start { lock(&self.issued).get(&(k - 1)).map_or([0.0; 3], |c| c.xi) } else { [0.0; 3] };
        let (input, ended) = match *lock(&self.teleop) {
            Some((c, at)) if !c.end && at.elapsed() <= Duration::from_millis(t.timeout_ms as u64) => (c.xi, false),
            Some((c, _)) => ([0.0; 3], c.end),
            None => ([0.0; 3], false),
        };
        let mut xi = [0.0; 3];
        for a in 0..3 {
            let target = input[a].clamp(-t.max[a], t.max[a]);
            let step = t.accel[a] * dt;
            xi[a] = previous[a] + (target - previous[a]).clamp(-step, step);
        }
        (xi, ended && xi == [0.0; 3])
    }

    async fn cycle_loop(self: Arc<Self>) {
        let (settings, pose) = {
            let i = lock(&self.inner);
            (i.settings.clone(), i.pose)
        };
        let Some(settings) = settings else { return };
        let shift = TwistShift::formation_to_robot(pose);
        let lookahead = settings.lookahead as u64;
        let cycle = Duration::from_micros(settings.cycle_us as u64);
        let xi_key = keys::xi(&self.cfg.fleet);
        let publisher = match self.cfg.role {
            Role::Master => self
                .session
                .declare_publisher(xi_key)
                .priority(zenoh::qos::Priority::RealTime)
                .express(true)
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .await
                .ok(),
            Role::Slave => None,
        };
        let state_pub = self
            .session
            .declare_publisher(keys::state(&self.cfg.fleet, &self.cfg.robot))
            .congestion_control(zenoh::qos::CongestionControl::Drop)
            .await
            .ok();
        let mut ended_at: Option<u64> = None;
        let mut failures = 0u32;
        let mut k = 0u64;
        loop {
            if self.stop.load(Ordering::SeqCst) {
                break;
            }
            // The master publishes ahead: cycle k + lookahead (and at the start, all up to it).
            if let Some(p) = &publisher {
                let from = if k == 0 { 0 } else { k + lookahead };
                for j in from..=k + lookahead {
                    if let Some(c) = self.planned(j) {
                        if let Ok(bytes) = wire::encode(&c) {
                            let _ = p.put(bytes).await;
                        }
                    }
                }
            }
            let at = {
                let mut guard = self.drive.lock().await;
                guard.as_mut().and_then(|d| d.cycle_instant(k))
            };
            let Some(at) = at else { break };
            tokio::time::sleep_until(at).await;
            let woke_late_us = tokio::time::Instant::now().saturating_duration_since(at).as_micros() as u64;
            // The command for this cycle.
            let command = match self.cfg.role {
                Role::Master => self.planned(k),
                Role::Slave => {
                    let c = lock(&self.ring)[(k % RING as u64) as usize].filter(|c| c.k == k);
                    *lock(&self.consumed) = Some(k);
                    c
                }
            };
            if command.is_none() {
                lock(&self.inner).counters.missing += 1;
            }
            let (xi_m, roll) = match command {
                Some(c) => (Twist::new(c.xi[0], c.xi[1], c.xi[2]), c.roll),
                None => (Twist::ZERO, false),
            };
            if let Some(c) = command {
                if !c.align {
                    let mut i = lock(&self.inner);
                    if i.state == NodeState::Aligned {
                        i.state = NodeState::Driving;
                    }
                }
                if c.last && ended_at.is_none() {
                    ended_at = Some(k);
                }
            }
            let xi_i = command.map(|_| shift.apply(xi_m));
            let step = {
                let mut guard = self.drive.lock().await;
                let Some(drive) = guard.as_mut() else { break };
                let step = drive.step(xi_i, roll).await;
                let began = drive.began_at().map(|b| self.time.clock().true_at(b));
                // Bus load over windows of ten cycles (a single cycle's frames may straddle the
                // cycle boundary).
                let load = if k % 10 == 9 { drive.bus_load(cycle * 10) } else { None };
                let mut i = lock(&self.inner);
                if let Some(load) = load.filter(|_| k >= 10) {
                    i.counters.bus_load_max = Some(i.counters.bus_load_max.map_or(load, |m: f64| m.max(load)));
                }
                i.began_true_us = i.began_true_us.or(began);
                // Copy into the existing buffers; the fault list only when it grew.
                if i.last.len() == drive.samples().len() {
                    i.last.copy_from_slice(drive.samples());
                } else {
                    i.last = drive.samples().to_vec();
                }
                if i.drive_faults.len() != drive.faults().len() {
                    i.drive_faults = drive.faults().to_vec();
                }
                step
            };
            let step = match step {
                Ok(s) => {
                    failures = 0;
                    s
                }
                Err(e) => {
                    tracing::error!("{}: cycle {k}: {e}", self.cfg.robot);
                    lock(&self.inner).faults.push(format!("cycle {k}: {e}"));
                    failures += 1;
                    if failures >= 5 {
                        break;
                    }
                    k += 1;
                    continue;
                }
            };
            let state = {
                let mut i = lock(&self.inner);
                i.counters.cycles += 1;
                i.counters.underruns += step.underruns;
                i.counters.rows_behind += step.rows_lost;
                i.counters.cycle_late_max_us = i.counters.cycle_late_max_us.max(woke_late_us);
                let held_us = self.stall.as_ref().map_or(0, |w| w.take_longest());
                i.counters.stall_max_us = i.counters.stall_max_us.max(held_us);
                if held_us > cycle.as_micros() as u64 {
                    i.counters.stalls += 1;
                    tracing::warn!(
                        "{}: cycle {k}: this process was not run for {:.1} ms (operating system)",
                        self.cfg.robot,
                        held_us as f64 / 1000.0
                    );
                }
                RobotState {
                    robot: self.cfg.robot.clone(),
                    k,
                    t_us: command.map_or(0, |c| c.t_us),
                    xi: xi_i.map_or([0.0; 3], arr),
                    held: command.is_none(),
                    wheels: i.last.clone(),
                    odometry_twist: arr(step.odometry),
                    rows_behind: i.counters.rows_behind,
                }
            };
            if let Some(p) = &state_pub {
                if let Ok(bytes) = wire::encode(&state) {
                    let _ = p.put(bytes).await;
                }
            }
            if self.cfg.role == Role::Master {
                if let Some(c) = command {
                    self.record_command(c);
                }
                self.record_state(state);
            }
            if ended_at.is_some_and(|e| k >= e + RUN_OUT) {
                break;
            }
            k += 1;
        }
        if let Some(d) = self.drive.lock().await.as_mut() {
            let _ = d.stop().await;
        }
        lock(&self.inner).state = NodeState::Stopped;
        if self.cfg.role == Role::Master {
            self.flush_records(true);
        }
    }

    fn record_command(&self, c: CycleCommand) {
        let mut r = lock(&self.recorder);
        r.pending.entry(c.k).or_insert_with(|| (c, BTreeMap::new())).0 = c;
    }

    fn record_state(&self, s: RobotState) {
        // Only a robot that lost motion costs a look at the limit (no lock on every state).
        if s.rows_behind > 0 {
            let limit = lock(&self.inner).settings.as_ref().map_or(0, |st| st.max_rows_behind) as u64;
            if limit > 0 && s.rows_behind > limit && !self.halted_behind.swap(true, Ordering::SeqCst) {
                if let Some(tx) = self.halt.get() {
                    let _ = tx.send(Halt::Behind(s.robot.clone(), s.rows_behind));
                }
            }
        }
        {
            let mut r = lock(&self.recorder);
            let k = s.k;
            // A state for a cycle already recorded (it arrived after the record was closed) is
            // added to that record, not lost.
            if r.data.cycles.last().is_some_and(|c| c.k >= k) {
                if let Ok(i) = r.data.cycles.binary_search_by_key(&k, |c| c.k) {
                    let record = &mut r.data.cycles[i];
                    if !record.robots.iter().any(|x| x.robot == s.robot) {
                        record.robots.push(s);
                    }
                }
                return;
            }
            let entry = r.pending.entry(k).or_insert_with(|| {
                (CycleCommand { k, t_us: s.t_us, xi: [0.0; 3], align: true, roll: false, last: false }, BTreeMap::new())
            });
            entry.1.insert(s.robot.clone(), s);
        }
        self.flush_records(false);
    }

    /// Moves complete cycles (every robot reported, or ten cycles later) into the drive data,
    /// with the fused odometry of the formation.
    fn flush_records(&self, all: bool) {
        let Some(fleet) = &self.cfg.fleet_def else { return };
        let names: Vec<String> = fleet.robots.iter().map(|r| r.name.clone()).collect();
        let td = lock(&self.inner).settings.as_ref().map_or(0.01, |s| s.cycle_us as f64 * 1e-6);
        let mut r = lock(&self.recorder);
        while let Some((&k, (_, states))) = r.pending.iter().next() {
            let newest = r.pending.keys().next_back().copied().unwrap_or(k);
            let complete = names.iter().all(|n| states.contains_key(n));
            if !(complete || all || newest >= k + 10) {
                break;
            }
            let Some((c, states)) = r.pending.remove(&k) else { break };
            let twist = fused_twist(fleet, &states);
            if c.roll {
                r.pose = r.pose.integrate(twist, td);
            }
            let pose = r.pose;
            let robots: Vec<RobotState> = names.iter().filter_map(|n| states.get(n).cloned()).collect();
            r.data.cycles.push(CycleRecord {
                k,
                t_us: c.t_us,
                xi_m: c.xi,
                align: c.align,
                robots,
                pose: [pose.x, pose.y, pose.theta],
            });
        }
    }

    fn event(&self, text: String) {
        tracing::info!("{text}");
        lock(&self.recorder).data.events.push(text);
    }
}

/// The formation twist from every robot's measured wheels, in Σ_R,m (SPEC §6: a single wheel
/// cannot give θ̇; the wheels of all robots together can).
fn fused_twist(fleet: &Fleet, states: &BTreeMap<String, RobotState>) -> Twist {
    let mut wheels: Vec<Wheel> = Vec::new();
    let mut measured: Vec<WheelMeasurement> = Vec::new();
    for robot in &fleet.robots {
        let Some(state) = states.get(&robot.name) else { continue };
        let p = robot.pose;
        let (s, c) = p.theta.sin_cos();
        for (w, sample) in robot.model.wheels.iter().zip(&state.wheels) {
            let (x, y) = (p.x + c * w.x - s * w.y, p.y + s * w.x + c * w.y);
            let mut moved = w.clone();
            moved.x = x;
            moved.y = y;
            let alpha_m = if x.hypot(y) < 1e-12 { 0.0 } else { y.atan2(x) };
            // α_m + β_m = θ_i + α_i + β_i: the rolling direction seen in Σ_R,m.
            let beta = p.theta + w.alpha() + sample.beta_mean - alpha_m;
            wheels.push(moved);
            measured.push(WheelMeasurement { beta, omega: sample.omega_actual });
        }
    }
    forward(&wheels, &measured).map(|e| e.twist).unwrap_or(Twist::ZERO)
}

/// Runs a node until it is asked to shut down (ctrl-c or the returned future is dropped).
pub async fn run(session: zenoh::Session, cfg: NodeConfig) -> Result<(), NodeError> {
    let fleet = cfg.fleet.clone();
    let robot = cfg.robot.clone();
    let estimator = Arc::new(StdMutex::new(ClockEstimator::new(64)));
    let time = Arc::new(match cfg.role {
        Role::Master => MasterTime::master(cfg.clock),
        Role::Slave => MasterTime::follower(cfg.clock, estimator.clone()),
    });
    let _time_service = match cfg.role {
        Role::Master => {
            Some(serve_time(&session, &fleet, cfg.clock, Channel::new(cfg.impairment, 1)).await.map_err(zerr)?)
        }
        Role::Slave => None,
    };
    if cfg.role == Role::Slave {
        tokio::spawn(follow_master(
            session.clone(),
            fleet.clone(),
            robot.clone(),
            cfg.clock,
            estimator.clone(),
            Duration::from_millis(100),
            Channel::new(cfg.impairment, 2),
        ));
    }
    let robots = cfg.fleet_def.as_ref().map(|f| f.robots.iter().map(|r| r.name.clone()).collect()).unwrap_or_default();
    let node = Arc::new(Node {
        session: session.clone(),
        time: time.clone(),
        inner: StdMutex::new(Inner {
            state: NodeState::Idle,
            settings: None,
            pose: Pose2::IDENTITY,
            align_at_us: None,
            start_k: None,
            counters: Counters::default(),
            began_true_us: None,
            last: Vec::new(),
            faults: Vec::new(),
            drive_faults: Vec::new(),
        }),
        drive: Mutex::new(None),
        ring: StdMutex::new([None; RING]),
        consumed: StdMutex::new(None),
        stop: AtomicBool::new(false),
        running: Mutex::new(None),
        recorder: StdMutex::new(Recorder {
            data: DriveData { robots, ..DriveData::default() },
            pending: BTreeMap::new(),
            pose: Pose2::IDENTITY,
        }),
        plan: StdMutex::new(None),
        issued: StdMutex::new(BTreeMap::new()),
        teleop: StdMutex::new(None),
        command_space: StdMutex::new(None),
        reconfigured: std::sync::atomic::AtomicU64::new(0),
        halt: std::sync::OnceLock::new(),
        halted_behind: AtomicBool::new(false),
        stall: match StallWatch::spawn() {
            Ok(w) => Some(w),
            Err(e) => {
                tracing::warn!("no stall watch (cannot start its thread: {e}); stalls go unreported");
                None
            }
        },
        cfg,
    });
    let _token = session.liveliness().declare_token(keys::alive(&fleet, &robot)).await.map_err(zerr)?;

    // Status queryable (JSON) for tools such as zenohd's REST plugin and curl.
    let n = node.clone();
    let _status = session
        .declare_queryable(keys::status(&fleet, &robot))
        .callback(move |q| {
            let json = serde_json::to_vec(&n.status()).unwrap_or_default();
            let _ = zenoh::Wait::wait(q.reply(q.key_expr().clone(), json));
        })
        .await
        .map_err(zerr)?;

    // The ξ_m stream (slaves): into the ring, counting late commands.
    let n = node.clone();
    let channel = Channel::new(node.cfg.impairment, 3);
    let _xi = if node.cfg.role == Role::Slave {
        Some(
            crate::session::subscribe_impaired(&session, keys::xi(&fleet), channel, move |c: CycleCommand| {
                let consumed = *lock(&n.consumed);
                if consumed.is_some_and(|done| c.k <= done) {
                    lock(&n.inner).counters.late += 1;
                    let late_ms = n.time.master_now().map_or(f64::NAN, |now| (now - c.t_us as f64) / 1000.0);
                    tracing::warn!(
                        "{}: ξ_m of cycle {} arrived {late_ms:.1} ms after its execution time",
                        n.cfg.robot,
                        c.k
                    );
                } else {
                    lock(&n.ring)[(c.k % RING as u64) as usize] = Some(c);
                }
            })
            .await
            .map_err(zerr)?,
        )
    } else {
        None
    };

    // Robot states (master): into the recorder.
    let n = node.clone();
    let channel = Channel::new(node.cfg.impairment, 4);
    let _states = if node.cfg.role == Role::Master {
        Some(
            crate::session::subscribe_impaired(&session, keys::all_states(&fleet), channel, move |s: RobotState| {
                if s.robot != n.cfg.robot {
                    n.record_state(s);
                }
            })
            .await
            .map_err(zerr)?,
        )
    } else {
        None
    };

    // Operator inputs of a teleoperated drive (master): the newest one counts.
    let n = node.clone();
    let channel = Channel::new(node.cfg.impairment, 5);
    let _teleop = if node.cfg.role == Role::Master {
        Some(
            crate::session::subscribe_impaired(&session, keys::teleop(&fleet), channel, move |c: TeleopCommand| {
                if !c.xi.iter().all(|v| v.is_finite()) {
                    tracing::warn!("teleop input {} dropped: non-finite twist", c.seq);
                    return;
                }
                let mut t = lock(&n.teleop);
                if t.is_none_or(|(old, _)| c.seq > old.seq) {
                    *t = Some((c, tokio::time::Instant::now()));
                }
            })
            .await
            .map_err(zerr)?,
        )
    } else {
        None
    };

    // Drive data (master).
    let n = node.clone();
    let _data = if node.cfg.role == Role::Master {
        Some(
            session
                .declare_queryable(keys::data(&fleet))
                .callback(move |q| {
                    n.flush_records(false);
                    let data = lock(&n.recorder).data.clone();
                    if let Ok(bytes) = wire::encode(&data) {
                        let _ = zenoh::Wait::wait(q.reply(q.key_expr().clone(), bytes));
                    }
                })
                .await
                .map_err(zerr)?,
        )
    } else {
        None
    };

    // Liveliness and falling behind: the master stops the formation when a slave leaves while
    // moving or a robot lost more than `max_rows_behind` cycles; a slave stops its wheels when the
    // master leaves.
    let (halt_tx, mut halt_rx) = tokio::sync::mpsc::unbounded_channel::<Halt>();
    let _ = node.halt.set(halt_tx.clone());
    let n = node.clone();
    let _alive = session
        .liveliness()
        .declare_subscriber(keys::all_alive(&fleet))
        .history(true)
        .callback(move |sample| {
            let who = keys::last_chunk(sample.key_expr().as_str()).to_string();
            if sample.kind() == zenoh::sample::SampleKind::Delete {
                if n.cfg.role == Role::Master {
                    n.event(format!("robot '{who}' left"));
                }
                let _ = halt_tx.send(Halt::Left(who));
            } else if n.cfg.role == Role::Master && who != n.cfg.robot {
                n.event(format!("robot '{who}' joined"));
            }
        })
        .await
        .map_err(zerr)?;
    let n = node.clone();
    tokio::spawn(async move {
        while let Some(halt) = halt_rx.recv().await {
            let state = lock(&n.inner).state;
            let moving = matches!(state, NodeState::Aligned | NodeState::Driving);
            let (who, reason, gone) = match halt {
                Halt::Left(who) => {
                    let reason = format!("robot '{who}' left while {}", state.name());
                    (who, reason, true)
                }
                Halt::Behind(who, rows) => {
                    let limit = lock(&n.inner).settings.as_ref().map_or(0, |s| s.max_rows_behind);
                    let reason = format!(
                        "robot '{who}' fell {rows} cycles behind its commands (its drives held or replayed table \
                         rows; at most {limit} allowed)"
                    );
                    (who, reason, false)
                }
            };
            match n.cfg.role {
                Role::Master
                    if moving && n.cfg.fleet_def.as_ref().is_some_and(|f| f.robots.iter().any(|r| r.name == who)) =>
                {
                    n.event(format!("{reason}: stopping the formation"));
                    let _ = n.local(&Command::Stop).await;
                    for slave in slaves(&n) {
                        if !(gone && slave == who) {
                            let _ = ask(&n.session, &keys::node_command(&n.cfg.fleet, &slave), &Command::Stop).await;
                        }
                    }
                }
                Role::Slave if moving && gone => {
                    tracing::warn!("{}: lost the master ({who}): stopping", n.cfg.robot);
                    let _ = n.local(&Command::Stop).await;
                }
                _ => {}
            }
        }
    });

    // Commands.
    let key = match node.cfg.role {
        Role::Master => keys::master_command(&fleet),
        Role::Slave => keys::node_command(&fleet, &robot),
    };
    let commands = session.declare_queryable(key).await.map_err(zerr)?;
    let mut shutdown = Box::pin(tokio::signal::ctrl_c());
    loop {
        tokio::select! {
            q = commands.recv_async() => {
                let Ok(query) = q else { break };
                let reply = match query.payload().map(|p| p.to_bytes()) {
                    Some(bytes) => match wire::decode::<Command>(&bytes, query.key_expr().as_str()) {
                        Ok(c) => {
                            let n = node.clone();
                            match n.cfg.role {
                                Role::Master => n.master(&c).await,
                                Role::Slave => n.local(&c).await,
                            }
                        }
                        Err(e) => node.reply(false, format!("refused: {e}")),
                    },
                    None => node.reply(false, "refused: a command query needs a payload"),
                };
                if let Ok(bytes) = wire::encode(&reply) {
                    let _ = query.reply(query.key_expr().clone(), bytes).await;
                }
            }
            _ = &mut shutdown => break,
        }
    }
    let _ = node.local(&Command::Stop).await;
    Ok(())
}

fn slaves(n: &Node) -> Vec<String> {
    n.cfg.fleet_def.as_ref().map(|f| f.robots.iter().skip(1).map(|r| r.name.clone()).collect()).unwrap_or_default()
}

/// Sends a command to a node's command queryable and waits for its reply.
pub async fn ask(session: &zenoh::Session, key: &str, command: &Command) -> Result<Reply, String> {
    let bytes = wire::encode(command).map_err(|e| e.to_string())?;
    // Status must stay quick even when a robot is gone; the others may take a while (init).
    let timeout = if matches!(command, Command::Status) { Duration::from_secs(2) } else { SLAVE_TIMEOUT };
    let replies = session
        .get(key)
        .payload(bytes)
        .priority(zenoh::qos::Priority::RealTime)
        .express(true)
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .timeout(timeout)
        .await
        .map_err(|e| e.to_string())?;
    match replies.recv_async().await {
        Ok(reply) => match reply.result() {
            Ok(sample) => wire::decode::<Reply>(&sample.payload().to_bytes(), key).map_err(|e| e.to_string()),
            Err(e) => Err(format!("error reply: {}", String::from_utf8_lossy(&e.payload().to_bytes()))),
        },
        Err(_) => Err(format!("no answer within {timeout:?}")),
    }
}

impl Node {
    /// The master's handling of a host command: itself and every slave.
    async fn master(self: &Arc<Self>, command: &Command) -> Reply {
        let Some(fleet) = self.cfg.fleet_def.clone() else { return self.reply(false, "no fleet") };
        let settings = lock(&self.inner).settings.clone();
        // Time-triggered commands get their master time here.
        let command = match command {
            Command::Align { .. } => {
                let lead = settings.as_ref().map_or(300_000, |s| s.schedule_lead_us as u64);
                let now = self.time.master_now().unwrap_or(0.0) as u64;
                // Midway between two ticks of the drives' 0.4 ms position loop (their clocks are
                // locked to master time): clock errors below 200 µs cannot split the robots over
                // two ticks. The cycle grid (T_d a multiple of 0.4 ms) keeps that phase.
                let at = (now + lead).div_ceil(400) * 400 + 200;
                Command::Align { at_us: at }
            }
            Command::Start { .. } => {
                let (align_at, s) = {
                    let i = lock(&self.inner);
                    (i.align_at_us, i.settings.clone())
                };
                match (align_at, s) {
                    (Some(a), Some(s)) => {
                        let now = self.time.master_now().unwrap_or(0.0) as u64;
                        let td = s.cycle_us as u64;
                        let earliest = now + s.schedule_lead_us as u64;
                        // Not before the align sequence has turned and pre-steered the formation.
                        let needed = lock(&self.plan).as_ref().map_or(0, |p| p.align.cycles() as u64);
                        let k = (earliest.saturating_sub(a)).div_ceil(td).max(s.align_cycles as u64).max(needed);
                        Command::Start { at_us: a + k * td }
                    }
                    _ => command.clone(),
                }
            }
            other => other.clone(),
        };
        let mut own = match &command {
            Command::Settings { settings, .. } => {
                let pose = fleet.robots[0].pose;
                self.local(&Command::Settings { settings: settings.clone(), pose: [pose.x, pose.y, pose.theta] }).await
            }
            c => self.local(c).await,
        };
        if !own.ok && !matches!(command, Command::Stop | Command::Status) {
            return own;
        }
        let mut asks = Vec::new();
        for robot in fleet.robots.iter().skip(1) {
            let c = match &command {
                Command::Settings { settings, .. } => Command::Settings {
                    settings: settings.clone(),
                    pose: [robot.pose.x, robot.pose.y, robot.pose.theta],
                },
                c => c.clone(),
            };
            let session = self.session.clone();
            let key = keys::node_command(&self.cfg.fleet, &robot.name);
            let name = robot.name.clone();
            asks.push(tokio::spawn(async move {
                match ask(&session, &key, &c).await {
                    Ok(r) => r,
                    Err(e) => Reply {
                        robot: name.clone(),
                        ok: false,
                        state: NodeState::Idle,
                        message: format!("robot '{name}': no answer to {}: {e}", c.name()),
                        spaces: None,
                        robots: Vec::new(),
                    },
                }
            }));
        }
        let mut robots = Vec::new();
        for a in asks {
            if let Ok(r) = a.await {
                robots.push(r);
            }
        }
        if matches!(command, Command::Init) && own.ok && robots.iter().all(|r| r.ok) {
            own.message = format!("{}; {}", own.message, self.formation_spaces(&fleet, &own, &robots));
        }
        if matches!(command, Command::Align { .. } | Command::Start { .. }) && robots.iter().any(|r| !r.ok) {
            // A time-triggered command that not everyone accepted must not run on anyone.
            let _ = self.local(&Command::Stop).await;
            for robot in fleet.robots.iter().skip(1) {
                let _ = ask(&self.session, &keys::node_command(&self.cfg.fleet, &robot.name), &Command::Stop).await;
            }
            own.ok = false;
            own.message = format!("{} refused by a robot; the formation was stopped", command.name());
        }
        own.ok = own.ok && robots.iter().all(|r| r.ok);
        own.robots = robots;
        own
    }

    /// B_m from the motion spaces every robot reported at init.
    fn formation_spaces(&self, fleet: &Fleet, own: &Reply, robots: &[Reply]) -> String {
        let to_space = |b: &[[f64; 3]]| {
            Subspace::span(&b.iter().map(|v| Vector3::new(v[0], v[1], v[2])).collect::<Vec<_>>(), DEFAULT_TOLERANCE)
        };
        let mut members = Vec::new();
        for r in std::iter::once(own).chain(robots) {
            let (Some(spaces), Some(robot)) = (&r.spaces, fleet.robots.iter().find(|f| f.name == r.robot)) else {
                continue;
            };
            let z = if spaces.z.is_empty() { Subspace::zero() } else { to_space(&spaces.z) };
            let s_bar = if spaces.s_bar.is_empty() { Subspace::zero() } else { to_space(&spaces.s_bar) };
            members.push((robot.name.clone(), robot.pose, MotionSpaces::from_z_s_bar(z, s_bar, DEFAULT_TOLERANCE)));
        }
        let formation = Formation::new(&members, DEFAULT_TOLERANCE);
        *lock(&self.command_space) = Some(CommandSpace::new(formation.spaces.b, DEFAULT_TOLERANCE, 0.5));
        self.reconfigured.store(0, Ordering::SeqCst);
        format!(
            "B_m has dimension {}: {}",
            formation.spaces.b.dim(),
            mprd_common::describe::describe(&formation.spaces.b, &mprd_common::describe::FORMATION_FRAME)
        )
    }
}

/// Checks teleop limits: finite, positive.
fn check_teleop(t: &TeleopSettings) -> Result<(), String> {
    let ok = |v: &[f64; 3]| v.iter().all(|x| x.is_finite() && *x > 0.0);
    if !ok(&t.max) {
        return Err(format!("max {:?} must be finite and positive", t.max));
    }
    if !ok(&t.accel) {
        return Err(format!("accel {:?} must be finite and positive", t.accel));
    }
    if t.timeout_ms == 0 {
        return Err("timeout must be positive".into());
    }
    Ok(())
}

/// Loads a fleet file, resolving model paths relative to it.
pub fn load_fleet(path: &std::path::Path) -> Result<Fleet, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let dir = path.parent().map(std::path::Path::to_path_buf).unwrap_or_default();
    let mut loader = |rel: &str| -> Result<(String, String), String> {
        let p = dir.join(rel);
        std::fs::read_to_string(&p).map(|t| (t, p.display().to_string())).map_err(|e| format!("{}: {e}", p.display()))
    };
    Fleet::from_toml_str(&text, &path.display().to_string(), &mut loader).map_err(|e| e.to_string())
}

/// Loads a robot model file.
pub fn load_model(path: &std::path::Path) -> Result<RobotModel, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    RobotModel::from_toml_str(&text, &path.display().to_string()).map_err(|e| e.to_string())
}
