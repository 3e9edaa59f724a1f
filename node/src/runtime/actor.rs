//! The node's actor: one task owns the node's state and handles a closed set of events —
//! command queries, status and data queries, robot states, liveliness changes, the cycle
//! thread's reports, the results of drive operations and of the master's fan-out, and shutdown.
//! Zenoh callbacks only decode and forward; nothing here waits on the network (replies and the
//! master's questions to the slaves run in tasks of their own that post their results back as
//! events), so `stop` and `status` are answered whatever the drives or the network are doing.

use super::cycle::{Counters, CycleEvent, CycleHandle, CycleRequest, FaultResponse, Inbound};
use super::fanout::{self, Verdict};
use super::faults::FaultMonitor;
use super::lease::{Holder, LeaseNote};
use super::machine;
use super::outbox::{Encoded, Outbox, Publication, Topic};
use super::prepare::{IndependentNote, Prepared, Preparer};
use super::recorder::Recorder;
use super::schedule::{self, Schedule};
use super::spaces;
use super::watch::{FormationWatch, HaltReason};
use crate::client::{ask, ask_within, SLAVE_TIMEOUT, STATUS_TIMEOUT};
use crate::clock::{true_now_us, MasterTime};
use crate::keys;
use crate::wire;
use mprd_common::fleet::Fleet;
use mprd_common::messages::{
    Command, FormationOdometry, NodeState, Outcome, OwnPathsPlan, PlannedJoin, PlannedPath, PlannedPhase, Refusal,
    Reply, RobotState, Role, Settings, SpacesMessage, Status, TeleopLease, WheelSample, DEFAULT_CHARACTERISTIC_LENGTH,
    MAX_PLAN_POSES,
};
use mprd_common::motion::{CommandSpace, MotionSpaces};
use mprd_common::subspace::DEFAULT_TOLERANCE;
use mprd_common::{Pose2, RobotModel};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{mpsc, oneshot};
use zenoh::query::Query;

/// How long `stop` and shutdown wait for the cycle thread to confirm before answering anyway.
const STOP_CONFIRM: Duration = Duration::from_secs(2);

/// Everything that can happen to a node's state. The cycle thread's reports carry its robot's
/// state inline (boxing it would allocate in every cycle); they travel on a queue of their own
/// and become an `Event` only in the actor's loop.
#[allow(clippy::large_enum_variant)]
pub enum Event {
    /// An event of a source with a share of the queue ([`Share`]): handled as the event, and
    /// the share's slot is given back once it is.
    Shared(Box<Event>, Slot),
    /// A command query (host → master, master → slave).
    Command(Query),
    /// A status query (JSON, for tools).
    StatusQuery(Query),
    /// The master's drive data query.
    DataQuery(Query),
    /// The master's planned-path query.
    PlanQuery(Query),
    /// The master's query for the fleet's description (robots' URDFs, poses, wheels).
    DescriptionQuery(Query),
    /// Another robot's state of one cycle (master).
    RobotState(Box<RobotState>),
    /// A robot's liveliness token appeared or went away.
    Liveliness {
        /// Robot.
        robot: String,
        /// Whether it is alive now.
        alive: bool,
    },
    /// A drive operation (init, reference, align) on the cycle thread finished.
    DriveDone {
        /// Which.
        op: DriveOp,
        /// Its result (a summary, or why it failed).
        result: Result<String, String>,
        /// Where the node's reply goes.
        reply: oneshot::Sender<Reply>,
    },
    /// The master's fan-out of a command to the slaves finished.
    FanoutDone {
        /// The command as sent.
        command: Box<Command>,
        /// The master's own reply.
        own: Box<Reply>,
        /// The slaves' replies.
        robots: Vec<Reply>,
        /// The host's query, to answer.
        query: Query,
    },
    /// New settings were checked and planned off the actor's loop.
    Prepared {
        /// Their result: ready to install, or why they are refused.
        result: Box<Result<Prepared, Refusal>>,
        /// Where the node's reply goes.
        reply: oneshot::Sender<Reply>,
    },
    /// The cycle thread reported (it has a queue of its own, read first).
    Cycle(CycleEvent),
    /// SIGTERM or SIGINT: stop the drives, then end.
    Shutdown,
}

/// The drive operations that run on the cycle thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriveOp {
    /// Parameterise the drives, lock their clocks.
    Init,
    /// Home the steering.
    Reference,
    /// Arm the time-triggered begin (align at master µs).
    Align(u64),
}

impl DriveOp {
    fn name(self) -> &'static str {
        match self {
            DriveOp::Init => "init",
            DriveOp::Reference => "reference",
            DriveOp::Align(_) => "align",
        }
    }
}

/// A node's own answer: now, or once a drive operation finished.
enum Local {
    Now(Reply),
    Later(oneshot::Receiver<Reply>),
}

/// What the actor is configured with.
pub struct ActorConfig {
    /// Fleet name.
    pub fleet: String,
    /// This robot.
    pub robot: String,
    /// Role.
    pub role: Role,
    /// This robot's model.
    pub model: RobotModel,
    /// The fleet (master).
    pub fleet_def: Option<Arc<Fleet>>,
    /// How the cycle thread is scheduled, for the status.
    pub realtime: String,
    /// Where the master records its drives.
    pub drive_log: Option<super::drive_log::DriveLog>,
    /// Where the master's fused odometry goes out (`mprd/<fleet>/odom`, through the publisher
    /// thread).
    pub outbox: Outbox,
}

/// The node's state, owned by [`NodeActor::run`].
pub struct NodeActor {
    cfg: ActorConfig,
    session: zenoh::Session,
    time: Arc<MasterTime>,
    cycle: CycleHandle,
    events: mpsc::Sender<Event>,
    state: NodeState,
    settings: Option<Settings>,
    pose: Pose2,
    align_at_us: Option<u64>,
    start_k: Option<u64>,
    align_cycles_needed: u64,
    /// A drive operation in progress.
    busy: Option<&'static str>,
    /// A master fan-out in progress.
    fanning_out: Option<&'static str>,
    /// A stop came while the drive operation in progress ran.
    stopped_during_op: bool,
    /// A plan query is being answered (its path sampled on a blocking thread).
    sampling_plan: Arc<AtomicBool>,
    /// A data query is being answered (the recording read back from disk).
    reading_data: Arc<AtomicBool>,
    counters: Counters,
    began_true_us: Option<f64>,
    wheels: Vec<WheelSample>,
    drive_faults: Vec<String>,
    /// The teleop lease as last changed (master, teleoperated drives).
    lease: Option<TeleopLease>,
    faults: Vec<String>,
    stop_reason: Option<String>,
    recorder: Option<Recorder>,
    /// Every robot's pose in Σ_R,m (master), for the odometry messages.
    robot_poses: Vec<(String, [f64; 3])>,
    /// The fleet's description (master), made at its first query.
    description: Option<Arc<mprd_common::messages::FleetDescription>>,
    watch: Option<FormationWatch>,
    /// The master's view of the wheels' modes during a drive.
    fault_monitor: Option<FaultMonitor>,
    /// The wheel faults that made the master brake the formation, each named once: the stop
    /// reason once it stands.
    fault_stop: Vec<String>,
    /// The newest cycle the cycle thread ran (from align).
    latest_k: u64,
    /// The plan of a drive of robots on their own paths (master).
    own_paths: Option<Arc<IndependentNote>>,
    /// The settings the master forwards to the slaves when they are not the ones it was sent:
    /// robots on their own paths, planned (their length, and every path that begins where its
    /// robot stands resolved). Set before the master's own settings are answered.
    forwarded: Arc<std::sync::Mutex<Option<Settings>>>,
    /// Joins of the drive checked so far.
    joins_checked: usize,
}

