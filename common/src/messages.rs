//! Messages between mprd nodes (host, master, slaves). Plain serde types; the node crate puts
//! them on the wire behind a schema version. Times are µs of the master clock unless a field
//! says otherwise; twists are (ẋ m/s, ẏ m/s, θ̇ rad/s).

use serde::{Deserialize, Serialize};

/// A node's role.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Leads the formation.
    Master,
    /// Follows the master.
    Slave,
}

/// The command state machine of every node (SPEC §2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(rename_all = "snake_case")]
pub enum NodeState {
    /// Started, no settings.
    Idle,
    /// Settings saved.
    Configured,
    /// Drives parameterised, clocks locked, motion spaces known.
    Initialised,
    /// Steering referenced.
    Referenced,
    /// Wheels pre-steered at the start orientation.
    Aligned,
    /// Executing the path.
    Driving,
    /// Stopped (the path ended or `stop` was given).
    Stopped,
}

impl NodeState {
    /// The name as in the state machine.
    pub fn name(self) -> &'static str {
        match self {
            NodeState::Idle => "idle",
            NodeState::Configured => "configured",
            NodeState::Initialised => "initialised",
            NodeState::Referenced => "referenced",
            NodeState::Aligned => "aligned",
            NodeState::Driving => "driving",
            NodeState::Stopped => "stopped",
        }
    }
}

/// One piece of a formation trajectory: ξ_m (at p0,m in Σ_R,m) held for `cycles` cycles.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct Segment {
    /// ξ_m (ẋ, ẏ, θ̇).
    pub xi: [f64; 3],
    /// Number of cycles.
    pub cycles: u32,
}

/// A planned path for the formation centre p0,m (SPEC §7): the master samples it every cycle
/// and tracks it with the chosen law.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct PlanSettings {
    /// Start pose [x m, y m, heading rad] of the path in Σ_I.
    pub start: [f64; 3],
    /// Path pieces.
    pub pieces: Vec<crate::path::Piece>,
    /// Travel speed (m/s).
    pub speed: f64,
    /// Acceleration limit (m/s²).
    pub accel: f64,
    /// Deceleration limit (m/s²).
    pub decel: f64,
    /// How θ follows the path.
    pub mode: crate::path::DriveMode,
    /// The tracking law.
    pub tracking: crate::tracking::TrackingMethod,
    /// Heading (rad, Σ_I) at which the formation stands before *align*; `None`: already at the
    /// start heading. Align turns it to the start heading of the drive mode.
    pub initial_heading: Option<f64>,
    /// The formation's steered wheels, whose steering limits the speed along the path. The
    /// master fills them in from its fleet before it configures anyone, so every node samples
    /// the same plan.
    #[serde(default)]
    pub steering: Vec<crate::path::SteeringLimit>,
}

impl PlanSettings {
    /// The path, checked.
    pub fn path(&self) -> Result<crate::path::Path, String> {
        let [x, y, t] = self.start;
        crate::path::Path::new(
            crate::twist::Pose2::new(x, y, t),
            self.pieces.clone(),
            self.speed,
            self.accel,
            self.decel,
        )?
        .with_steering(&self.steering)
    }

    /// The path with its speed profile for this drive's mode, checked.
    pub fn profiled(&self) -> Result<crate::path::ProfiledPath, String> {
        Ok(crate::path::ProfiledPath::new(self.path()?, self.mode))
    }
}

/// Commands kept for the cycles ahead on every node (a ring indexed by the cycle number).
pub const COMMAND_RING: usize = 64;
/// The most cycles ahead the master may publish ξ_m: every command from the cycle executing now
/// to the newest one published must fit the ring at once, with room for late arrivals.
pub const MAX_LOOKAHEAD: u32 = (COMMAND_RING / 2) as u32;
/// The most steered wheels a plan's speed profile considers (`PlanSettings::steering`).
pub const MAX_STEERED_WHEELS: usize = 64;
/// The most poses a [`PlannedPath`] reply holds (a longer plan is sent every n-th cycle).
pub const MAX_PLAN_POSES: usize = 100_000;
/// The most segments of constant ξ_m one drive may have (each is checked against every wheel).
pub const MAX_SEGMENTS: usize = 100_000;
/// The most cycles one drive may have (a path, segments or align): about 11.6 days at 1 ms.
pub const MAX_DRIVE_CYCLES: u64 = 1_000_000_000;

/// Where a drive's ξ_m come from: exactly one source, so that contradictory settings cannot be
/// represented.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub enum CommandSource {
    /// Constant-ξ_m segments, one after the other.
    Segments(Vec<Segment>),
    /// A planned path with tracking.
    Path(PlanSettings),
    /// Teleoperation: ξ_m comes from [`TeleopCommand`]s.
    Teleop(TeleopSettings),
    /// Robots on their own paths (SPEC §1 "coupled or not"): each robot tracks its own path,
    /// coordinated in time by the master so that no two footprints come closer than the
    /// clearance.
    Independent(IndependentSettings),
    /// A sequence of phases (SPEC §1: reconfiguration during the work): robots on their own
    /// paths that join into the fleet's formation, drive coupled, and part again.
    Phases(PhasedSettings),
}

/// One phase of a [`PhasedSettings`] drive.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub enum Phase {
    /// Every robot on its own path (fleet order once the master has them).
    Own(Vec<RobotPath>),
    /// The robots as the fleet file's formation, on one path of p0,m.
    Coupled(PlanSettings),
}

/// A drive of phases: robots drive to their places, join, drive coupled, part.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct PhasedSettings {
    /// The least gap (m) between two robots' footprints in the phases on their own paths.
    pub clearance: f64,
    /// How far (m) a robot may stand from its place in the formation when it joins.
    pub dock_tolerance: f64,
    /// Robots that join may come closer than the clearance to each other once both are this
    /// close (m, along their paths) to their places; robots that part, until they are this far.
    pub dock_approach: f64,
    /// The phases, in order (at least one; two coupled phases are never next to each other).
    pub phases: Vec<Phase>,
    /// Cycles of the planned drive, from its start: 0 until the master has planned it.
    pub cycles: u64,
}

/// The default join tolerance (m).
pub const DEFAULT_DOCK_TOLERANCE: f64 = 0.005;
/// The default contact approach distance (m).
pub const DEFAULT_DOCK_APPROACH: f64 = 0.3;
/// The most phases a drive may have.
pub const MAX_PHASES: usize = 64;

/// One robot's own path in a drive of robots on their own paths.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct RobotPath {
    /// The robot (a name of the fleet).
    pub robot: String,
    /// Its path, its start being the robot's start pose in Σ_I; its steering limits are the
    /// robot's own wheels (the master fills them in).
    pub plan: PlanSettings,
    /// In a phase after the first: the path begins where the robot's plan puts it when the
    /// phase begins, at this heading (rad, Σ_I), and `plan.start` is not used until the master
    /// has put that pose there (and this to `None`) in the settings it forwards.
    pub heading: Option<f64>,
}

