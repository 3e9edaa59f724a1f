//! The master's planner: ξ_m of every cycle, from the align sequence and then the path (with
//! the tracking law), the segments or the operator's inputs, each checked against the
//! formation's B_m and reconfigured when infeasible (SPEC §3, §5, §7). A plain struct: the
//! cycle loop calls [`Planner::command`] once per cycle it publishes; nothing here blocks, and
//! after [`Planner::new`] nothing allocates.

use super::lease::{Holder, Lease, LeaseNote};
use mprd_common::align::{AlignLimits, AlignPlan};
use mprd_common::describe::{describe, FORMATION_FRAME};
use mprd_common::limits::FormationLimits;
use mprd_common::messages::{
    CommandSource, CycleCommand, Refusal, Settings, TeleopCommand, TeleopSettings, COMMAND_RING,
};
use mprd_common::motion::CommandSpace;
use mprd_common::path::ProfiledPath;
use mprd_common::tracking::{PlannedPoses, Tracker};
use mprd_common::{Pose2, RobotModel, Twist};
use std::time::{Duration, Instant};

/// Align limits for a fleet of these robots: the slowest steering decides how long pre-steering
/// takes (a quarter turn with flips, plus the acceleration ramps and a margin); the turn rate
/// keeps every wheel below half its speed limit and every wheel's contact point below the
/// formation speed limit `max_speed` (m/s).
pub fn align_limits<'a>(models: impl Iterator<Item = (&'a RobotModel, Pose2)>, max_speed: f64) -> AlignLimits {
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
                limits.turn_rate = limits.turn_rate.min((0.5 * l.wheel_speed * w.radius).min(max_speed) / reach);
            }
        }
    }
    limits.steer_time = steer_time;
    limits
}

/// Where the master takes ξ_m from, once the drive has started.
enum Source {
    Path(Box<Tracker>),
    /// Every segment's ξ_m and the drive cycle it ends before, for a lookup by binary search.
    Segments(Vec<(u64, [f64; 3])>),
    Teleop(TeleopSettings),
}

/// The master's plan of one drive.
pub struct Planner {
    settings: Settings,
    align: AlignPlan,
    source: Source,
    /// Where the formation stands before align (Σ_I): odometry starts here.
    initial: Pose2,
    drive_cycles: u64,
    dt: f64,
    /// Commands already issued, by cycle: a cycle's ξ_m is fixed once published.
    issued: [Option<CycleCommand>; COMMAND_RING],
    command_space: Option<CommandSpace>,
    reconfigured: u64,
    reconfigured_max_distance: f64,
    first_reconfiguration: Option<(u64, [f64; 3], [f64; 3])>,
    teleop: Lease,
    /// The lease change of the latest cycle, for the cycle loop to report.
    lease_note: Option<LeaseNote>,
    /// Braking after a wheel fault: from which cycle on, and the first cycle whose ξ_m is zero.
    braking: Option<(u64, Option<u64>)>,
    /// Deceleration (m/s², and rad/s² for rotation) when braking.
    brake_decel: (f64, f64),
    /// What the wheels can do: live input is scaled into it.
    limits: Option<FormationLimits>,
}

/// Deceleration (m/s²) with which a drive of segments, which name no limits, brakes after a
/// wheel fault: that of the repository's test paths.
const SEGMENTS_BRAKE_DECEL: f64 = 0.3;

/// Why the formation cannot follow a plan: the mode, where and when, the motion needed, and
/// what B_m allows.
fn plan_refusal(what: &str, needed: Twist, space: &CommandSpace) -> Refusal {
    let v = needed.to_vector();
    let r = v - space.subspace().project(&v);
    let l = space.characteristic_length();
    let missing = [("ẋ", r.x.abs()), ("ẏ", r.y.abs()), ("θ̇", l * r.z.abs())]
        .into_iter()
        .fold(("ẋ", -1.0), |best, c| if c.1 > best.1 { c } else { best })
        .0;
    Refusal::Settings(format!(
        "the formation cannot follow this plan: {what} needs {missing} (ξ_m ∝ ({:.3}, {:.3}, {:.3})), but B_m allows only: {}",
        needed.vx,
        needed.vy,
        needed.omega,
        describe(space.subspace(), &FORMATION_FRAME)
    ))
}