impl NodeActor {
    /// The actor of a node whose cycle thread is `cycle`; `events` is the sending end of its
    /// own queue (tasks post their results there).
    pub fn new(
        cfg: ActorConfig,
        session: zenoh::Session,
        time: Arc<MasterTime>,
        cycle: CycleHandle,
        events: mpsc::Sender<Event>,
    ) -> Self {
        let mut cfg = cfg;
        let recorder = match (cfg.fleet_def.clone(), cfg.drive_log.take()) {
            (Some(fleet), Some(log)) => Some(Recorder::new(fleet, log)),
            _ => None,
        };
        let robot_poses = cfg.fleet_def.as_ref().map_or_else(Vec::new, |f| {
            f.robots.iter().map(|r| (r.name.clone(), [r.pose.x, r.pose.y, r.pose.theta])).collect()
        });
        NodeActor {
            cfg,
            session,
            time,
            cycle,
            events,
            state: NodeState::Idle,
            settings: None,
            pose: Pose2::IDENTITY,
            align_at_us: None,
            start_k: None,
            align_cycles_needed: 0,
            busy: None,
            fanning_out: None,
            stopped_during_op: false,
            sampling_plan: Arc::default(),
            reading_data: Arc::default(),
            counters: Counters::default(),
            began_true_us: None,
            wheels: Vec::new(),
            drive_faults: Vec::new(),
            lease: None,
            faults: Vec::new(),
            stop_reason: None,
            recorder,
            robot_poses,
            description: None,
            watch: None,
            fault_monitor: None,
            fault_stop: Vec::new(),
            latest_k: 0,
            own_paths: None,
            forwarded: Arc::default(),
            joins_checked: 0,
        }
    }

    /// Handles events until shutdown (or until every sender is gone).
    pub async fn run(mut self, mut events: mpsc::Receiver<Event>, mut cycle_events: mpsc::Receiver<CycleEvent>) {
        loop {
            let event = tokio::select! {
                biased;
                Some(c) = cycle_events.recv() => Event::Cycle(c),
                e = events.recv() => match e {
                    Some(Event::Shutdown) | None => break,
                    Some(e) => e,
                },
            };
            self.handle(event);
        }
        self.stop_drive(None);
        let (tx, rx) = oneshot::channel();
        if self.cycle.requests.try_send(CycleRequest::Stop(Some(tx))).is_ok() {
            let _ = tokio::time::timeout(STOP_CONFIRM, rx).await;
        }
    }

    fn handle(&mut self, event: Event) {
        match event {
            Event::Shared(event, _slot) => self.handle(*event),
            Event::Command(query) => self.on_command(query),
            Event::StatusQuery(query) => {
                let json = serde_json::to_vec(&self.status()).unwrap_or_default();
                let key = keys::status(&self.cfg.fleet, &self.cfg.robot);
                // `?plain`: plain `application/json`, which zenohd's REST plugin passes on as
                // JSON (it base64-encodes any other encoding, a schema suffix included).
                let encoding = if query.parameters().contains_key("plain") {
                    zenoh::bytes::Encoding::APPLICATION_JSON
                } else {
                    wire::json_encoding::<Status>()
                };
                tokio::spawn(async move {
                    let _ = query.reply(key, json).encoding(encoding).express(true).await;
                });
            }
            Event::DataQuery(query) => {
                let Some(recorder) = self.recorder.as_mut() else { return };
                // Read back from disk by the recording's writer thread, answered from a task; one
                // query at a time, so that a flood of them holds one copy, not one each.
                if self.reading_data.swap(true, Ordering::SeqCst) {
                    tokio::spawn(async move {
                        let _ = query.reply_err("the drive data are being read for another query: ask again").await;
                    });
                    return;
                }
                let (on_disk, key, reading) = (recorder.read(), keys::data(&self.cfg.fleet), self.reading_data.clone());
                tokio::spawn(async move {
                    let reading = ClearOnDrop(reading);
                    match on_disk.await {
                        Ok(Ok(data)) => {
                            // Still one at a time: the flag is held until the reply is out.
                            tokio::task::spawn_blocking(move || {
                                let _reading = reading;
                                reply_large_blocking(query, key, &data);
                            });
                        }
                        Ok(Err(e)) => {
                            tracing::error!("the recorded drive cannot be read back: {e}");
                            let _ = query.reply_err(format!("the recorded drive cannot be read back: {e}")).await;
                        }
                        Err(_) => tracing::error!("the recording's writer thread is gone"),
                    }
                });
            }
            Event::PlanQuery(query) => {
                // Sampling a long path takes a while: on a blocking thread, one query at a time
                // (a flood of them costs one thread, not one each).
                if self.sampling_plan.swap(true, Ordering::SeqCst) {
                    tokio::spawn(async move {
                        let _ = query.reply_err("the planned path is being sampled for another query: ask again").await;
                    });
                    return;
                }
                let (settings, key, sampling) =
                    (self.settings.clone(), keys::plan(&self.cfg.fleet), self.sampling_plan.clone());
                let own_paths = self.own_paths.clone();
                tokio::task::spawn_blocking(move || {
                    let _sampling = ClearOnDrop(sampling);
                    reply_large_blocking(query, key, &planned_path(settings.as_ref(), own_paths.as_deref()));
                });
            }
            Event::DescriptionQuery(query) => {
                // Constant, made once; answered off the actor like every large reply.
                let description = self
                    .description
                    .get_or_insert_with(|| {
                        Arc::new(self.cfg.fleet_def.as_deref().map(mprd_common::urdf::describe).unwrap_or_default())
                    })
                    .clone();
                let key = keys::description(&self.cfg.fleet);
                tokio::task::spawn_blocking(move || reply_large_blocking(query, key, description.as_ref()));
            }
            Event::RobotState(s) => self.on_robot_state(*s),
            Event::Liveliness { robot, alive } => self.on_liveliness(robot, alive),
            Event::DriveDone { op, result, reply } => {
                let r = self.on_drive_done(op, result);
                let _ = reply.send(r);
            }
            Event::FanoutDone { command, own, robots, query } => self.on_fanout_done(*command, *own, robots, query),
            Event::Prepared { result, reply } => {
                let r = self.on_prepared(*result);
                let _ = reply.send(r);
            }
            Event::Cycle(c) => self.on_cycle_event(c),
            Event::Shutdown => {}
        }
    }