/// A drive of robots on their own paths.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct IndependentSettings {
    /// The least gap (m) between two robots' footprints, at every instant.
    pub clearance: f64,
    /// Every robot's path, in the fleet's order (the order of [`XiWindow::robots`]).
    pub robots: Vec<RobotPath>,
    /// Cycles of the coordinated drive (its makespan): 0 until the master has planned it; the
    /// master sets it in the settings it forwards to the slaves.
    pub cycles: u64,
}

/// The largest clearance settings may ask for (m).
pub const MAX_CLEARANCE: f64 = 10.0;
/// The most robots a drive of robots on their own paths may have.
pub const MAX_INDEPENDENT_ROBOTS: usize = 64;

/// The drive settings (SPEC §2 "save settings").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct Settings {
    /// Cycle time T_d (µs): a multiple of 400 µs, at most 102 400 µs.
    pub cycle_us: u32,
    /// How many cycles ahead of its execution time the master publishes ξ_m (1 to
    /// [`MAX_LOOKAHEAD`]).
    pub lookahead: u32,
    /// How far ahead (µs) the master schedules time-triggered commands.
    pub schedule_lead_us: u32,
    /// Largest clock uncertainty (µs) with which a node accepts a time-triggered command.
    pub max_uncertainty_us: f64,
    /// Cycles of pre-steering between align and start.
    pub align_cycles: u32,
    /// Where ξ_m comes from.
    pub source: CommandSource,
    /// The master stops the formation when a robot has lost more than this many cycles of
    /// motion in the drive (its drives held or replayed table rows, e.g. because its node was not
    /// run in time): it no longer stands where the formation needs it. 0: never.
    pub max_rows_behind: u32,
    /// During align and the drive, the master stops the formation when a robot's state has been
    /// missing for more than this many cycles, and a slave stops its wheels when ξ_m has been
    /// missing for more than this many cycles (at least 1).
    pub state_timeout_cycles: u32,
    /// Position-table rows every driver writes ahead of the row its drives read next (0 to
    /// [`MAX_LEAD_ROWS`]): each is one cycle of tolerance for a late cycle and one cycle of delay,
    /// which the tracking law models. Every robot of a formation uses the same.
    pub lead_rows: u32,
    /// The formation speed limit (m/s): no plan may move p0,m or any wheel's contact point
    /// faster (besides every wheel's own wheel-speed limit from its model).
    pub max_speed: f64,
    /// Characteristic length L (m) that weighs rotation against translation when ξ_m is
    /// compared with or projected onto B_m, in the metric diag(1, 1, L²) (SPEC §3).
    pub characteristic_length: f64,
    /// Consumer time (ms) every drive is given for its node's CANopen heartbeat (object
    /// 0x1016): a drive that hears none for longer quick-stops on its own. 0: three cycles and
    /// at least 30 ms ([`default_heartbeat_consumer_ms`]); else at least that, at most 65 535.
    pub heartbeat_consumer_ms: u32,
    /// Cycles from the cycle a command is issued for to its effect in the wheels of every robot
    /// of the formation: the slowest robot's (its drives' profile and the lead rows). The master
    /// sets it from its fleet ([`Settings::for_fleet`]) in the settings it forwards, plans with
    /// it, and every robot's driver holds its faster axes back to it, so that the formation moves
    /// in step. 0: not set (a node then uses its own robot's).
    pub drive_lag_cycles: u32,
}

/// The largest formation drive lag (cycles) settings may give: position-time tables with the
/// most lead rows.
pub const MAX_DRIVE_LAG_CYCLES: u32 = crate::timing::INTERPOLATION_LAG_CYCLES + MAX_LEAD_ROWS;

/// The heartbeat consumer time (ms) for cycle time `cycle_us` (µs) when the settings give none:
/// three cycles, and at least 30 ms.
pub fn default_heartbeat_consumer_ms(cycle_us: u32) -> u32 {
    (3 * cycle_us as u64).div_ceil(1000).max(30) as u32
}

impl Settings {
    /// The drives' heartbeat consumer time (ms) these settings give, or their default.
    pub fn heartbeat_consumer_ms(&self) -> u32 {
        match self.heartbeat_consumer_ms {
            0 => default_heartbeat_consumer_ms(self.cycle_us),
            ms => ms,
        }
    }

    /// The drive lag (cycles) a robot of model `model` drives with under these settings: the
    /// formation's, and never less than its own ([`crate::model::RobotModel::drive_lag_cycles`]).
    pub fn drive_lag_for(&self, model: &crate::model::RobotModel) -> usize {
        (self.drive_lag_cycles as usize).max(model.drive_lag_cycles(self.lead_rows as u64))
    }
}

impl Default for Settings {
    /// The defaults of every field a settings file may leave out (the one source of them), with
    /// T_d = 20 ms and a single zero segment as placeholders for what a file must give.
    fn default() -> Self {
        Settings {
            cycle_us: 20_000,
            lookahead: 3,
            schedule_lead_us: 300_000,
            max_uncertainty_us: 2000.0,
            align_cycles: 50,
            source: CommandSource::Segments(vec![Segment { xi: [0.0; 3], cycles: 1 }]),
            // Five cycles: 30 mm of formation error at 0.3 m/s and T_d = 20 ms.
            max_rows_behind: 5,
            state_timeout_cycles: 3,
            // One lead row: enough for a node whose cycle runs real-time (README, "Real-time
            // scheduling").
            lead_rows: 1,
            max_speed: DEFAULT_MAX_SPEED,
            characteristic_length: DEFAULT_CHARACTERISTIC_LENGTH,
            heartbeat_consumer_ms: 0,
            drive_lag_cycles: 0,
        }
    }
}

/// The formation speed limit (m/s) of settings that give none.
pub const DEFAULT_MAX_SPEED: f64 = 1.0;
/// The fastest formation speed limit settings may give (m/s).
pub const MAX_SPEED_LIMIT: f64 = 10.0;
/// The characteristic length (m) of settings that give none.
pub const DEFAULT_CHARACTERISTIC_LENGTH: f64 = 0.5;

/// The most lead rows: the 10-row table must hold the rows being interpolated, the lead rows
/// and the guard copy.
pub const MAX_LEAD_ROWS: u32 = 5;

/// Settings that cannot be driven, naming the field.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field}: {reason}")]
pub struct SettingsError {
    /// The field (as in a settings file).
    pub field: &'static str,
    /// What is wrong with it.
    pub reason: String,
}

fn refuse(field: &'static str, reason: impl Into<String>) -> SettingsError {
    SettingsError { field, reason: reason.into() }
}

/// Limits of a teleoperated drive (SPEC §7 "gamepad" mode).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct TeleopSettings {
    /// Largest |ẋ|, |ẏ| (m/s) and |θ̇| (rad/s) of ξ_m.
    pub max: [f64; 3],
    /// Largest change per second of ẋ, ẏ (m/s²) and θ̇ (rad/s²).
    pub accel: [f64; 3],
    /// Without a new teleop command for this long (ms) the formation brakes to a stop.
    pub timeout_ms: u32,
}