/// Refuses a path whose motions (with θ from its mode) leave B_m anywhere.
fn check_path(plan: &ProfiledPath, space: &CommandSpace) -> Result<(), Refusal> {
    let (path, mode) = (&plan.path, plan.mode);
    match plan.first_infeasible(0.0, |xi| space.excess(xi)) {
        None => Ok(()),
        Some((s, t, xi)) => {
            Err(plan_refusal(&format!("{mode} on {} at t = {t:.2} s (s = {s:.2} m)", path.segment_at(s)), xi, space))
        }
    }
}

impl Planner {
    /// The plan for `settings` (already validated), with align `limits` and commands that take
    /// effect `drive_lag` cycles after the cycle they are issued for. With the formation's B_m
    /// (`space`), a plan it cannot follow is refused here, naming where and why: a path whose
    /// motion leaves B_m, a segment outside it, or an align turn about p0,m it cannot make.
    /// Teleoperation is live input: it is reconfigured cycle by cycle instead.
    /// With the wheels' `wheel_limits`, an operator's twist that would drive a wheel (or the
    /// formation) beyond them is scaled down cycle by cycle, its direction kept. A path drive's
    /// `path` with its profile is used if given (it is built once per settings), else built.
    pub fn new(
        settings: &Settings,
        limits: AlignLimits,
        drive_lag: usize,
        space: Option<CommandSpace>,
        wheel_limits: Option<FormationLimits>,
        path: Option<ProfiledPath>,
    ) -> Result<Self, Refusal> {
        Self::build(settings, limits, drive_lag, space, wheel_limits, path, None)
    }

    /// The plan of a path drive (`settings` of a path) that follows the path with the time
    /// scaling of `poses` (Σ_I, one per drive cycle from the first; a coordinator's schedule
    /// with its waits) instead of its own speed profile. Checked as [`Planner::new`] checks:
    /// a time scaling changes when the robot moves, not where, so B_m holds the same motions.
    pub fn on_schedule(
        settings: &Settings,
        limits: AlignLimits,
        drive_lag: usize,
        space: CommandSpace,
        wheel_limits: FormationLimits,
        path: ProfiledPath,
        poses: Vec<Pose2>,
    ) -> Result<Self, Refusal> {
        Self::build(settings, limits, drive_lag, Some(space), Some(wheel_limits), Some(path), Some(poses))
    }