    fn reply(&self, outcome: Outcome) -> Reply {
        Reply::new(&self.cfg.robot, self.state, outcome)
    }

    fn refuse(&self, refusal: Refusal) -> Reply {
        self.reply(Outcome::Refused(refusal))
    }

    fn done(&self, text: impl Into<String>) -> Reply {
        self.reply(Outcome::Done(text.into()))
    }

    /// The node's status now.
    pub fn status(&self) -> Status {
        let local = self.time.clock().local_now();
        let est = self.time.estimate(local);
        let c = &self.counters;
        Status {
            local_us: local,
            true_us: true_now_us(),
            robot: self.cfg.robot.clone(),
            role: self.cfg.role,
            state: self.state,
            clock_offset_us: est.map_or(f64::NAN, |e| e.offset_us),
            clock_uncertainty_us: est.map_or(f64::INFINITY, |e| e.uncertainty_us),
            cycles: c.cycles,
            late: c.late,
            missing: c.missing,
            pt_underruns: c.underruns,
            rows_behind: c.rows_behind,
            reconfigured: c.reconfigured,
            reconfigured_max_distance: c.reconfigured_max_distance,
            tracking_law: c.tracking_law.map(str::to_string),
            bus_load_max: c.bus_load_max,
            stall_max_us: c.stall_max_us,
            stalls: c.stalls,
            cycle_late_max_us: c.cycle_late_max_us,
            cycle_blocked_max_us: c.cycle_blocked_max_us,
            start_held_us: c.start_held_us,
            realtime: self.cfg.realtime.clone(),
            stop_reason: self.stop_reason.clone(),
            began_true_us: self.began_true_us,
            wheels: self.wheels.clone(),
            faults: self.drive_faults.iter().chain(&self.faults).cloned().collect(),
            teleop_holder: self.lease.as_ref().and_then(|l| l.holder.clone()),
        }
    }

    fn answer(query: Query, reply: &Reply) {
        let key = query.key_expr().to_string();
        reply_with(query, key, reply);
    }

    fn on_command(&mut self, query: Query) {
        let decoded = match query.payload() {
            // Refused before it is copied or decoded.
            Some(p) if p.len() > crate::session::MAX_MESSAGE_BYTES => Err(format!(
                "{}: a command of {} bytes (at most {})",
                query.key_expr(),
                p.len(),
                crate::session::MAX_MESSAGE_BYTES
            )),
            Some(p) => wire::decode::<Command>(&p.to_bytes(), query.key_expr().as_str()).map_err(|e| e.to_string()),
            None => Err("a command query needs a payload".to_string()),
        };
        let command = match decoded {
            Ok(c) => c,
            Err(why) => return Self::answer(query, &self.refuse(Refusal::BadRequest(why))),
        };
        match self.cfg.role {
            Role::Slave => match self.local(command) {
                Local::Now(r) => Self::answer(query, &r),
                Local::Later(rx) => {
                    let robot = self.cfg.robot.clone();
                    tokio::spawn(async move {
                        let r = rx.await.unwrap_or_else(|_| {
                            Reply::new(
                                &robot,
                                NodeState::Stopped,
                                Outcome::Refused(Refusal::Failed("node ended".into())),
                            )
                        });
                        Self::answer(query, &r);
                    });
                }
            },
            Role::Master => self.master_command(command, query),
        }
    }

    /// Carries out `command` on this node only.
    fn local(&mut self, command: Command) -> Local {
        if matches!(command, Command::Status) {
            let mut r = self.done("status");
            r.status = Some(Box::new(self.status()));
            return Local::Now(r);
        }
        if matches!(command, Command::Stop) {
            self.stop_drive(None);
            return Local::Now(self.done("stopped"));
        }
        if let Some(running) = self.busy {
            return Local::Now(self.refuse(Refusal::Busy { running: running.into() }));
        }
        if let Err(r) = machine::check(&command, self.state) {
            return Local::Now(self.refuse(r));
        }
        match command {
            Command::Settings { settings, pose } => self.prepare(settings, pose),
            Command::Init => {
                if self.time.master_now().is_none() {
                    return Local::Now(self.refuse(Refusal::NoClockEstimate));
                }
                let (tx, rx) = oneshot::channel();
                let request = CycleRequest::Init { epoch: self.stops(), done: tx };
                self.drive_op(
                    DriveOp::Init,
                    request,
                    async move { rx.await.unwrap_or(Err("cycle thread gone".into())) },
                )
            }
            Command::Reference => {
                let (tx, rx) = oneshot::channel();
                let request = CycleRequest::Reference { epoch: self.stops(), done: tx };
                self.drive_op(DriveOp::Reference, request, async move {
                    rx.await
                        .unwrap_or(Err("cycle thread gone".into()))
                        .map(|()| "steering referenced at β = 0".to_string())
                })
            }
            Command::Align { at_us } => {
                if let Err(why) = self.deadline_ok(at_us) {
                    return Local::Now(self.refuse(why));
                }
                let (tx, rx) = oneshot::channel();
                let request = CycleRequest::Align { at_us, epoch: self.stops(), armed: tx };
                self.drive_op(DriveOp::Align(at_us), request, async move {
                    rx.await
                        .unwrap_or(Err("cycle thread gone".into()))
                        .map(|()| format!("pre-steering from master time {at_us} µs"))
                })
            }
            Command::Start { at_us } => Local::Now(self.start(at_us)),
            Command::Stop | Command::Status => Local::Now(self.done("")),
        }
    }

    /// Sends a drive operation to the cycle thread; its result comes back as an event.
    fn drive_op(
        &mut self,
        op: DriveOp,
        request: CycleRequest,
        result: impl std::future::Future<Output = Result<String, String>> + Send + 'static,
    ) -> Local {
        if self.cycle.requests.try_send(request).is_err() {
            return Local::Now(self.refuse(Refusal::Busy { running: "the cycle thread".into() }));
        }
        self.busy = Some(op.name());
        self.stopped_during_op = false;
        let (reply_tx, reply_rx) = oneshot::channel();
        let events = self.events.clone();
        tokio::spawn(async move {
            let result = result.await;
            let _ = events.send(Event::DriveDone { op, result, reply: reply_tx }).await;
        });
        Local::Later(reply_rx)
    }