/// One operator input of a teleoperated drive (host → master on
/// `mprd/<fleet>/teleop/<operator>`: the key names the operator, and on a secured fleet only
/// that operator's certificate may put there). The master turns the lease holder's newest input
/// into ξ_m of a cycle `lookahead` cycles ahead, so every robot executes it at the same master
/// time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct TeleopCommand {
    /// The operator session (random per `mprd-host teleop` run): sequence numbers count within it.
    pub session: u64,
    /// Sequence number within the session (increasing; older ones of the session are ignored).
    pub seq: u64,
    /// The operator's clock (µs) when the input was read, for latency records.
    pub sent_us: f64,
    /// The wanted ξ_m (ẋ m/s, ẏ m/s, θ̇ rad/s) at p0,m in Σ_R,m.
    pub xi: [f64; 3],
    /// The operator ends the drive (the formation brakes to a stop, then the drive ends).
    pub end: bool,
    /// Take the teleop lease from its holder (`mprd-host teleop --take-over`); the holder is told
    /// at once and the master records both names. Without it, an input from anyone but the
    /// holder is refused until the lease is released (an input with `end`) or expires (no input
    /// for the teleop timeout).
    pub take_over: bool,
}

/// Who holds the teleop lease: an operator (the name from its key, which on a secured fleet is
/// its certificate's) and that operator's session (one `mprd-host teleop` run).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct LeaseHolder {
    /// The operator's name.
    pub operator: String,
    /// The operator's session id.
    pub session: u64,
}

/// What happened to the teleop lease.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(rename_all = "snake_case")]
pub enum LeaseChange {
    /// The holder took a free lease.
    Acquired,
    /// The holder took it over from `from` (`--take-over`).
    TakenOver {
        /// The previous holder.
        from: LeaseHolder,
    },
    /// `from` released it (its input ended the drive).
    Released {
        /// The previous holder.
        from: LeaseHolder,
    },
    /// `from` held it but sent nothing for the teleop timeout.
    Expired {
        /// The previous holder.
        from: LeaseHolder,
    },
    /// `by` sent input while the holder holds it: the input was refused.
    Refused {
        /// Whose input was refused.
        by: LeaseHolder,
    },
}

/// The teleop lease after a change (master → everyone on `mprd/<fleet>/lease/teleop`, at each
/// change and once a second while a teleoperated drive runs).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct TeleopLease {
    /// The holder now, if anyone holds it.
    pub holder: Option<LeaseHolder>,
    /// The latest change.
    pub change: LeaseChange,
}

impl Settings {
    /// The constant-ξ_m segments, if that is the source.
    pub fn segments(&self) -> Option<&[Segment]> {
        match &self.source {
            CommandSource::Segments(s) => Some(s),
            _ => None,
        }
    }

    /// The planned path, if that is the source.
    pub fn plan(&self) -> Option<&PlanSettings> {
        match &self.source {
            CommandSource::Path(p) => Some(p),
            _ => None,
        }
    }

    /// The robots' own paths, if that is the source.
    pub fn independent(&self) -> Option<&IndependentSettings> {
        match &self.source {
            CommandSource::Independent(i) => Some(i),
            _ => None,
        }
    }

    /// Robot `name`'s place in every ξ window's robots (robots on their own paths or phases,
    /// fleet order): `None` for a formation's drive or a robot without a path.
    pub fn own_lane(&self, name: &str) -> Option<usize> {
        let robots = match &self.source {
            CommandSource::Independent(i) => &i.robots,
            CommandSource::Phases(p) => p.phases.iter().find_map(|ph| match ph {
                Phase::Own(robots) => Some(robots),
                Phase::Coupled(_) => None,
            })?,
            _ => return None,
        };
        robots.iter().position(|r| r.robot == name)
    }

    /// Robot `name`'s settings as a formation of that robot alone: its own path as the source
    /// (`None` if these settings are not of robots on their own paths, or it has none).
    pub fn for_robot(&self, name: &str) -> Option<Settings> {
        let plan = self.independent()?.robots.iter().find(|r| r.robot == name)?.plan.clone();
        Some(Settings { source: CommandSource::Path(plan), ..self.clone() })
    }

    /// The teleop limits, if that is the source.
    pub fn teleop(&self) -> Option<&TeleopSettings> {
        match &self.source {
            CommandSource::Teleop(t) => Some(t),
            _ => None,
        }
    }

    /// The settings with a path's speed profile bound to the steering of `fleet`'s wheels
    /// ([`PlanSettings::steering`]); other sources are unchanged.
    pub fn for_fleet(mut self, fleet: &crate::fleet::Fleet) -> Settings {
        match &mut self.source {
            CommandSource::Path(plan) => plan.steering = fleet.steering_limits(),
            CommandSource::Independent(ind) => {
                for r in &mut ind.robots {
                    if let Some(member) = fleet.robots.iter().find(|m| m.name == r.robot) {
                        let alone = crate::fleet::Fleet::alone(member);
                        r.plan.steering = alone.steering_limits();
                    }
                }
                // The fleet's order: the order of every ξ window's robots.
                ind.robots.sort_by_key(|r| fleet.robots.iter().position(|m| m.name == r.robot));
            }
            CommandSource::Phases(p) => {
                let steering = fleet.steering_limits();
                for phase in &mut p.phases {
                    match phase {
                        Phase::Coupled(plan) => plan.steering = steering.clone(),
                        Phase::Own(robots) => {
                            for r in robots.iter_mut() {
                                if let Some(member) = fleet.robots.iter().find(|m| m.name == r.robot) {
                                    r.plan.steering = crate::fleet::Fleet::alone(member).steering_limits();
                                }
                            }
                            robots.sort_by_key(|r| fleet.robots.iter().position(|m| m.name == r.robot));
                        }
                    }
                }
            }
            _ => {}
        }
        let lead = self.lead_rows as u64;
        let slowest = fleet.robots.iter().map(|r| r.model.drive_lag_cycles(lead)).max().unwrap_or(0);
        self.drive_lag_cycles = self.drive_lag_cycles.max(slowest as u32);
        self
    }

    /// ξ_m of cycle `k` of a drive of segments, or `None` past the end (or for another source).
    pub fn xi(&self, k: u64) -> Option<[f64; 3]> {
        let mut left = k;
        for s in self.segments()? {
            if left < s.cycles as u64 {
                return Some(s.xi);
            }
            left -= s.cycles as u64;
        }
        None
    }