    fn build(
        settings: &Settings,
        limits: AlignLimits,
        drive_lag: usize,
        space: Option<CommandSpace>,
        wheel_limits: Option<FormationLimits>,
        path: Option<ProfiledPath>,
        poses: Option<Vec<Pose2>>,
    ) -> Result<Self, Refusal> {
        let dt = settings.cycle_us as f64 * 1e-6;
        let mut drive_cycles = settings.teleop().map_or(0, |_| u64::MAX);
        let (align, source, initial) = match &settings.source {
            CommandSource::Path(p) => {
                let plan = match path {
                    Some(plan) => plan,
                    None => p.profiled().map_err(|e| Refusal::Settings(format!("path: {e}")))?,
                };
                if let Some(space) = &space {
                    check_path(&plan, space)?;
                }
                let planned = match poses {
                    Some(poses) if !poses.is_empty() => PlannedPoses::Poses(poses),
                    _ => PlannedPoses::of_path(plan, dt),
                };
                let tracker = Tracker::new(planned, dt, drive_lag, p.tracking);
                drive_cycles = tracker.cycles() as u64;
                let start = tracker.planned(0);
                let heading = p.initial_heading.unwrap_or(start.theta);
                // Pre-steer for the first motion of the path, however long the robot first
                // waits on a schedule.
                let moves = |k: usize| {
                    let p = tracker.planned(k);
                    (p.x - start.x).hypot(p.y - start.y) > 1e-9 || (p.theta - start.theta).abs() > 1e-9
                };
                let departs = (1..=tracker.cycles()).find(|&k| moves(k)).map_or(0, |k| k - 1);
                let ahead = tracker.cycles().saturating_sub(departs).clamp(1, 50);
                let from = tracker.planned(departs);
                let first = from.twist_to(tracker.planned(departs + ahead), dt * ahead as f64);
                (
                    AlignPlan::new(heading, start.theta, first, dt, limits),
                    Source::Path(Box::new(tracker)),
                    Pose2::new(start.x, start.y, heading),
                )
            }
            CommandSource::Teleop(t) => {
                (AlignPlan::new(0.0, 0.0, Twist::new(1.0, 0.0, 0.0), dt, limits), Source::Teleop(*t), Pose2::IDENTITY)
            }
            CommandSource::Independent(_) | CommandSource::Phases(_) => {
                return Err(Refusal::Failed(
                    "robots on their own paths are planned robot by robot (runtime::independent)".into(),
                ))
            }
            CommandSource::Segments(segments) => {
                if let Some(space) = &space {
                    for (i, seg) in segments.iter().enumerate() {
                        let xi = Twist::new(seg.xi[0], seg.xi[1], seg.xi[2]);
                        if !space.is_feasible(xi) {
                            return Err(plan_refusal(&format!("segment {}", i + 1), xi, space));
                        }
                    }
                }
                drive_cycles = settings.drive_cycles();
                let [x, y, w] = settings.xi(0).unwrap_or([0.0; 3]);
                let mut end = 0u64;
                let ends = segments
                    .iter()
                    .map(|seg| {
                        end += seg.cycles as u64;
                        (end, seg.xi)
                    })
                    .collect();
                (AlignPlan::new(0.0, 0.0, Twist::new(x, y, w), dt, limits), Source::Segments(ends), Pose2::IDENTITY)
            }
        };
        if let Some(space) = &space {
            let turn = Twist::new(0.0, 0.0, 1.0);
            if align.turns() && !space.is_feasible(turn) {
                return Err(plan_refusal("align's turn about p0,m to the start heading", turn, space));
            }
        }
        let mut planner = Planner {
            settings: settings.clone(),
            align,
            source,
            initial,
            drive_cycles,
            dt,
            issued: [None; COMMAND_RING],
            command_space: None,
            reconfigured: 0,
            reconfigured_max_distance: 0.0,
            first_reconfiguration: None,
            teleop: Lease::default(),
            lease_note: None,
            braking: None,
            brake_decel: match &settings.source {
                CommandSource::Path(p) => (p.decel, limits.turn_accel),
                CommandSource::Teleop(t) => (t.accel[0].min(t.accel[1]), t.accel[2]),
                CommandSource::Segments(_) => (SEGMENTS_BRAKE_DECEL, limits.turn_accel),
                CommandSource::Independent(_) | CommandSource::Phases(_) => (SEGMENTS_BRAKE_DECEL, limits.turn_accel),
            },
            limits: wheel_limits,
        };
        if let Some(space) = space {
            planner.set_command_space(space);
        }
        Ok(planner)
    }

    /// The settings planned for.
    pub fn settings(&self) -> &Settings {
        &self.settings
    }

    /// The planned pose (Σ_I) of drive cycle `j` of a path drive (its last past the end).
    pub fn planned(&self, j: usize) -> Option<Pose2> {
        match &self.source {
            Source::Path(tracker) => Some(tracker.planned(j)),
            _ => None,
        }
    }