    /// The stop count now: an operation asked for now ends at any later stop.
    fn stops(&self) -> u64 {
        self.cycle.stops.load(Ordering::SeqCst)
    }

    /// Checks and plans `settings` on a blocking thread (the plan check takes time linear in the
    /// plan); the reply comes once they are installed, or refused.
    fn prepare(&mut self, settings: Settings, pose: [f64; 3]) -> Local {
        let preparer = Preparer {
            robot: self.cfg.robot.clone(),
            role: self.cfg.role,
            model: self.cfg.model.clone(),
            fleet: self.cfg.fleet_def.clone(),
        };
        self.busy = Some("settings");
        self.stopped_during_op = false;
        let (stops, epoch) = (self.cycle.stops.clone(), self.stops());
        let (reply_tx, reply_rx) = oneshot::channel();
        let events = self.events.clone();
        tokio::task::spawn_blocking(move || {
            let result = Box::new(preparer.prepare(settings, pose, &stops, epoch));
            // The actor's own queue: waiting for room there is not waiting on the network.
            let _ = events.blocking_send(Event::Prepared { result, reply: reply_tx });
        });
        Local::Later(reply_rx)
    }

    fn on_prepared(&mut self, result: Result<Prepared, Refusal>) -> Reply {
        self.busy = None;
        if std::mem::take(&mut self.stopped_during_op) {
            return self.refuse(Refusal::Failed(super::prepare::STOPPED.into()));
        }
        match result {
            Ok(prepared) => self.configure(prepared),
            Err(r) => self.refuse(r),
        }
    }

    fn on_drive_done(&mut self, op: DriveOp, result: Result<String, String>) -> Reply {
        self.busy = None;
        let summary = match result {
            Ok(s) => s,
            Err(e) if std::mem::take(&mut self.stopped_during_op) => {
                return self.refuse(Refusal::Failed(format!("{} ended by a stop: {e}", op.name())))
            }
            Err(e) => return self.refuse(Refusal::Failed(format!("{} failed: {e}", op.name()))),
        };
        // A stop while the operation ran wins (an armed drive is stopped again: the stop may
        // have reached the cycle thread before the align did).
        if std::mem::take(&mut self.stopped_during_op) {
            if matches!(op, DriveOp::Align(_)) {
                self.stop_drive(None);
            }
            return self.refuse(Refusal::Failed(format!("{} ended by a stop", op.name())));
        }
        match op {
            DriveOp::Init => {
                self.state = NodeState::Initialised;
                let spaces = MotionSpaces::of(&self.cfg.model, DEFAULT_TOLERANCE);
                let mut r = self.done(summary);
                r.spaces = Some(SpacesMessage { z: spaces.z.basis_arrays(), s_bar: spaces.s_bar.basis_arrays() });
                r
            }
            DriveOp::Reference => {
                self.state = NodeState::Referenced;
                self.done(summary)
            }
            DriveOp::Align(at_us) => {
                self.state = NodeState::Aligned;
                self.align_at_us = Some(at_us);
                self.start_k = None;
                self.stop_reason = None;
                if let Some(w) = self.watch.as_mut() {
                    w.arm(0);
                }
                self.done(summary)
            }
        }
    }

    /// Installs settings prepared off the loop: the cycle thread gets them (and the master's
    /// plan), the counters of the last drive are cleared.
    fn configure(&mut self, prepared: Prepared) -> Reply {
        let Prepared {
            settings,
            pose,
            planner,
            fault_monitor,
            align_cycles_needed,
            drive_cycles,
            summary,
            lanes,
            independent,
        } = prepared;
        self.align_cycles_needed = align_cycles_needed;
        if let (Some(r), Some(p)) = (self.recorder.as_mut(), planner.as_ref()) {
            r.reset(settings.cycle_us, p.initial());
        }
        if let (Some(r), Some(note)) = (self.recorder.as_mut(), independent.as_ref()) {
            r.reset(settings.cycle_us, Pose2::IDENTITY);
            r.on_own_paths(&note.initial);
        }
        if let Ok(mut f) = self.forwarded.lock() {
            *f = independent.is_some().then(|| settings.clone());
        }
        self.own_paths = independent.map(Arc::new);
        self.joins_checked = 0;
        self.fault_monitor = fault_monitor;
        self.fault_stop.clear();
        if let Some(fleet) = &self.cfg.fleet_def {
            let slaves = fleet.robots.iter().skip(1).map(|r| r.name.clone()).collect();
            self.watch = Some(FormationWatch::new(slaves, settings.state_timeout_cycles, settings.max_rows_behind));
        }
        let request =
            CycleRequest::Configure { settings: Box::new(settings.clone()), pose, planner, lanes, drive_cycles };
        if self.cycle.requests.try_send(request).is_err() {
            return self.refuse(Refusal::Busy { running: "the cycle thread".into() });
        }
        self.settings = Some(settings);
        self.pose = pose;
        self.state = NodeState::Configured;
        self.align_at_us = None;
        self.start_k = None;
        self.counters = Counters::default();
        self.stop_reason = None;
        self.faults.clear();
        self.drive_faults.clear();
        self.began_true_us = None;
        self.done(summary)
    }

    fn start(&mut self, at_us: u64) -> Reply {
        let (Some(settings), Some(align_at)) = (&self.settings, self.align_at_us) else {
            return self.refuse(Refusal::Failed("not aligned".into()));
        };
        let schedule = Schedule::of(Some(settings));
        if let Err(why) = self.deadline_ok(at_us) {
            return self.refuse(why);
        }
        let k = match schedule.start_cycle(at_us, align_at) {
            Ok(k) => k,
            Err(why) => return self.refuse(why),
        };
        if self.cycle.requests.try_send(CycleRequest::Start { k }).is_err() {
            return self.refuse(Refusal::Busy { running: "the cycle thread".into() });
        }
        self.start_k = Some(k);
        self.lease = None;
        self.done(format!("driving from master time {at_us} µs"))
    }

    /// A time-triggered command at master time `at_us` is safe if the clock estimate is good
    /// enough and the deadline is far enough ahead.
    fn deadline_ok(&self, at_us: u64) -> Result<(), Refusal> {
        let Some(settings) = &self.settings else { return Err(Refusal::Failed("no settings".into())) };
        let local = self.time.clock().local_now();
        let Some(est) = self.time.estimate(local) else { return Err(Refusal::NoClockEstimate) };
        schedule::deadline_ok(at_us, local + est.offset_us, est.uncertainty_us, settings)
    }