    /// Cycles of the drive (`u64::MAX` for a teleoperated drive: it ends when the operator
    /// ends it).
    pub fn drive_cycles(&self) -> u64 {
        match &self.source {
            CommandSource::Teleop(_) => u64::MAX,
            CommandSource::Path(plan) => {
                plan.path().map_or(0, |p| (p.duration(plan.mode) / (self.cycle_us as f64 * 1e-6)).ceil() as u64)
            }
            CommandSource::Segments(s) => s.iter().map(|s| s.cycles as u64).sum(),
            // Before the master planned it: the longest robot's drive alone, a lower bound.
            CommandSource::Independent(ind) if ind.cycles == 0 => ind
                .robots
                .iter()
                .filter_map(|r| r.plan.path().ok().map(|p| p.duration(r.plan.mode)))
                .map(|d| (d / (self.cycle_us as f64 * 1e-6)).ceil() as u64)
                .max()
                .unwrap_or(0),
            CommandSource::Independent(ind) => ind.cycles,
            // Before the master planned it: each phase's longest path alone, a lower bound.
            CommandSource::Phases(p) if p.cycles == 0 => p
                .phases
                .iter()
                .map(|phase| match phase {
                    Phase::Own(robots) => robots
                        .iter()
                        .filter_map(|r| r.plan.path().ok().map(|p| p.duration(r.plan.mode)))
                        .fold(0.0, f64::max),
                    Phase::Coupled(plan) => plan.path().map_or(0.0, |p| p.duration(plan.mode)),
                })
                .map(|d| (d / (self.cycle_us as f64 * 1e-6)).ceil() as u64)
                .sum(),
            CommandSource::Phases(p) => p.cycles,
        }
    }

    /// Whether command `c` may end the drive (its `last` flag): a planned drive (segments, a
    /// path) ends only at its last cycle, counted from the start cycle `start_k`; a teleoperated
    /// drive only standing (the operator's end ramps to zero first). A `last` anywhere else is
    /// not the master's. `drive_cycles` is [`Settings::drive_cycles`], computed once before the
    /// drive: for a path it builds the speed profile, which the cycle loop must not.
    pub fn may_end_at(&self, start_k: Option<u64>, c: &CycleCommand, drive_cycles: u64) -> bool {
        if !c.last || c.align {
            return false;
        }
        match &self.source {
            CommandSource::Teleop(_) => c.xi == [0.0; 3],
            _ => start_k.is_some_and(|s| c.k >= s && (c.k - s).saturating_add(1) >= drive_cycles),
        }
    }

    /// Checks that no motion of the plan asks more of the wheels than `limits` allow (SPEC §3):
    /// every segment, the path at its profile's speed everywhere, teleop's largest inputs.
    /// The refusal names the part of the plan, the wheel and the limit.
    /// A path drive's `path` (with its profile) is walked if given, else built.
    pub fn check_limits(
        &self,
        limits: &crate::limits::FormationLimits,
        path: Option<&crate::path::ProfiledPath>,
    ) -> Result<(), SettingsError> {
        let limits = &limits.with_max_speed(self.max_speed);
        match &self.source {
            CommandSource::Segments(segments) => {
                for (i, seg) in segments.iter().enumerate() {
                    let xi = crate::twist::Twist::new(seg.xi[0], seg.xi[1], seg.xi[2]);
                    if let Err(e) = limits.check(xi) {
                        return Err(refuse(
                            "segment",
                            format!("segment {}: ξ_m {:?} drives {}", i + 1, seg.xi, e.what),
                        ));
                    }
                }
            }
            // Each robot's path is checked against its own wheels, as a formation of one
            // ([`Settings::for_robot`]), by whoever knows them; a phase's likewise.
            CommandSource::Independent(_) | CommandSource::Phases(_) => {}
            CommandSource::Path(plan) => {
                let built;
                let p = match path {
                    Some(p) => p,
                    None => {
                        built = plan.profiled().map_err(|e| refuse("path", e))?;
                        &built
                    }
                };
                let path = &p.path;
                if let Some((s, t, v, e)) = p.first_over_limits(limits) {
                    return Err(refuse(
                        "path",
                        format!("{} at t = {t:.2} s (s = {s:.2} m, {v:.3} m/s) drives {}", path.segment_at(s), e.what),
                    ));
                }
            }
            // Each axis alone must be drivable; where they add up beyond the limits, the master
            // scales the operator's twist down cycle by cycle (its direction kept).
            CommandSource::Teleop(t) => {
                let axes = [[t.max[0], 0.0, 0.0], [0.0, t.max[1], 0.0], [0.0, 0.0, t.max[2]]];
                for (name, [x, y, w]) in ["ẋ", "ẏ", "θ̇"].into_iter().zip(axes) {
                    if let Err(e) = limits.check(crate::twist::Twist::new(x, y, w)) {
                        return Err(refuse("teleop.max", format!("{name} = {} alone drives {}", x + y + w, e.what)));
                    }
                }
            }
        }
        Ok(())
    }