    /// Cycles of the drive (`u64::MAX` for teleop).
    pub fn drive_cycles(&self) -> u64 {
        self.drive_cycles
    }

    /// Where the formation stands before align (Σ_I).
    pub fn initial(&self) -> Pose2 {
        self.initial
    }

    /// Whether align turns the formation.
    pub fn turns(&self) -> bool {
        self.align.turns()
    }

    /// The fewest align cycles before the drive may start (the wheels must be steered for it).
    pub fn align_cycles(&self) -> u64 {
        self.align.cycles() as u64
    }

    /// The formation's B_m: every ξ_m is checked against it from now on, and the tracking law
    /// is chosen by its structure.
    pub fn set_command_space(&mut self, space: CommandSpace) {
        if let Source::Path(tracker) = &mut self.source {
            tracker.set_space(space.subspace(), space.characteristic_length());
        }
        self.command_space = Some(space);
        self.reconfigured = 0;
        self.reconfigured_max_distance = 0.0;
        self.first_reconfiguration = None;
    }

    /// A wheel fault changed B_m and the rest of the plan lies in the new one: every later ξ_m is
    /// checked against it and the tracking law follows its structure. The counts go on.
    pub fn update_command_space(&mut self, space: CommandSpace) {
        if let Source::Path(tracker) = &mut self.source {
            tracker.set_space(space.subspace(), space.characteristic_length());
        }
        self.command_space = Some(space);
    }

    /// A wheel fault left a B_m the rest of the plan does not fit: from the next cycle issued on,
    /// ξ_m brakes along its direction to a standstill within the deceleration limits.
    pub fn brake(&mut self) {
        if self.braking.is_none() {
            let next = self.issued.iter().flatten().map(|c| c.k + 1).max().unwrap_or(0);
            self.braking = Some((next, None));
        }
    }

    /// Whether it brakes after a fault.
    pub fn braking(&self) -> bool {
        self.braking.is_some()
    }

    /// Whether the formation, braking after a fault, stands in cycle `k` (its ξ_m is zero).
    pub fn braked_by(&self, k: u64) -> bool {
        self.braking.and_then(|(_, stands)| stands).is_some_and(|s| k >= s)
    }