    /// Stops this node's drive (the cycle thread stops within a cycle); `reason` when the node
    /// stops on its own.
    fn stop_drive(&mut self, reason: Option<String>) {
        self.stopped_during_op |= self.busy.is_some();
        // The one stop mechanism: a count nothing can take back (see `CycleHandle::stops`).
        self.cycle.stops.fetch_add(1, Ordering::SeqCst);
        let _ = self.cycle.requests.try_send(CycleRequest::Stop(None));
        if machine::moving(self.state) && reason.is_some() {
            self.stop_reason = reason;
        }
        self.state = NodeState::Stopped;
        if let Some(w) = self.watch.as_mut() {
            w.disarm();
        }
        if let Some(r) = self.recorder.as_mut() {
            r.close();
        }
    }

    fn on_cycle_event(&mut self, event: CycleEvent) {
        match event {
            CycleEvent::Cycle { k, command, counters, state, began_true_us, first_reconfiguration, held_us } => {
                self.counters = counters;
                self.latest_k = k;
                self.began_true_us = self.began_true_us.or(began_true_us);
                if command.is_some_and(|c| !c.align) && self.state == NodeState::Aligned {
                    self.state = NodeState::Driving;
                }
                let Ok(own) = wire::decode::<RobotState>(state.bytes(), "own state") else { return };
                self.check_wheel_modes(&own);
                if self.wheels.len() == own.wheels.len() {
                    self.wheels.copy_from_slice(&own.wheels);
                } else {
                    self.wheels.clone_from(&own.wheels);
                }
                if let Some((k, requested, executed)) = first_reconfiguration {
                    if let Some(r) = self.recorder.as_mut() {
                        r.event(format!(
                            "cycle {k}: ξ_m ({:.3}, {:.3}, {:.3}) is not in B_m; executing ({:.3}, {:.3}, {:.3}); later ones are counted",
                            requested[0], requested[1], requested[2], executed[0], executed[1], executed[2]
                        ));
                    }
                }
                if let Some(r) = self.recorder.as_mut() {
                    if let Some(c) = command {
                        r.command(c);
                    }
                    let fused = r.state(own);
                    self.forward_odometry(fused);
                }
                let second = self.settings.as_ref().map_or(50, |s| (1_000_000 / s.cycle_us.max(1)).max(1) as u64);
                if k % second == 0 && self.state == NodeState::Driving {
                    self.publish_lease();
                }
                let cycle_us = self.settings.as_ref().map_or(10_000, |s| s.cycle_us.max(1)) as u64;
                let halt = self.watch.as_mut().and_then(|w| w.on_cycle(k, held_us / cycle_us));
                if let Some(reason) = halt {
                    self.halt(reason);
                }
                if counters.braked && !self.fault_stop.is_empty() {
                    let why = std::mem::take(&mut self.fault_stop).join(", ");
                    self.halt(HaltReason::Fault(why));
                }
            }
            CycleEvent::DriveFaults(list) => self.drive_faults = list,
            CycleEvent::Lease(note) => self.on_lease(note),
            CycleEvent::CycleFailed(fault) => {
                if self.faults.len() < 64 {
                    self.faults.push(fault);
                }
            }
            CycleEvent::Ended { reason } => {
                let moving = machine::moving(self.state);
                if let Some(why) = &reason {
                    tracing::warn!("{}: the drive ended: {why}", self.cfg.robot);
                    self.stop_reason = Some(why.clone());
                }
                self.state = NodeState::Stopped;
                if let Some(w) = self.watch.as_mut() {
                    w.disarm();
                }
                if let Some(r) = self.recorder.as_mut() {
                    if let Some(why) = &reason {
                        r.event(format!("robot '{}': {why}", self.cfg.robot));
                    }
                    r.close();
                }
                // The master's own loop failing must not leave the slaves driving.
                if moving && reason.is_some() && self.cfg.role == Role::Master {
                    self.stop_slaves(None);
                }
            }
        }
    }

    /// The teleop lease changed: recorded (naming every operator involved) and published at
    /// once on `mprd/<fleet>/lease/teleop`, so that a holder whose lease was taken hears of it.
    fn on_lease(&mut self, note: LeaseNote) {
        let text = note.describe();
        tracing::info!("{text}");
        if let Some(r) = self.recorder.as_mut() {
            r.event(text);
        }
        let lease = TeleopLease { holder: note.holder().map(Holder::to_message), change: note.change() };
        self.lease = Some(lease);
        self.publish_lease();
    }

    /// Publishes the teleop lease as last changed (at each change, and once a second while a
    /// teleoperated drive runs, so that a lost sample is made good).
    fn publish_lease(&self) {
        let Some(lease) = &self.lease else { return };
        match Encoded::encode(lease) {
            Ok(payload) => self.cfg.outbox.send(Publication { topic: Topic::Lease, payload }),
            Err(e) => tracing::warn!("cannot encode the teleop lease: {e}"),
        }
    }

    /// Hands the newest fused pose to the cycle thread (the tracker's feedback) and publishes
    /// every newly closed cycle's odometry on `mprd/<fleet>/odom`.
    fn forward_odometry(&mut self, fused: Option<(u64, Pose2)>) {
        if let Some((k, _)) = fused {
            self.check_joins(k);
        }
        let Some(r) = self.recorder.as_mut() else { return };
        if let Some((k, pose)) = fused {
            if r.robot_poses().is_empty() {
                let _ = self.cycle.inbox.try_send(Inbound::Odometry { lane: 0, k, pose });
            } else {
                // Every robot's own, and the formation's in the lane after theirs.
                let robots = r.robot_poses();
                for (lane, &p) in robots.iter().enumerate() {
                    let _ = self.cycle.inbox.try_send(Inbound::Odometry { lane, k, pose: p });
                }
                let _ = self.cycle.inbox.try_send(Inbound::Odometry { lane: robots.len(), k, pose });
            }
        }
        for c in r.unpublished() {
            // Robots on their own paths: the formation frame stands at the origin of Σ_I and
            // every robot's frame is its own pose in Σ_I.
            let robots = if c.robot_poses.is_empty() {
                self.robot_poses.clone()
            } else {
                self.robot_poses.iter().zip(&c.robot_poses).map(|((name, _), p)| (name.clone(), *p)).collect()
            };
            let robots_move = !c.robot_poses.is_empty();
            let odometry = FormationOdometry {
                k: c.k,
                t_us: c.t_us,
                align: c.align,
                pose: if robots_move { [0.0; 3] } else { c.pose },
                twist: if robots_move { [0.0; 3] } else { c.twist },
                robots,
                robots_move,
            };
            match Encoded::encode(&odometry) {
                Ok(payload) => self.cfg.outbox.send(Publication { topic: Topic::Odom, payload }),
                Err(e) => tracing::warn!("cannot encode the odometry of cycle {}: {e}", c.k),
            }
        }
        r.persist_if_due();
    }