    /// Checks everything a node relies on: the cycle time on the drives' grid, a lookahead that
    /// fits the command ring, positive finite limits, a drive of bounded length, a valid path or
    /// teleop limits. Host and nodes use this one check.
    pub fn validate(&self) -> Result<(), SettingsError> {
        crate::timing::steps_per_row(self.cycle_us as u64).map_err(|e| refuse("cycle_ms", e.to_string()))?;
        if self.lookahead == 0 || self.lookahead > MAX_LOOKAHEAD {
            return Err(refuse(
                "lookahead",
                format!(
                    "{} cycles: must be 1 to {MAX_LOOKAHEAD} (commands are kept in a ring of {COMMAND_RING})",
                    self.lookahead
                ),
            ));
        }
        if self.schedule_lead_us == 0 || self.schedule_lead_us > 60_000_000 {
            return Err(refuse(
                "schedule_lead_ms",
                format!("{} µs: must be above 0 and at most 60 s", self.schedule_lead_us),
            ));
        }
        if !(self.max_uncertainty_us.is_finite() && self.max_uncertainty_us > 0.0) {
            return Err(refuse(
                "max_uncertainty_us",
                format!("{}: must be positive and finite", self.max_uncertainty_us),
            ));
        }
        if self.align_cycles as u64 > MAX_DRIVE_CYCLES {
            return Err(refuse("align_cycles", format!("{}: at most {MAX_DRIVE_CYCLES}", self.align_cycles)));
        }
        if self.state_timeout_cycles == 0 || self.state_timeout_cycles > MAX_LOOKAHEAD {
            return Err(refuse(
                "state_timeout_cycles",
                format!("{}: must be 1 to {MAX_LOOKAHEAD}", self.state_timeout_cycles),
            ));
        }
        if self.lead_rows > MAX_LEAD_ROWS {
            return Err(refuse("lead_rows", format!("{}: must be 0 to {MAX_LEAD_ROWS}", self.lead_rows)));
        }
        if !(self.max_speed.is_finite() && self.max_speed > 0.0 && self.max_speed <= MAX_SPEED_LIMIT) {
            return Err(refuse(
                "max_speed",
                format!("{} m/s: must be above 0 and at most {MAX_SPEED_LIMIT}", self.max_speed),
            ));
        }
        if !(self.characteristic_length.is_finite() && (0.01..=100.0).contains(&self.characteristic_length)) {
            return Err(refuse(
                "characteristic_length",
                format!("{} m: must be from 0.01 to 100", self.characteristic_length),
            ));
        }
        if self.drive_lag_cycles > MAX_DRIVE_LAG_CYCLES {
            return Err(refuse(
                "drive_lag_cycles",
                format!("{}: must be 0 (not set) to {MAX_DRIVE_LAG_CYCLES}", self.drive_lag_cycles),
            ));
        }
        let least = default_heartbeat_consumer_ms(self.cycle_us);
        if self.heartbeat_consumer_ms != 0 && !(least..=u16::MAX as u32).contains(&self.heartbeat_consumer_ms) {
            return Err(refuse(
                "heartbeat_consumer_ms",
                format!(
                    "{}: must be 0 (the default, {least} ms) or {least} to {} (three cycles and at least 30 ms)",
                    self.heartbeat_consumer_ms,
                    u16::MAX
                ),
            ));
        }
        match &self.source {
            CommandSource::Segments(segments) => {
                if segments.is_empty() {
                    return Err(refuse("segment", "a drive of segments needs at least one"));
                }
                if segments.len() > MAX_SEGMENTS {
                    return Err(refuse("segment", format!("{} segments: at most {MAX_SEGMENTS}", segments.len())));
                }
                for (i, s) in segments.iter().enumerate() {
                    if !s.xi.iter().all(|v| v.is_finite()) || s.cycles == 0 {
                        return Err(refuse(
                            "segment",
                            format!("segment {}: xi must be finite and its duration positive", i + 1),
                        ));
                    }
                }
            }
            CommandSource::Path(plan) => {
                if plan.steering.len() > MAX_STEERED_WHEELS {
                    return Err(refuse(
                        "steering",
                        format!("{} wheels: at most {MAX_STEERED_WHEELS}", plan.steering.len()),
                    ));
                }
                plan.path().map_err(|e| refuse("path", e))?;
                if plan.initial_heading.is_some_and(|h| !h.is_finite()) {
                    return Err(refuse("initial_heading", "must be finite"));
                }
            }
            CommandSource::Independent(ind) => {
                if !(ind.clearance.is_finite() && (0.0..=MAX_CLEARANCE).contains(&ind.clearance)) {
                    return Err(refuse(
                        "clearance_m",
                        format!("{} m: must be from 0 to {MAX_CLEARANCE}", ind.clearance),
                    ));
                }
                validate_robot_paths(&ind.robots, "robot")?;
                if ind.robots.iter().any(|r| r.heading.is_some()) {
                    return Err(refuse(
                        "robot",
                        "a path begins at its start: `heading` is for a phase after the first",
                    ));
                }
                if ind.cycles > MAX_DRIVE_CYCLES {
                    return Err(refuse("cycles", format!("{}: at most {MAX_DRIVE_CYCLES}", ind.cycles)));
                }
            }
            CommandSource::Phases(p) => {
                let distance = |v: f64| v.is_finite() && (0.0..=MAX_CLEARANCE).contains(&v);
                if !distance(p.clearance) {
                    return Err(refuse("clearance_m", format!("{} m: must be from 0 to {MAX_CLEARANCE}", p.clearance)));
                }
                if !distance(p.dock_tolerance) {
                    return Err(refuse(
                        "dock_tolerance_m",
                        format!("{} m: must be from 0 to {MAX_CLEARANCE}", p.dock_tolerance),
                    ));
                }
                if !distance(p.dock_approach) {
                    return Err(refuse(
                        "dock_approach_m",
                        format!("{} m: must be from 0 to {MAX_CLEARANCE}", p.dock_approach),
                    ));
                }
                if p.phases.is_empty() || p.phases.len() > MAX_PHASES {
                    return Err(refuse("phase", format!("{} phases: must be 1 to {MAX_PHASES}", p.phases.len())));
                }
                for (i, phase) in p.phases.iter().enumerate() {
                    let named = |e: SettingsError| refuse("phase", format!("phase {}: {e}", i + 1));
                    match phase {
                        Phase::Own(robots) => {
                            validate_robot_paths(robots, "robot").map_err(named)?;
                            if i == 0 && robots.iter().any(|r| r.heading.is_some()) {
                                return Err(named(refuse("heading", "the first phase's paths begin at their start")));
                            }
                        }
                        Phase::Coupled(plan) => {
                            plan.path().map_err(|e| named(refuse("path", e)))?;
                            if plan.steering.len() > MAX_STEERED_WHEELS {
                                return Err(named(refuse("steering", format!("at most {MAX_STEERED_WHEELS} wheels"))));
                            }
                            if i > 0 && plan.initial_heading.is_some() {
                                return Err(named(refuse("initial_heading", "only the first phase turns before it")));
                            }
                            if i > 0 && matches!(p.phases[i - 1], Phase::Coupled(_)) {
                                return Err(named(refuse("coupled", "two coupled phases in a row are one path")));
                            }
                        }
                    }
                }
                if p.cycles > MAX_DRIVE_CYCLES {
                    return Err(refuse("cycles", format!("{}: at most {MAX_DRIVE_CYCLES}", p.cycles)));
                }
            }
            CommandSource::Teleop(t) => {
                let positive = |v: &[f64; 3]| v.iter().all(|x| x.is_finite() && *x > 0.0);
                if !positive(&t.max) {
                    return Err(refuse("teleop.max", format!("{:?}: must be positive and finite", t.max)));
                }
                if !positive(&t.accel) {
                    return Err(refuse("teleop.accel", format!("{:?}: must be positive and finite", t.accel)));
                }
                if t.timeout_ms == 0 || t.timeout_ms > 60_000 {
                    return Err(refuse("teleop.timeout_ms", format!("{}: must be 1 to 60 000", t.timeout_ms)));
                }
            }
        }
        let cycles = self.drive_cycles();
        if self.teleop().is_none() && (cycles == 0 || cycles > MAX_DRIVE_CYCLES) {
            return Err(refuse("path", format!("the drive has {cycles} cycles: must be 1 to {MAX_DRIVE_CYCLES}")));
        }
        Ok(())
    }
}

/// Checks every robot's own path of a phase (or of a drive of robots on their own paths):
/// 1 to [`MAX_INDEPENDENT_ROBOTS`], each robot once, every path valid.
fn validate_robot_paths(robots: &[RobotPath], field: &'static str) -> Result<(), SettingsError> {
    if robots.is_empty() || robots.len() > MAX_INDEPENDENT_ROBOTS {
        return Err(refuse(field, format!("{} robots: must be 1 to {MAX_INDEPENDENT_ROBOTS}", robots.len())));
    }
    for (i, r) in robots.iter().enumerate() {
        if robots[..i].iter().any(|o| o.robot == r.robot) {
            return Err(refuse(field, format!("robot '{}' has two paths", r.robot)));
        }
        let named = |e: SettingsError| refuse(field, format!("robot '{}': {}", r.robot, e));
        if r.plan.steering.len() > MAX_STEERED_WHEELS {
            return Err(named(refuse("steering", format!("at most {MAX_STEERED_WHEELS} wheels"))));
        }
        r.plan.path().map_err(|e| named(refuse("path", e)))?;
        if r.plan.initial_heading.is_some_and(|h| !h.is_finite()) {
            return Err(named(refuse("initial_heading", "must be finite")));
        }
        if r.heading.is_some_and(|h| !h.is_finite()) {
            return Err(named(refuse("heading", "must be finite")));
        }
    }
    Ok(())
}