    /// The tracking feedback law of a path drive ("holonomic", "nonholonomic", "projected").
    pub fn tracking_law(&self) -> Option<&'static str> {
        match &self.source {
            Source::Path(tracker) => tracker.feedback().map(|law| law.name()),
            _ => None,
        }
    }

    /// Cycles whose ξ_m had to be reconfigured onto B_m.
    pub fn reconfigured(&self) -> u64 {
        self.reconfigured
    }

    /// The largest change (m/s, in the metric diag(1, 1, L²)) of a reconfigured ξ_m.
    pub fn reconfigured_max_distance(&self) -> f64 {
        self.reconfigured_max_distance
    }

    /// The first reconfigured command: (cycle, requested, executed).
    pub fn first_reconfiguration(&self) -> Option<(u64, [f64; 3], [f64; 3])> {
        self.first_reconfiguration
    }

    /// An input of operator session `from` that arrived at `now` (teleoperated drives only):
    /// it drives if `from` holds the teleop lease or may take it; the change of the lease, if any.
    pub fn teleop_input(&mut self, from: Holder, c: TeleopCommand, now: Instant) -> Option<LeaseNote> {
        let Source::Teleop(t) = &self.source else { return None };
        let timeout = Duration::from_millis(t.timeout_ms as u64);
        self.teleop.offer(from, c, now, timeout).1
    }

    /// The lease change the latest command found (its holder's lease expired), once.
    pub fn take_lease_note(&mut self) -> Option<LeaseNote> {
        self.lease_note.take()
    }

    /// Who holds the teleop lease.
    pub fn lease_holder(&self) -> Option<Holder> {
        self.teleop.holder()
    }

    /// ξ_m of cycle `k` (counted from the align instant `align_at_us`, master µs), the drive
    /// starting at cycle `start_k` if it was started; `odometry` is the newest fused pose of the
    /// formation after cycle `j` (counted from align). Once issued, a cycle's command is fixed.
    pub fn command(
        &mut self,
        k: u64,
        align_at_us: u64,
        start_k: Option<u64>,
        odometry: Option<(u64, Pose2)>,
        now: Instant,
    ) -> CycleCommand {
        let slot = (k % COMMAND_RING as u64) as usize;
        if let Some(c) = self.issued[slot].filter(|c| c.k == k) {
            return c;
        }
        let t_us = align_at_us.saturating_add(k.saturating_mul(self.settings.cycle_us as u64));
        if let Some((from, _)) = self.braking.filter(|(from, _)| k >= *from) {
            let previous = self.issued_xi(k.saturating_sub(1));
            let xi = braked_step(previous, self.brake_decel, self.dt);
            if xi == [0.0; 3] && self.braking.is_some_and(|(_, s)| s.is_none()) {
                self.braking = Some((from, Some(k)));
            }
            let c = CycleCommand { k, t_us, xi, align: start_k.is_none_or(|s| k < s), roll: true, last: false };
            self.issued[slot] = Some(c);
            return c;
        }
        let c = match start_k {
            Some(start) if k >= start => {
                let j = k - start;
                let (xi, last) = match &mut self.source {
                    Source::Teleop(t) => {
                        let t = *t;
                        let previous = if k > start { self.issued_xi(k - 1) } else { [0.0; 3] };
                        let (wanted, ended, note) = self.teleop.wanted(now, Duration::from_millis(t.timeout_ms as u64));
                        if note.is_some() {
                            self.lease_note = note;
                        }
                        let (xi, last) = teleop_step(previous, wanted, ended, &t, self.dt);
                        (within(self.limits.as_ref(), xi), last)
                    }
                    Source::Path(tracker) => {
                        let odometry = odometry.filter(|(c, _)| *c >= start).map(|(c, p)| ((c - start) as usize, p));
                        (arr(tracker.command(j as usize, odometry)), j + 1 >= self.drive_cycles)
                    }
                    Source::Segments(ends) => (segment_xi(ends, j), j + 1 >= self.drive_cycles),
                };
                let xi = self.feasible(k, xi);
                CycleCommand { k, t_us, xi, align: false, roll: true, last }
            }
            _ => {
                let step = self.align.step(k.min(usize::MAX as u64) as usize);
                let xi = self.feasible(k, arr(step.xi));
                CycleCommand { k, t_us, xi, align: true, roll: step.roll, last: false }
            }
        };
        self.issued[slot] = Some(c);
        c
    }

    fn issued_xi(&self, k: u64) -> [f64; 3] {
        self.issued[(k % COMMAND_RING as u64) as usize].filter(|c| c.k == k).map_or([0.0; 3], |c| c.xi)
    }

    /// `xi` if the formation can execute it, else its reconfiguration onto B_m.
    fn feasible(&mut self, k: u64, xi: [f64; 3]) -> [f64; 3] {
        // Nothing that is not finite leaves the planner (the sources are checked; this is the
        // guard behind them).
        if !xi.iter().all(|v| v.is_finite()) {
            return [0.0; 3];
        }
        let Some(space) = &self.command_space else { return xi };
        let check = space.check(Twist::new(xi[0], xi[1], xi[2]));
        let executed = arr(check.executed);
        if check.feasible {
            return executed;
        }
        self.reconfigured += 1;
        self.reconfigured_max_distance = self.reconfigured_max_distance.max(check.distance);
        self.first_reconfiguration.get_or_insert((k, xi, executed));
        executed
    }
}