    /// A join is due once the cycle its check names has closed: every robot's pose on its own
    /// odometry against its place in the formation, within the tolerance, or the drive stops
    /// naming the robot and by how much. The formation's odometry then starts where the robots
    /// stand (their places, as the odometry has them).
    fn check_joins(&mut self, closed: u64) {
        let (Some(note), Some(start)) = (self.own_paths.clone(), self.start_k) else { return };
        let Some(join) = note.joins.get(self.joins_checked) else { return };
        if closed < start + join.check_at {
            return;
        }
        self.joins_checked += 1;
        let (Some(r), Some(fleet)) = (self.recorder.as_mut(), self.cfg.fleet_def.clone()) else { return };
        let (worst, formation) = super::phases::join_check(r.robot_poses(), join, &fleet);
        r.set_formation_pose(formation);
        let name = fleet.robots.get(worst.1).map_or("?", |r| r.name.as_str()).to_string();
        let (phase, off_mm, tolerance_mm) = (join.phase, worst.0 * 1e3, note.dock_tolerance_m * 1e3);
        if worst.0 <= note.dock_tolerance_m {
            r.event(format!(
                "join for phase {phase}: every robot within {off_mm:.2} mm of its place in the formation (farthest: '{name}'; tolerance {tolerance_mm:.2} mm)"
            ));
        } else {
            self.halt(HaltReason::Join(format!(
                "join for phase {phase}: robot '{name}' stands {off_mm:.2} mm from its place in the formation (tolerance {tolerance_mm:.2} mm)"
            )));
        }
    }

    fn on_robot_state(&mut self, s: RobotState) {
        if s.robot == self.cfg.robot {
            return;
        }
        self.check_wheel_modes(&s);
        let halt = self.watch.as_mut().and_then(|w| w.on_state(&s.robot, s.k, s.rows_behind));
        if let Some(r) = self.recorder.as_mut() {
            let fused = r.state(s);
            self.forward_odometry(fused);
        }
        if let Some(reason) = halt {
            self.halt(reason);
        }
    }

    /// A robot's state may report a wheel in a new mode (a drive fault its robot classified):
    /// the master decides at once whether the drive continues inside the new B_m or brakes, and
    /// tells the planner (SPEC §3 fault modes, online).
    fn check_wheel_modes(&mut self, state: &RobotState) {
        if !machine::moving(self.state) {
            return;
        }
        let (Some(monitor), Some(settings)) = (self.fault_monitor.as_mut(), self.settings.as_ref()) else { return };
        let dt = settings.cycle_us as f64 * 1e-6;
        let drive_s = self.start_k.filter(|&s| self.latest_k >= s).map(|s| (self.latest_k - s) as f64 * dt);
        for d in monitor.observe(state, self.latest_k, drive_s) {
            tracing::warn!("{}", d.event.reason);
            if matches!(d.response, FaultResponse::Brake) {
                // Every wheel that fails before the formation stands is named in the one stop.
                let e = &d.event;
                self.fault_stop.push(format!("robot '{}' wheel {} is {}", e.robot, e.wheel, e.mode.name()));
            }
            if self.cycle.requests.try_send(CycleRequest::Fault(d.response)).is_err() {
                // The planner must hear it: without it the formation would fight the wheel.
                self.halt(HaltReason::Fault(format!("{} (the cycle thread did not take it)", d.event.reason)));
            }
            if let Some(r) = self.recorder.as_mut() {
                r.event(d.event.reason.clone());
                r.fault_event(d.event);
            }
        }
    }

    fn on_liveliness(&mut self, robot: String, alive: bool) {
        if robot == self.cfg.robot {
            return;
        }
        let in_fleet = self.cfg.fleet_def.as_ref().is_none_or(|f| f.robots.iter().any(|r| r.name == robot));
        if !in_fleet {
            return;
        }
        if let Some(r) = self.recorder.as_mut() {
            r.event(format!("robot '{robot}' {}", if alive { "joined" } else { "left" }));
        }
        if alive {
            return;
        }
        match self.cfg.role {
            Role::Master => {
                let halt = self.watch.as_mut().and_then(|w| w.left(&robot));
                if let Some(reason) = halt {
                    self.halt(reason);
                }
            }
            Role::Slave if machine::moving(self.state) => {
                let why = format!("robot '{robot}' left while {}: wheels stopped", self.state.name());
                tracing::warn!("{}: {why}", self.cfg.robot);
                self.stop_drive(Some(why));
            }
            Role::Slave => {}
        }
    }

    /// The master stops the moving formation for `reason`.
    fn halt(&mut self, reason: HaltReason) {
        if !machine::moving(self.state) {
            return;
        }
        let text = format!("{reason}: stopping the formation");
        tracing::warn!("{text}");
        if let Some(r) = self.recorder.as_mut() {
            r.event(text.clone());
        }
        self.stop_drive(Some(text));
        let gone = match reason {
            HaltReason::Left(robot) => Some(robot),
            _ => None,
        };
        self.stop_slaves(gone);
    }

    /// Asks every slave (but `except`) to stop, in a task of its own.
    fn stop_slaves(&self, except: Option<String>) {
        let session = self.session.clone();
        let fleet = self.cfg.fleet.clone();
        let slaves: Vec<String> = self.slaves().into_iter().filter(|s| except.as_ref() != Some(s)).collect();
        tokio::spawn(async move {
            let asks = slaves.iter().map(|s| {
                let key = keys::node_command(&fleet, s);
                let session = session.clone();
                async move { ask(&session, &key, &Command::Stop).await }
            });
            futures_join_all(asks).await;
        });
    }

    fn slaves(&self) -> Vec<String> {
        self.cfg
            .fleet_def
            .as_ref()
            .map(|f| f.robots.iter().skip(1).map(|r| r.name.clone()).collect())
            .unwrap_or_default()
    }