/// A command to a node (host → master, master → slaves). A handful are sent per drive, so the
/// size of the settings variant costs nothing worth a box.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub enum Command {
    /// Save settings; for a slave, with its pose [x, y, θ] in Σ_R,m.
    Settings {
        /// The settings.
        settings: Settings,
        /// The receiving robot's pose in Σ_R,m.
        pose: [f64; 3],
    },
    /// Parameterise drives, lock clocks, report motion spaces.
    Init,
    /// Reference the steering.
    Reference,
    /// Begin pre-steering at master time `at_us`.
    Align {
        /// Master time (µs) of the first align cycle.
        at_us: u64,
    },
    /// Begin the drive: cycle `first_cycle` (counted from align) is drive cycle 0.
    Start {
        /// Master time (µs) of drive cycle 0.
        at_us: u64,
    },
    /// Stop every motion.
    Stop,
    /// Report status only.
    Status,
}

impl Command {
    /// The command's name.
    pub fn name(&self) -> &'static str {
        match self {
            Command::Settings { .. } => "settings",
            Command::Init => "init",
            Command::Reference => "reference",
            Command::Align { .. } => "align",
            Command::Start { .. } => "start",
            Command::Stop => "stop",
            Command::Status => "status",
        }
    }
}

/// Motion spaces as bases (for the init reply).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct SpacesMessage {
    /// Basis of Z_i (own frame).
    pub z: Vec<[f64; 3]>,
    /// Basis of S̄_i (own frame).
    pub s_bar: Vec<[f64; 3]>,
}

/// Why a node refused a command, or could not carry it out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub enum Refusal {
    /// The command does not fit the node's state.
    WrongState {
        /// The command's name.
        command: String,
        /// The node's state.
        state: NodeState,
        /// The states in which the command is allowed.
        needs: Vec<NodeState>,
    },
    /// The settings are unusable (the field and what is wrong).
    Settings(String),
    /// The node has no estimate of the master clock yet (init and time-triggered commands wait
    /// for one).
    NoClockEstimate,
    /// A time-triggered command whose deadline the clock uncertainty makes unsafe.
    Deadline(String),
    /// Another command is still being carried out.
    Busy {
        /// The command in progress.
        running: String,
    },
    /// The drives failed to carry the command out.
    Failed(String),
    /// A robot did not answer.
    NoAnswer(String),
    /// The request could not be read.
    BadRequest(String),
    /// A time-triggered command that a robot refused; the formation was stopped.
    RefusedByRobot {
        /// The command's name.
        command: String,
    },
}

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Refusal::WrongState { command, state, needs } => {
                let names: Vec<&str> = needs.iter().map(|s| s.name()).collect();
                write!(f, "refused {command}: the node is {}, {command} needs {}", state.name(), names.join(" or "))
            }
            Refusal::Settings(why) => write!(f, "refused settings: {why}"),
            Refusal::NoClockEstimate => write!(f, "refused: no estimate of the master clock yet"),
            Refusal::Deadline(why) => write!(f, "refused: {why}"),
            Refusal::Busy { running } => write!(f, "refused: {running} is still in progress"),
            Refusal::Failed(why) => write!(f, "failed: {why}"),
            Refusal::NoAnswer(why) => write!(f, "no answer: {why}"),
            Refusal::BadRequest(why) => write!(f, "refused: {why}"),
            Refusal::RefusedByRobot { command } => {
                write!(f, "{command} refused by a robot; the formation was stopped")
            }
        }
    }
}

/// What became of a command.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub enum Outcome {
    /// Carried out; what happened, for people.
    Done(String),
    /// Refused or failed, and why.
    Refused(Refusal),
}

/// A node's answer to a command.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct Reply {
    /// Robot name.
    pub robot: String,
    /// The node's state afterwards.
    pub state: NodeState,
    /// Whether and how the command was carried out.
    pub outcome: Outcome,
    /// Motion spaces, after init.
    pub spaces: Option<SpacesMessage>,
    /// The node's status, in the answer to `status`.
    pub status: Option<Box<Status>>,
    /// The slaves' replies (master only).
    pub robots: Vec<Reply>,
}

impl Reply {
    /// A reply of robot `robot` in `state`.
    pub fn new(robot: &str, state: NodeState, outcome: Outcome) -> Self {
        Reply { robot: robot.to_string(), state, outcome, spaces: None, status: None, robots: Vec::new() }
    }

    /// Whether the command was carried out.
    pub fn ok(&self) -> bool {
        matches!(self.outcome, Outcome::Done(_))
    }

    /// The refusal, if the command was refused.
    pub fn refusal(&self) -> Option<&Refusal> {
        match &self.outcome {
            Outcome::Refused(r) => Some(r),
            Outcome::Done(_) => None,
        }
    }

    /// What happened or why not, for people.
    pub fn message(&self) -> String {
        match &self.outcome {
            Outcome::Done(text) => text.clone(),
            Outcome::Refused(r) => r.to_string(),
        }
    }
}

/// ξ_m for one cycle, published by the master `lookahead` cycles ahead (in an [`XiWindow`]).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct CycleCommand {
    /// Cycle number counted from align (drive cycles follow the align cycles).
    pub k: u64,
    /// Master time (µs) at which cycle k executes.
    pub t_us: u64,
    /// ξ_m (ẋ, ẏ, θ̇) at p0,m in Σ_R,m: the motion to execute, or to steer for.
    pub xi: [f64; 3],
    /// Whether this is a cycle of the align sequence (before the drive starts).
    pub align: bool,
    /// Whether the wheels roll (`false`: steer for `xi` only).
    pub roll: bool,
    /// Whether this is the last cycle of the drive.
    pub last: bool,
}

/// What the master publishes every cycle on `mprd/<fleet>/xi`: ξ_m of every cycle from the
/// next one to the newest (`lookahead` cycles ahead), oldest first. Each command is thus sent
/// `lookahead` times: a lost or late message costs a slave nothing as long as one of the
/// following ones arrives before the cycle runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct XiWindow {
    /// The commands, by increasing cycle: ξ_m of the formation, or in a drive of robots on
    /// their own paths the master robot's own.
    pub commands: Vec<CycleCommand>,
    /// In a drive of robots on their own paths, every robot's own commands for the cycles of
    /// `commands`, robot after robot in the fleet's order (`commands.len()` each); each `xi` is
    /// that robot's own twist (ẋ, ẏ, θ̇) at the origin of its Σ_R, in Σ_R. Empty for a formation.
    pub robots: Vec<CycleCommand>,
}

/// One wheel's set and actual values in a cycle.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct WheelSample {
    /// Wheel id.
    pub id: u32,
    /// Commanded steering angle β (rad).
    pub beta_set: f64,
    /// Commanded wheel speed ω (rad/s).
    pub omega_set: f64,
    /// Measured steering angle β (rad).
    pub beta_actual: f64,
    /// Measured wheel speed ω (rad/s), the mean over the cycle.
    pub omega_actual: f64,
    /// Mean measured steering angle over the cycle (rad): the direction the wheel rolled in
    /// while it turned `omega_actual`, for odometry.
    pub beta_mean: f64,
    /// The wheel's operating mode as its robot has classified it (SPEC §3): `ok` until a drive
    /// fault changes it during a drive.
    pub mode: crate::model::WheelMode,
    /// The steering angle β (rad) a `steer_blocked` or `free_steer_blocked` wheel is blocked at.
    pub mode_beta: f64,
}