/// ξ_m of a teleoperated cycle: the operator's wanted twist, limited in size and in change per
/// cycle from the `previous` cycle's; the drive ends when the operator ended it and the
/// formation stands.
fn teleop_step(previous: [f64; 3], wanted: [f64; 3], ended: bool, t: &TeleopSettings, dt: f64) -> ([f64; 3], bool) {
    let mut xi = [0.0; 3];
    for a in 0..3 {
        let target = wanted[a].clamp(-t.max[a], t.max[a]);
        let step = t.accel[a] * dt;
        xi[a] = previous[a] + (target - previous[a]).clamp(-step, step);
    }
    (xi, ended && xi == [0.0; 3])
}

/// ξ_m of drive cycle `j` of a drive of segments ending before `ends` (zero past the last).
fn segment_xi(ends: &[(u64, [f64; 3])], j: u64) -> [f64; 3] {
    ends.get(ends.partition_point(|(end, _)| *end <= j)).map_or([0.0; 3], |(_, xi)| *xi)
}

/// `xi` scaled down (its direction kept) so that no wheel and no point of the formation exceeds
/// `limits`.
fn within(limits: Option<&FormationLimits>, xi: [f64; 3]) -> [f64; 3] {
    let Some(limits) = limits else { return xi };
    let ratio = limits.ratio(Twist::new(xi[0], xi[1], xi[2]));
    if ratio > 1.0 {
        xi.map(|c| c / ratio)
    } else {
        xi
    }
}

/// One cycle of braking from `previous` ξ_m: the whole twist scaled down (its direction kept),
/// the translation by at most `decel.0` m/s² and the rotation by `decel.1` rad/s².
fn braked_step(previous: [f64; 3], decel: (f64, f64), dt: f64) -> [f64; 3] {
    // The time to a standstill at the limits, for translation and rotation: the slower decides.
    let v = previous[0].hypot(previous[1]);
    let w = previous[2].abs();
    let remaining = (v / decel.0.max(1e-9)).max(w / decel.1.max(1e-9));
    if remaining <= dt {
        return [0.0; 3];
    }
    let scale = 1.0 - dt / remaining;
    previous.map(|c| c * scale)
}

fn arr(t: Twist) -> [f64; 3] {
    [t.vx, t.vy, t.omega]
}

#[cfg(test)]
mod tests {
    use super::*;
    use mprd_common::messages::Segment;

    fn settings(source: CommandSource) -> Settings {
        Settings { cycle_us: 10_000, align_cycles: 5, source, ..Settings::default() }
    }

    #[test]
    fn only_the_planned_end_may_end_a_drive() {
        let s = settings(CommandSource::Segments(vec![Segment { xi: [0.2, 0.0, 0.0], cycles: 4 }]));
        let mut p = Planner::new(&s, AlignLimits::default(), 4, None, None, None)
            .map_err(|e| e.to_string())
            .unwrap_or_else(|e| panic!("{e}"));
        let now = Instant::now();
        // Started at cycle 10: the planner's own end (cycle 13) is accepted, nothing before it.
        let end = p.command(13, 1_000_000, Some(10), None, now);
        assert!(end.last && s.may_end_at(Some(10), &end, s.drive_cycles()));
        let forged = CycleCommand { k: 11, last: true, ..p.command(11, 1_000_000, Some(10), None, now) };
        assert!(!s.may_end_at(Some(10), &forged, s.drive_cycles()));
        assert!(!s.may_end_at(None, &end, s.drive_cycles()), "no end before the start is known");
        let align = CycleCommand { k: 13, last: true, align: true, ..end };
        assert!(!s.may_end_at(Some(10), &align, s.drive_cycles()));
        // Teleop: only standing.
        let t = settings(CommandSource::Teleop(TeleopSettings { max: [0.5; 3], accel: [1.0; 3], timeout_ms: 500 }));
        let moving = CycleCommand { xi: [0.1, 0.0, 0.0], ..end };
        assert!(!t.may_end_at(Some(10), &moving, t.drive_cycles()));
        assert!(t.may_end_at(Some(10), &CycleCommand { xi: [0.0; 3], ..end }, t.drive_cycles()));
    }