    /// The master's handling of a host command: itself, then (in a task) every slave.
    fn master_command(&mut self, command: Command, query: Query) {
        let Some(fleet) = self.cfg.fleet_def.clone() else {
            return Self::answer(query, &self.refuse(Refusal::Failed("no fleet".into())));
        };
        if let Some(running) = self.fanning_out.filter(|_| !matches!(command, Command::Stop | Command::Status)) {
            return Self::answer(query, &self.refuse(Refusal::Busy { running: running.into() }));
        }
        // Time-triggered commands get their master time here.
        let now = self.time.master_now().unwrap_or(0.0).max(0.0) as u64;
        let schedule = Schedule::of(self.settings.as_ref());
        let command = match command {
            Command::Align { .. } => Command::Align { at_us: schedule.align_at(now) },
            Command::Start { .. } => match (self.align_at_us, &self.settings) {
                (Some(a), Some(s)) => {
                    let min_cycles = (s.align_cycles as u64).max(self.align_cycles_needed);
                    Command::Start { at_us: schedule.start_at(now, a, min_cycles) }
                }
                _ => command,
            },
            other => other,
        };
        // Every node samples the same plan: its speed profile bound to this fleet's steering.
        let command = match command {
            Command::Settings { settings, pose } => Command::Settings { settings: settings.for_fleet(&fleet), pose },
            other => other,
        };
        let own = match &command {
            Command::Settings { settings, .. } => {
                let pose = fleet.robots[0].pose;
                self.local(Command::Settings { settings: settings.clone(), pose: [pose.x, pose.y, pose.theta] })
            }
            c => self.local(c.clone()),
        };
        if let Local::Now(r) = &own {
            if !r.ok() && !matches!(command, Command::Stop | Command::Status) {
                return Self::answer(query, r);
            }
        }
        if !matches!(command, Command::Status) {
            self.fanning_out = Some(command.name());
        }
        let own_first = matches!(command, Command::Settings { .. });
        let session = self.session.clone();
        let events = self.events.clone();
        let fleet_name = self.cfg.fleet.clone();
        let robot = self.cfg.robot.clone();
        let forwarded = self.forwarded.clone();
        tokio::spawn(async move {
            let asks = fleet.robots.iter().skip(1).map(|r| {
                let c = match &command {
                    // Asked once the master's own settings are installed: robots on their own
                    // paths get the planned drive's length.
                    Command::Settings { settings, .. } => Command::Settings {
                        settings: forwarded.lock().ok().and_then(|f| f.clone()).unwrap_or_else(|| settings.clone()),
                        pose: [r.pose.x, r.pose.y, r.pose.theta],
                    },
                    c => c.clone(),
                };
                let (session, key, name) = (session.clone(), keys::node_command(&fleet_name, &r.name), r.name.clone());
                // The host waits STATUS_TIMEOUT for the master's status answer: a silent slave
                // must not make the master miss it.
                let timeout = if matches!(c, Command::Status) { STATUS_TIMEOUT / 2 } else { SLAVE_TIMEOUT };
                async move {
                    ask_within(&session, &key, &c, timeout).await.unwrap_or_else(|e| {
                        Reply::new(
                            &name,
                            NodeState::Idle,
                            Outcome::Refused(Refusal::NoAnswer(format!(
                                "robot '{name}': no answer to {}: {e}",
                                c.name()
                            ))),
                        )
                    })
                }
            });
            let own = async move {
                match own {
                    Local::Now(r) => r,
                    Local::Later(rx) => rx.await.unwrap_or_else(|_| {
                        Reply::new(&robot, NodeState::Stopped, Outcome::Refused(Refusal::Failed("node ended".into())))
                    }),
                }
            };
            let (own, robots) = if own_first {
                // Settings the master refuses reach no slave.
                let own = own.await;
                let robots = if own.ok() { futures_join_all(asks).await } else { Vec::new() };
                (own, robots)
            } else {
                tokio::join!(own, futures_join_all(asks))
            };
            let _ =
                events.send(Event::FanoutDone { command: Box::new(command), own: Box::new(own), robots, query }).await;
        });
    }

    fn on_fanout_done(&mut self, command: Command, mut own: Reply, robots: Vec<Reply>, query: Query) {
        if !matches!(command, Command::Status) {
            self.fanning_out = None;
        }
        let mut verdict = fanout::verdict(&command, own.ok(), &robots);
        if matches!(command, Command::Init) && verdict == Verdict::Done {
            match self.formation_spaces(&own, &robots) {
                Ok(text) => {
                    if let Outcome::Done(t) = &mut own.outcome {
                        *t = format!("{t}; {text}");
                    }
                }
                Err(why) => {
                    own.outcome = Outcome::Refused(Refusal::Failed(format!("init: {why}")));
                    verdict = Verdict::RefusedHere;
                }
            }
        }
        match verdict {
            Verdict::Done | Verdict::RefusedHere => {}
            Verdict::StopEveryone => {
                self.stop_drive(None);
                self.stop_slaves(None);
                own.outcome = Outcome::Refused(Refusal::RefusedByRobot { command: command.name().into() });
            }
            Verdict::FailedOnARobot => {
                own.outcome = Outcome::Refused(Refusal::Failed(format!("{} failed on a robot", command.name())));
            }
        }
        own.state = self.state;
        own.robots = robots;
        Self::answer(query, &own);
    }

    /// B_m from the motion spaces every robot reported at init ([`spaces::reported_formation`]),
    /// handed to the planner; its description for the reply.
    fn formation_spaces(&mut self, own: &Reply, robots: &[Reply]) -> Result<String, String> {
        let Some(fleet) = self.cfg.fleet_def.clone() else { return Ok(String::new()) };
        let formation = spaces::reported_formation(&fleet, std::iter::once(own).chain(robots))?;
        let length = self.settings.as_ref().map_or(DEFAULT_CHARACTERISTIC_LENGTH, |s| s.characteristic_length);
        let space = CommandSpace::new(formation.spaces.b, DEFAULT_TOLERANCE, length);
        if self.cycle.requests.try_send(CycleRequest::CommandSpace(Box::new(space))).is_err() {
            return Err("the cycle thread did not take B_m".into());
        }
        Ok(format!(
            "B_m has dimension {}: {}",
            formation.spaces.b.dim(),
            mprd_common::describe::describe(&formation.spaces.b, &mprd_common::describe::FORMATION_FRAME)
        ))
    }
}