/// What a robot did in one cycle, published every cycle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct RobotState {
    /// Robot name.
    pub robot: String,
    /// Cycle number.
    pub k: u64,
    /// Master time (µs) of the measurement (the cycle's SYNC).
    pub t_us: u64,
    /// ξ_i applied (own frame).
    pub xi: [f64; 3],
    /// Whether the command of this cycle was missing or late (held).
    pub held: bool,
    /// Wheels.
    pub wheels: Vec<WheelSample>,
    /// Odometry twist (own frame) from the measured wheels.
    pub odometry_twist: [f64; 3],
    /// Cycles of motion this robot has lost in the drive so far (see `Settings::max_rows_behind`).
    pub rows_behind: u64,
}

/// A slave's clock ping to the master (`mprd/<fleet>/time/ping/<robot>`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct ClockPing {
    /// The slave's clock (µs) when the ping left: t1 of the exchange.
    pub t1_us: f64,
}

/// The master's answer to a [`ClockPing`] (`mprd/<fleet>/time/pong/<robot>`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct ClockPong {
    /// The ping's t1 (slave clock, µs), echoed.
    pub t1_us: f64,
    /// Master clock (µs) when the ping arrived.
    pub t2_us: f64,
    /// Master clock (µs) when the pong left.
    pub t3_us: f64,
}

/// A slave's estimate of the master clock, published once a second on
/// `mprd/<fleet>/clock/<robot>` for tools.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct ClockReport {
    /// Estimated offset master − local (µs).
    pub offset_us: f64,
    /// Its uncertainty (µs).
    pub uncertainty_us: f64,
    /// Estimated drift of the local clock against the master's (ppm).
    pub drift_ppm: f64,
}

/// The formation's fused odometry of one cycle, published by the master on
/// `mprd/<fleet>/odom` as each cycle closes (every robot reported, or ten cycles later).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct FormationOdometry {
    /// Cycle number (counted from align).
    pub k: u64,
    /// Master time (µs) of the cycle.
    pub t_us: u64,
    /// Whether the cycle belongs to the align sequence.
    pub align: bool,
    /// Pose of p0,m [x m, y m, θ rad] in the odometry frame (Σ_I of the drive's start).
    pub pose: [f64; 3],
    /// Twist of p0,m [ẋ m/s, ẏ m/s, θ̇ rad/s] in Σ_R,m, fused from every robot's wheels.
    pub twist: [f64; 3],
    /// Every robot's pose [x m, y m, θ rad] in Σ_R,m (fleet order), for transforms.
    pub robots: Vec<(String, [f64; 3])>,
    /// Whether the robots' poses change from cycle to cycle: robots on their own paths, each
    /// given by its pose in Σ_I from its own odometry (and `pose` is then the origin).
    pub robots_move: bool,
}

/// The fleet's robots as viewers draw them (master's queryable `mprd/<fleet>/description`):
/// constant for the master's fleet file.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct FleetDescription {
    /// Every robot, in fleet order.
    pub robots: Vec<RobotDescription>,
}

/// One robot of a [`FleetDescription`].
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct RobotDescription {
    /// Robot name.
    pub name: String,
    /// Pose [x m, y m, θ rad] of the robot's Σ_R in Σ_R,m.
    pub pose: [f64; 3],
    /// Its wheels: id and steering axis [x m, y m] in Σ_R, radius (m).
    pub wheels: Vec<WheelDescription>,
    /// The centres [x m, y m] in Σ_R of its cells (hexagons, centre to corner 0.150 m): its
    /// footprint.
    pub cells: Vec<[f64; 2]>,
    /// Its URDF (`crate::urdf`): links `base_link`, `wheel<id>_steer_link`, `wheel<id>_link`.
    pub urdf: String,
}

/// One wheel of a [`RobotDescription`].
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct WheelDescription {
    /// Wheel (cell) id.
    pub id: u32,
    /// Steering axis in Σ_R (m).
    pub x: f64,
    /// Steering axis in Σ_R (m).
    pub y: f64,
    /// Wheel radius (m).
    pub radius: f64,
}

/// The planned path of p0,m under the current settings, sampled every cycle (master's
/// queryable `mprd/<fleet>/plan`; empty when the settings have no path).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct PlannedPath {
    /// Time (µs) between samples: the cycle time, or a whole multiple of it for a path of more
    /// than [`MAX_PLAN_POSES`] cycles.
    pub cycle_us: u32,
    /// Planned poses [x m, y m, θ rad] of p0,m in Σ_I, one per `cycle_us`.
    pub poses: Vec<[f64; 3]>,
    /// A drive of robots on their own paths: the coordinated plan (`poses` is then empty).
    pub own_paths: Option<OwnPathsPlan>,
}

/// The master's plan of a drive of robots on their own paths.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct OwnPathsPlan {
    /// The least gap asked for between two footprints (m).
    pub clearance_m: f64,
    /// The smallest gap between two footprints in the schedule, as checked (m; `None`: no two
    /// came near).
    pub min_gap_m: Option<f64>,
    /// When the last robot stands at its end (s from the drive's start).
    pub makespan_s: f64,
    /// The longest drive alone (s).
    pub longest_alone_s: f64,
    /// The coordinator's time (ms).
    pub plan_ms: f64,
    /// Every robot's planned poses [x m, y m, θ rad] in Σ_I, one per `cycle_us` of the
    /// [`PlannedPath`] from the drive's first cycle, by name in the fleet's order.
    pub robots: Vec<(String, Vec<[f64; 3]>)>,
    /// The drive's phases (one for a drive of robots on their own paths).
    pub phases: Vec<PlannedPhase>,
    /// Every join: where each robot's place in the formation is.
    pub joins: Vec<PlannedJoin>,
    /// How far a robot may stand from its place when it joins (m).
    pub dock_tolerance_m: f64,
    /// Robots that join or part may come closer than the clearance to each other within this
    /// distance of their places (m).
    pub dock_approach_m: f64,
}

/// One phase of a planned drive: drive cycles from its start.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct PlannedPhase {
    /// Whether the robots drive coupled (as the fleet's formation).
    pub coupled: bool,
    /// Its first drive cycle (the settle before it included).
    pub from: u64,
    /// The drive cycle after its last.
    pub to: u64,
}

/// A planned join.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct PlannedJoin {
    /// The phase (from 1) the robots join for.
    pub phase: usize,
    /// The drive cycle whose odometry the master checks (the robots stand).
    pub check_at: u64,
    /// Every robot's place in the formation [x m, y m, θ rad] in Σ_I, fleet order.
    pub places: Vec<[f64; 3]>,
    /// Robots given by their cells: the new cell contacts at the join, as the geometry protocol
    /// found the joined robot (`None`: robots of model files, nothing to check).
    pub cell_contacts: Option<u32>,
    /// The largest distance of a wheel of that joined robot from where the fleet file puts it
    /// (m).
    pub cell_wheel_error_m: Option<f64>,
}