    #[test]
    fn the_segment_lookup_agrees_with_the_settings() {
        let segments = vec![
            Segment { xi: [0.1, 0.0, 0.0], cycles: 3 },
            Segment { xi: [0.0, 0.2, 0.0], cycles: 1 },
            Segment { xi: [0.0, 0.0, 0.3], cycles: 2 },
        ];
        let s = settings(CommandSource::Segments(segments.clone()));
        let mut end = 0;
        let ends: Vec<(u64, [f64; 3])> = segments
            .iter()
            .map(|seg| {
                end += seg.cycles as u64;
                (end, seg.xi)
            })
            .collect();
        for j in 0..8 {
            assert_eq!(segment_xi(&ends, j), s.xi(j).unwrap_or([0.0; 3]), "cycle {j}");
        }
    }

    #[test]
    fn segments_follow_align_and_a_cycle_is_fixed_once_issued() {
        let s = settings(CommandSource::Segments(vec![Segment { xi: [0.2, 0.0, 0.0], cycles: 4 }]));
        let mut p = Planner::new(&s, AlignLimits::default(), 4, None, None, None)
            .map_err(|e| e.to_string())
            .unwrap_or_else(|e| panic!("{e}"));
        let now = Instant::now();
        let a = p.command(0, 1_000_000, None, None, now);
        assert!(a.align && !a.roll && a.t_us == 1_000_000);
        let first = p.command(10, 1_000_000, Some(10), None, now);
        assert_eq!((first.xi, first.align, first.roll, first.last), ([0.2, 0.0, 0.0], false, true, false));
        assert_eq!(first.t_us, 1_100_000);
        assert!(p.command(13, 1_000_000, Some(10), None, now).last);
        // Cycle 10 asked again (to execute it after publishing it) is the same command.
        assert_eq!(p.command(10, 1_000_000, Some(10), None, now), first);
        assert_eq!(p.command(14, 1_000_000, Some(10), None, now).xi, [0.0; 3]);
    }

    #[test]
    fn infeasible_commands_are_reconfigured_and_counted_once_per_cycle() {
        use mprd_common::subspace::{Subspace, DEFAULT_TOLERANCE};
        use nalgebra::Vector3;
        let s = settings(CommandSource::Segments(vec![Segment { xi: [0.2, 0.1, 0.0], cycles: 4 }]));
        let mut p = Planner::new(&s, AlignLimits::default(), 4, None, None, None)
            .map_err(|e| e.to_string())
            .unwrap_or_else(|e| panic!("{e}"));
        // B_m: forward motion and rotation only (no ẏ).
        let b = Subspace::span(&[Vector3::new(1.0, 0.0, 0.0), Vector3::new(0.0, 0.0, 1.0)], DEFAULT_TOLERANCE);
        p.set_command_space(CommandSpace::new(b, DEFAULT_TOLERANCE, 0.5));
        let now = Instant::now();
        for _ in 0..2 {
            let c = p.command(3, 0, Some(2), None, now);
            assert!(c.xi[1].abs() < 1e-9, "{:?}", c.xi);
        }
        // Align cycle 0 pre-steers for (0.2, 0.1, 0), infeasible too; cycle 3 counted once.
        p.command(0, 0, Some(2), None, now);
        assert_eq!(p.reconfigured(), 2);
        assert!(p.first_reconfiguration().is_some_and(|(k, _, _)| k == 3));
    }