/// The planned path of `settings` (empty without a path), at most [`MAX_PLAN_POSES`] poses;
/// for robots on their own paths, every robot's (`own_paths`), at most that many in all.
fn planned_path(settings: Option<&Settings>, own_paths: Option<&IndependentNote>) -> PlannedPath {
    let Some(settings) = settings else { return PlannedPath::default() };
    let none = PlannedPath { cycle_us: settings.cycle_us, poses: Vec::new(), own_paths: None };
    if let Some(note) = own_paths {
        let total: usize = note.poses.iter().map(|(_, p)| p.len()).sum();
        let stride = total.div_ceil(MAX_PLAN_POSES).max(1);
        let robots = note
            .poses
            .iter()
            .map(|(name, poses)| (name.clone(), poses.iter().step_by(stride).map(|p| [p.x, p.y, p.theta]).collect()))
            .collect();
        return PlannedPath {
            cycle_us: settings.cycle_us.saturating_mul(stride as u32),
            poses: Vec::new(),
            own_paths: Some(OwnPathsPlan {
                clearance_m: note.clearance_m,
                min_gap_m: note.min_gap_m.is_finite().then_some(note.min_gap_m),
                makespan_s: note.makespan_s,
                longest_alone_s: note.longest_alone_s,
                plan_ms: note.plan_ms,
                robots,
                phases: note
                    .spans
                    .iter()
                    .map(|p| PlannedPhase { coupled: p.coupled, from: p.from, to: p.to })
                    .collect(),
                joins: note
                    .joins
                    .iter()
                    .map(|j| PlannedJoin {
                        phase: j.phase,
                        check_at: j.check_at,
                        places: j.places.iter().map(|p| [p.x, p.y, p.theta]).collect(),
                        cell_contacts: j.cells.as_ref().map(|c| c.contacts as u32),
                        cell_wheel_error_m: j.cells.as_ref().map(|c| c.wheel_error_max_m),
                    })
                    .collect(),
                dock_tolerance_m: note.dock_tolerance_m,
                dock_approach_m: note.dock_approach_m,
            }),
        };
    }
    let Some(plan) = settings.plan() else { return none };
    let Ok(path) = plan.profiled() else { return none };
    let poses = mprd_common::tracking::PlannedPoses::of_path(path, settings.cycle_us as f64 * 1e-6);
    let stride = poses.len().div_ceil(MAX_PLAN_POSES).max(1);
    PlannedPath {
        cycle_us: settings.cycle_us.saturating_mul(stride as u32),
        poses: (0..poses.len()).step_by(stride).map(|k| poses.get(k)).map(|p| [p.x, p.y, p.theta]).collect(),
        own_paths: None,
    }
}

/// Clears its flag when dropped: a query's "in flight" mark ends however its task ends.
/// One source's share of the actor's bounded event queue: at most `limit` of its events wait
/// at once, so that a flood from one source (queries from a peer, liveliness tokens) cannot
/// crowd out the others (robot states, commands, the cycle's reports). What is over the share is
/// dropped at once, with a rate-limited warning that counts.
#[derive(Clone)]
pub struct Share {
    waiting: Arc<AtomicUsize>,
    limit: usize,
    what: &'static str,
    warn: Arc<crate::quiet::RateLimited>,
}

/// A taken place of a [`Share`]; given back when dropped (after the event was handled, or
/// with it when it could not be queued).
#[derive(Debug)]
pub struct Slot(Arc<AtomicUsize>);

impl Drop for Slot {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::SeqCst);
    }
}

impl Share {
    /// A share of `limit` waiting events for the source `what` (for the warning).
    pub fn new(what: &'static str, limit: usize) -> Share {
        Share { waiting: Arc::default(), limit, what, warn: Arc::default() }
    }

    /// Queues `event` without waiting if the share has room (and the queue too); else drops it.
    pub fn post(&self, events: &mpsc::Sender<Event>, event: Event) -> bool {
        if self.waiting.fetch_add(1, Ordering::SeqCst) >= self.limit {
            self.waiting.fetch_sub(1, Ordering::SeqCst);
            self.warn.warn(|| format!("{} waiting already: one more dropped", self.what));
            return false;
        }
        let slot = Slot(self.waiting.clone());
        if events.try_send(Event::Shared(Box::new(event), slot)).is_err() {
            self.warn.warn(|| format!("the node's event queue is full: {} dropped", self.what));
            return false;
        }
        true
    }

    /// How many of its events wait now.
    pub fn waiting(&self) -> usize {
        self.waiting.load(Ordering::SeqCst)
    }
}

struct ClearOnDrop(Arc<AtomicBool>);

impl Drop for ClearOnDrop {
    fn drop(&mut self) {
        self.0.store(false, Ordering::SeqCst);
    }
}

/// Runs futures concurrently and collects their outputs in order (tasks on the runtime).
async fn futures_join_all<F, T>(futures: impl IntoIterator<Item = F>) -> Vec<T>
where
    F: std::future::Future<Output = T> + Send + 'static,
    T: Send + 'static,
{
    let handles: Vec<_> = futures.into_iter().map(tokio::spawn).collect();
    let mut out = Vec::with_capacity(handles.len());
    for h in handles {
        if let Ok(v) = h.await {
            out.push(v);
        }
    }
    out
}

/// Answers `query` with `value` in the wire format under `key`, from a task of its own (the
/// actor never waits on the network).
/// Answers `query` with `value`, from a task: congestion control `Drop`, so that a querier that
/// stopped reading loses the reply (it may ask again) instead of holding a thread of the node.
fn reply_with<T: wire::Message>(query: Query, key: String, value: &T) {
    match wire::encode(value) {
        Ok(bytes) => {
            tokio::spawn(async move {
                let _ = query.reply(key, bytes).encoding(wire::encoding::<T>()).express(true).await;
            });
        }
        Err(e) => tracing::error!("cannot encode a {} reply: {e}", T::NAME),
    }
}

/// Answers `query` with a large `value` (the drive data, the planned path) on the calling
/// blocking thread, never on the runtime's workers: it must arrive whole, so it waits for room
/// (congestion control `Block`), and a querier that does not take it within Zenoh's
/// `wait_before_close` ([`crate::session::BLOCK_BEFORE_CLOSE_US`]) is cut off.
fn reply_large_blocking<T: wire::Message>(query: Query, key: String, value: &T) {
    use zenoh::Wait;
    match wire::encode(value) {
        Ok(bytes) => {
            let _ = query.reply(key, bytes).encoding(wire::encoding::<T>()).wait();
        }
        Err(e) => tracing::error!("cannot encode a {} reply: {e}", T::NAME),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_flooding_source_gets_its_share_and_no_more() {
        let (tx, mut rx) = mpsc::channel(100);
        let liveliness = Share::new("liveliness changes", 4);
        let event = || Event::Liveliness { robot: "ghost".into(), alive: true };
        let posted = (0..1000).filter(|_| liveliness.post(&tx, event())).count();
        assert_eq!((posted, liveliness.waiting()), (4, 4));
        // The queue still has room for everyone else.
        assert!(tx.try_send(Event::Shutdown).is_ok());
        // Handled (dropped after handling): the share is free again.
        while let Ok(e) = rx.try_recv() {
            drop(e);
        }
        assert_eq!(liveliness.waiting(), 0);
        assert!(liveliness.post(&tx, event()));
    }
}