/// The status a node serves as JSON on its status queryable.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct Status {
    /// Robot name.
    pub robot: String,
    /// The node's own clock (µs) when this status was taken.
    pub local_us: f64,
    /// This machine's clock (µs since the Unix epoch) at that moment: in a simulation on one
    /// machine the true time, against which clock errors are measured.
    pub true_us: f64,
    /// Role.
    pub role: Role,
    /// State.
    pub state: NodeState,
    /// Estimated offset master − local (µs); 0 on the master; NaN (`null` in JSON) before the
    /// first estimate.
    #[cfg_attr(feature = "schema", schemars(with = "Option<f64>"))]
    pub clock_offset_us: f64,
    /// Its uncertainty (µs); infinite (`null` in JSON) before the first estimate.
    #[cfg_attr(feature = "schema", schemars(with = "Option<f64>"))]
    pub clock_uncertainty_us: f64,
    /// Cycles executed.
    pub cycles: u64,
    /// Commands that arrived after their execution time.
    pub late: u64,
    /// Commands that never arrived (held).
    pub missing: u64,
    /// Underruns of the drives' position tables.
    pub pt_underruns: u64,
    /// Cycles of motion the robot lost to them (the most rows of any one axis, summed over cycles).
    pub rows_behind: u64,
    /// Cycles whose ξ_m the master had to reconfigure onto B_m (master only).
    pub reconfigured: u64,
    /// The largest change of a reconfigured ξ_m (m/s, in the metric diag(1, 1, L²)); 0 when none
    /// was changed (master only).
    pub reconfigured_max_distance: f64,
    /// How the master's path tracking removes deviations, chosen from B_m: "holonomic",
    /// "nonholonomic" or "projected" (master of a path drive only).
    pub tracking_law: Option<String>,
    /// Largest CAN bus load (busy fraction) over ten-cycle windows of this drive; `None` where
    /// the bus cannot be observed (a real bus).
    pub bus_load_max: Option<f64>,
    /// The longest time (µs) the operating system did not run this node's process during the
    /// drive's cycles (see `mprd_node::stall`); a real-time node should see a few ms at most.
    pub stall_max_us: u64,
    /// Cycles during which the process was held longer than one cycle time.
    pub stalls: u64,
    /// The latest the cycle loop woke after a cycle's instant (µs).
    pub cycle_late_max_us: u64,
    /// The largest part of a cycle's lateness that the process's own stalls do not explain
    /// (µs; explained is all the time the machine held any of the process's CPUs in that cycle
    /// and the one before): the cycle loop held up by something inside the process. Should stay
    /// within 2 ms.
    pub cycle_blocked_max_us: u64,
    /// Whether the cycle loop runs under real-time scheduling (`SCHED_FIFO`), and how.
    pub realtime: String,
    /// Why the node stopped its drive, if it stopped on its own (a timeout, a lost robot).
    pub stop_reason: Option<String>,
    /// True time (µs since the Unix epoch, read from this machine's clock) at which the drives
    /// began the time-triggered motion; for skew measurements.
    pub began_true_us: Option<f64>,
    /// How long the machine held this process (µs, its longest hold, see `stall_max_us`) in the
    /// cycle in which its drives began and the one after: how late a start the machine alone
    /// explains, so that start skew can be told apart from mprd's own timing.
    pub start_held_us: u64,
    /// The last wheel samples.
    pub wheels: Vec<WheelSample>,
    /// Faults reported by the drives.
    pub faults: Vec<String>,
    /// Who holds the teleop lease (master, during a teleoperated drive).
    #[serde(default)]
    pub teleop_holder: Option<LeaseHolder>,
}

/// One cycle of the recorded drive data (SPEC §10).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct CycleRecord {
    /// Cycle number.
    pub k: u64,
    /// Master time (µs).
    pub t_us: u64,
    /// ξ_m commanded.
    pub xi_m: [f64; 3],
    /// Whether the cycle belongs to the align sequence (before the drive started).
    pub align: bool,
    /// Every robot's state in this cycle.
    pub robots: Vec<RobotState>,
    /// Odometry pose of the formation (x m, y m, θ rad) in the start frame.
    pub pose: [f64; 3],
    /// Fused odometry twist of p0,m [ẋ m/s, ẏ m/s, θ̇ rad/s] in Σ_R,m from every robot's
    /// wheels (zero while the wheels only steer).
    pub twist: [f64; 3],
    /// In a drive of robots on their own paths, every robot's pose [x m, y m, θ rad] in Σ_I
    /// from its own wheels' odometry, in the fleet's order; empty for a formation.
    pub robot_poses: Vec<[f64; 3]>,
}

/// The recorded drive data.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct DriveData {
    /// Cycle time (µs).
    pub cycle_us: u32,
    /// Robots (fleet order).
    pub robots: Vec<String>,
    /// Cycles.
    pub cycles: Vec<CycleRecord>,
    /// Events (a robot left, a fault, a stop).
    pub events: Vec<String>,
    /// Wheel faults during the drive and what the master decided.
    pub fault_events: Vec<FaultEvent>,
}

/// What the master decided about a wheel fault (SPEC §3 fault modes, online).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct FaultEvent {
    /// The cycle (from align) of the robot's state that first reported the mode.
    pub cycle: u64,
    /// Robot.
    pub robot: String,
    /// Wheel (cell) id.
    pub wheel: u32,
    /// The mode the robot classified the fault as.
    pub mode: crate::model::WheelMode,
    /// The steering angle (rad) it is blocked at, for the blocked-steering modes.
    pub beta_rad: f64,
    /// dim B_m before the fault.
    pub dim_b_before: usize,
    /// dim B_m with the wheel in its new mode.
    pub dim_b_after: usize,
    /// `continue` (the rest of the plan lies in the new B_m) or `stop` (brake to a standstill).
    pub decision: String,
    /// Cycles from the report to the decision.
    pub reaction_cycles: u64,
    /// Why, for people.
    pub reason: String,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_drive_of_more_segments_than_the_limit_is_refused_naming_it() {
        let with = |n: usize| Settings {
            source: CommandSource::Segments(vec![Segment { xi: [0.1, 0.0, 0.0], cycles: 1 }; n]),
            ..Settings::default()
        };
        assert!(with(MAX_SEGMENTS).validate().is_ok());
        let e = with(MAX_SEGMENTS + 1).validate().err().map(|e| e.to_string()).unwrap_or_default();
        assert_eq!(e, format!("segment: {} segments: at most {MAX_SEGMENTS}", MAX_SEGMENTS + 1));
    }

    #[test]
    fn the_defaults_are_valid_and_the_formation_limit_is_bounded() {
        assert!(Settings::default().validate().is_ok());
        for v in [0.0, -1.0, f64::NAN, f64::INFINITY, MAX_SPEED_LIMIT * 2.0] {
            let e = Settings { max_speed: v, ..Settings::default() }.validate().err().map(|e| e.field);
            assert_eq!(e, Some("max_speed"), "{v}");
        }
    }
}