    #[test]
    fn a_plan_outside_b_m_is_refused_naming_where_and_why() {
        use mprd_common::messages::PlanSettings;
        use mprd_common::path::{DriveMode, Piece};
        use mprd_common::subspace::{Subspace, DEFAULT_TOLERANCE};
        use mprd_common::tracking::TrackingMethod;
        use nalgebra::Vector3;
        let car = Subspace::span(&[Vector3::new(1.0, 0.0, 0.0), Vector3::new(0.0, 0.0, 1.0)], DEFAULT_TOLERANCE);
        let space = CommandSpace::new(car, DEFAULT_TOLERANCE, 0.5);
        let plan = |mode| {
            settings(CommandSource::Path(PlanSettings {
                start: [0.0; 3],
                pieces: vec![Piece::Line { length: 0.5 }, Piece::Arc { radius: 0.5, angle: 1.0 }],
                speed: 0.3,
                accel: 0.3,
                decel: 0.3,
                mode,
                tracking: TrackingMethod::Planned { horizon: 0.4 },
                initial_heading: None,
                steering: Vec::new(),
            }))
        };
        let refusal = |s: &Settings| {
            Planner::new(s, AlignLimits::default(), 3, Some(space), None, None).err().map(|r| r.to_string())
        };
        let why = refusal(&plan(DriveMode::FixedTheta(0.0))).unwrap_or_default();
        assert!(why.contains("fixed θ") && why.contains("segment 2 (arc)") && why.contains("needs ẏ"), "{why}");
        assert!(why.contains("translate along x_R,m and rotate about p0,m"), "{why}");
        // Tangent mode is what this formation can do; teleop is live input, checked per cycle.
        assert_eq!(refusal(&plan(DriveMode::Tangent)), None);
        let t = settings(CommandSource::Teleop(TeleopSettings { max: [0.5; 3], accel: [1.0; 3], timeout_ms: 500 }));
        assert_eq!(refusal(&t), None);
        let sideways = settings(CommandSource::Segments(vec![Segment { xi: [0.0, 0.2, 0.0], cycles: 4 }]));
        assert!(refusal(&sideways).is_some_and(|w| w.contains("segment 1 needs ẏ")));
    }

    #[test]
    fn braking_keeps_the_direction_within_the_limits_and_stands() {
        let mut xi = [0.3, 0.0, 0.6];
        let mut cycles = 0;
        while xi != [0.0; 3] {
            let next = braked_step(xi, (0.3, 1.0), 0.02);
            assert!(xi[0] - next[0] <= 0.3 * 0.02 + 1e-12 && xi[2] - next[2] <= 1.0 * 0.02 + 1e-12);
            assert!(next[0] * xi[2] - next[2] * xi[0] < 1e-12, "direction kept");
            xi = next;
            cycles += 1;
            assert!(cycles < 100);
        }
        // 0.3 m/s at 0.3 m/s²: one second.
        assert!((49..=51).contains(&cycles), "{cycles}");
        assert_eq!(braked_step([1e-9, 0.0, 0.0], (0.3, 1.0), 0.02), [0.0; 3]);
    }

    #[test]
    fn teleop_ramps_within_the_limits() {
        let t = TeleopSettings { max: [0.5, 0.5, 1.0], accel: [1.0, 1.0, 2.0], timeout_ms: 500 };
        let s = settings(CommandSource::Teleop(t));
        let mut p = Planner::new(&s, AlignLimits::default(), 4, None, None, None)
            .map_err(|e| e.to_string())
            .unwrap_or_else(|e| panic!("{e}"));
        let now = Instant::now();
        let alice = Holder { operator: crate::runtime::lease::OperatorName::new("alice").expect("valid"), session: 7 };
        let c = TeleopCommand { session: 7, seq: 1, sent_us: 0.0, xi: [2.0, 0.0, 0.0], end: false, take_over: false };
        assert!(matches!(p.teleop_input(alice, c, now), Some(LeaseNote::Acquired(h)) if h == alice));
        let mut last = 0.0;
        for k in 0..80 {
            let c = p.command(k, 0, Some(0), None, now);
            assert!(c.xi[0] - last <= 0.01 + 1e-12 && c.xi[0] <= 0.5 + 1e-12);
            last = c.xi[0];
        }
        assert!((last - 0.5).abs() < 1e-9);
    }
}
