//! A drive as a sequence of phases (settings [`CommandSource::Phases`], issue 21): robots on
//! their own paths that join into the fleet's formation, drive coupled, and part again. Planned
//! once, before the drive: every own phase coordinated (robots that join or part may touch each
//! other near their places), every join checked against the formation, every phase's planners
//! built, and the timeline of the whole drive in cycles from its start:
//!
//! ```text
//!  phase 0 (after align)  | settle | steer | phase 1 drive | settle | steer | phase 2 drive | …
//!  0 ............... E_0   E_0     O_1                 E_1    …
//! ```
//!
//! During a settle every robot stands (zero twist, wheels not rolling): the drives run out the
//! commands in flight, and at a join the master checks where every robot stands
//! ([`JoinNote`]). During a steer every robot turns its wheels for the phase's first motion (a
//! phase planner's own align, which also turns a parting robot to its path's heading). Every
//! phase change is a cycle planned here, on master time; none waits for a message.
//!
//! [`Lanes`] is the master's view on its cycle thread: each robot's command of every cycle,
//! from its own planner in an own phase, or ξ_m of the formation's planner moved into its frame
//! in a coupled phase.

use super::independent::{self, IndependentPlan};
use super::planner::{align_limits, Planner};
use mprd_common::coordination::{Lane, Schedule};
use mprd_common::fleet::Fleet;
use mprd_common::formation::Formation;
use mprd_common::limits::FormationLimits;
use mprd_common::messages::{
    CommandSource, CycleCommand, IndependentSettings, Phase, PhasedSettings, Refusal, RobotPath, Settings,
    MAX_LOOKAHEAD,
};
use mprd_common::motion::CommandSpace;
use mprd_common::subspace::DEFAULT_TOLERANCE;
use mprd_common::twist::wrap_angle;
use mprd_common::{Pose2, Twist, TwistShift};
use std::time::Instant;

/// Cycles every robot stands between two phases, beyond the drives' lag: enough for the last
/// rows in flight to run out and for every robot's state of the standing cycle to arrive.
pub const SETTLE_MARGIN_CYCLES: u64 = 3;
/// The most a robot's heading may differ from its place in the formation as planned (rad).
const JOIN_HEADING_TOLERANCE: f64 = 1e-3;

/// The master's check at a join.
#[derive(Debug, Clone)]
pub struct JoinNote {
    /// Which phase (from 1) the robots join for.
    pub phase: usize,
    /// The drive cycle (from the start) whose odometry is checked: the robots stand by then.
    pub check_at: u64,
    /// Every robot's place in the formation (Σ_I, fleet order).
    pub places: Vec<Pose2>,
    /// The formation's pose (p0,m in Σ_I) at the join.
    pub formation: Pose2,
    /// Robots given by their cells: the geometry protocol's joined robot against the fleet
    /// file (new cell contacts, the largest wheel distance); `None` for robots of model files.
    pub cells: Option<mprd_common::geometry::join::Agreement>,
}

/// Where every robot of `fleet` is given by its cells: the geometry protocol run on the cells
/// as the formation puts them together must find the robot the fleet file describes (every
/// wheel within [`mprd_common::geometry::join::AGREEMENT_TOLERANCE`] of its place). `None`
/// where a robot has only a model file.
fn join_geometry(fleet: &Fleet) -> Result<Option<mprd_common::geometry::join::Agreement>, String> {
    use mprd_common::geometry::join::{check, AGREEMENT_TOLERANCE};
    let Some(robots) =
        fleet.robots.iter().map(|r| r.cells.as_ref().map(|c| (&c.file, r.pose))).collect::<Option<Vec<_>>>()
    else {
        return Ok(None);
    };
    let models: Vec<_> = fleet.robots.iter().map(|r| &r.model).collect();
    let a = check(&robots, &models).map_err(|e| format!("the cells at the join: {e}"))?;
    if a.wheel_error_max_m > AGREEMENT_TOLERANCE {
        return Err(format!(
            "the cells at the join form a robot whose wheels lie up to {:.1} mm from where the fleet file puts them",
            a.wheel_error_max_m * 1e3
        ));
    }
    Ok(Some(a))
}

/// A join as the robots' odometry `poses` (Σ_I, fleet order) show it: the largest distance of a
/// robot from its place and which robot (fleet index), and where the robots put the formation's
/// reference point (the mean of every robot's pose composed with the inverse of its pose in the
/// formation): where the formation's odometry starts.
pub fn join_check(poses: &[Pose2], join: &JoinNote, fleet: &Fleet) -> ((f64, usize), Pose2) {
    let mut worst = (0.0f64, 0usize);
    let (mut sx, mut sy, mut ss, mut sc) = (0.0, 0.0, 0.0, 0.0);
    for (i, ((at, place), robot)) in poses.iter().zip(&join.places).zip(&fleet.robots).enumerate() {
        let off = (at.x - place.x).hypot(at.y - place.y);
        if off >= worst.0 {
            worst = (off, i);
        }
        let f = at.compose(robot.pose.relative(Pose2::IDENTITY));
        (sx, sy, ss, sc) = (sx + f.x, sy + f.y, ss + f.theta.sin(), sc + f.theta.cos());
    }
    let n = poses.len().min(join.places.len()).max(1) as f64;
    let formation = if poses.is_empty() { join.formation } else { Pose2::new(sx / n, sy / n, ss.atan2(sc)) };
    (worst, formation)
}

/// One phase of [`Lanes`].
struct LanePhase {
    /// Drive cycle at which the settle before it begins (the previous phase's end; 0 for the
    /// first, which begins after the drive's align).
    settle_from: u64,
    /// Drive cycle of its local cycle 0 (its steer begins).
    origin: u64,
    /// Its local cycles of steering before it drives (its planners' start).
    steer: u64,
    /// Whether its last command ends the drive.
    last: bool,
    kind: LaneKind,
}

enum LaneKind {
    /// Every robot's own planner.
    Own(Vec<Planner>),
    /// The formation's planner, and every robot's shift of ξ_m into its own frame.
    Coupled { planner: Box<Planner>, shifts: Vec<TwistShift> },
}

impl LanePhase {
    fn planners(&self) -> impl Iterator<Item = &Planner> {
        let (own, coupled) = match &self.kind {
            LaneKind::Own(p) => (p.as_slice(), None),
            LaneKind::Coupled { planner, .. } => (&[][..], Some(&**planner)),
        };
        own.iter().chain(coupled)
    }

    fn planners_mut(&mut self) -> impl Iterator<Item = &mut Planner> {
        let (own, coupled) = match &mut self.kind {
            LaneKind::Own(p) => (p.as_mut_slice(), None),
            LaneKind::Coupled { planner, .. } => (&mut [][..], Some(&mut **planner)),
        };
        own.iter_mut().chain(coupled)
    }
}

/// The master's planners of a drive of robots on their own paths, or of phases, owned by its
/// cycle thread. After [`Lanes::new`] nothing allocates.
pub struct Lanes {
    phases: Vec<LanePhase>,
    /// The master robot's lane.
    own: usize,
    /// Robots (lanes 0..n); lane n is the formation's odometry.
    n: usize,
    /// Every robot's newest odometry, and the formation's: cycle (from align), pose in Σ_I.
    odometry: Vec<Option<(u64, Pose2)>>,
    /// Every robot's commands of the window being published, robot after robot.
    window: Vec<CycleCommand>,
    cycle_us: u64,
}

impl Lanes {
    /// One phase of robots on their own paths: every robot's planner (fleet order), the master
    /// robot's at `own`.
    pub fn single(planners: Vec<Planner>, own: usize, cycle_us: u32) -> Self {
        let phase = LanePhase { settle_from: 0, origin: 0, steer: 0, last: true, kind: LaneKind::Own(planners) };
        Self::new(vec![phase], own, cycle_us)
    }

    fn new(phases: Vec<LanePhase>, own: usize, cycle_us: u32) -> Self {
        let n = match phases.first().map(|p| &p.kind) {
            Some(LaneKind::Own(p)) => p.len(),
            Some(LaneKind::Coupled { shifts, .. }) => shifts.len(),
            None => 0,
        };
        Lanes {
            phases,
            own: own.min(n.saturating_sub(1)),
            n,
            odometry: vec![None; n + 1],
            window: Vec::with_capacity(n * (MAX_LOOKAHEAD as usize + 1)),
            cycle_us: cycle_us as u64,
        }
    }

    /// The first phase's planner of the master robot (or the formation's).
    pub fn own(&self) -> Option<&Planner> {
        let first = self.phases.first()?;
        match &first.kind {
            LaneKind::Own(p) => p.get(self.own),
            LaneKind::Coupled { planner, .. } => Some(planner),
        }
    }

    /// The odometry of `lane` (a robot, or the formation at lane = robots) after cycle `k`
    /// (older or not finite ones are ignored).
    pub fn odometry(&mut self, lane: usize, k: u64, pose: Pose2) {
        let Some(slot) = self.odometry.get_mut(lane) else { return };
        let finite = [pose.x, pose.y, pose.theta].iter().all(|v| v.is_finite());
        if finite && slot.is_none_or(|(old, _)| k > old) {
            *slot = Some((k, pose));
        }
    }

    /// The phase cycle `k` belongs to and the cycle (from align) of its local cycle 0 (`None`
    /// for the first phase, whose planners count from align); `None` during a settle.
    fn locate(&self, k: u64, start_k: Option<u64>) -> Option<(usize, Option<u64>)> {
        let Some(s) = start_k else { return Some((0, None)) };
        let j = k.saturating_sub(s);
        let p = (1..self.phases.len()).rev().find(|&p| k >= s && j >= self.phases[p].settle_from).unwrap_or(0);
        if p > 0 && j < self.phases[p].origin {
            return None;
        }
        Some((p, (p > 0).then(|| s + self.phases[p].origin)))
    }

    /// Robot `lane`'s command of cycle `k` (counted from the align instant `align_at_us`, the
    /// drive starting at `start_k` once started).
    pub fn command(
        &mut self,
        lane: usize,
        k: u64,
        align_at_us: u64,
        start_k: Option<u64>,
        now: Instant,
    ) -> CycleCommand {
        let cycle_us = self.cycle_us;
        let hold = |k: u64| CycleCommand {
            k,
            t_us: align_at_us.saturating_add(k.saturating_mul(cycle_us)),
            xi: [0.0; 3],
            align: false,
            roll: false,
            last: false,
        };
        let Some((p, origin)) = self.locate(k, start_k) else { return hold(k) };
        let n = self.n;
        let odometry = |lane: usize| {
            let o = self.odometry.get(lane).copied().flatten()?;
            match origin {
                None => Some(o),
                Some(at) => o.0.checked_sub(at).map(|c| (c, o.1)),
            }
        };
        let (own_odometry, formation_odometry) = (odometry(lane), odometry(n));
        let phase = &mut self.phases[p];
        let (local, at_us, start) = match origin {
            None => (k, align_at_us, start_k),
            Some(at) => (k - at, align_at_us.saturating_add(at.saturating_mul(cycle_us)), Some(phase.steer)),
        };
        let mut c = match &mut phase.kind {
            LaneKind::Own(planners) => match planners.get_mut(lane) {
                Some(planner) => planner.command(local, at_us, start, own_odometry, now),
                None => return hold(k),
            },
            LaneKind::Coupled { planner, shifts } => {
                let c = planner.command(local, at_us, start, formation_odometry, now);
                let Some(shift) = shifts.get(lane) else { return hold(k) };
                let xi = shift.apply(Twist::new(c.xi[0], c.xi[1], c.xi[2]));
                CycleCommand { xi: [xi.vx, xi.vy, xi.omega], ..c }
            }
        };
        c.k = k;
        if origin.is_some() {
            c.align = false;
        }
        c.last &= phase.last;
        c
    }

    /// The master robot's command of cycle `k`.
    pub fn own_command(&mut self, k: u64, align_at_us: u64, start_k: Option<u64>, now: Instant) -> CycleCommand {
        self.command(self.own, k, align_at_us, start_k, now)
    }

    /// Every robot's commands of cycles `from..=to`, robot after robot in the fleet's order
    /// ([`mprd_common::messages::XiWindow::robots`]).
    pub fn window(
        &mut self,
        from: u64,
        to: u64,
        align_at_us: u64,
        start_k: Option<u64>,
        now: Instant,
    ) -> &[CycleCommand] {
        let mut window = std::mem::take(&mut self.window);
        window.clear();
        for lane in 0..self.n {
            for k in from..=to.min(from + MAX_LOOKAHEAD as u64) {
                window.push(self.command(lane, k, align_at_us, start_k, now));
            }
        }
        self.window = window;
        &self.window
    }

    /// Every robot brakes to a standstill (a fault anywhere: the schedule holds only if all
    /// follow it, and standing keeps every gap), in every phase.
    pub fn brake(&mut self) {
        for phase in &mut self.phases {
            for p in phase.planners_mut() {
                p.brake();
            }
        }
    }

    /// Whether every robot stands in cycle `k` after braking: every planner of the phase of
    /// cycle `k` commands a standstill by then (a settle's commands stand; a later phase's
    /// commands after a brake are all zero).
    pub fn braked_by(&self, k: u64, start_k: Option<u64>) -> bool {
        let braking = self.phases.iter().flat_map(LanePhase::planners).any(Planner::braking);
        match self.locate(k, start_k) {
            None => braking,
            Some((p, origin)) => {
                let local = origin.map_or(k, |at| k.saturating_sub(at));
                braking && self.phases[p].planners().all(|planner| planner.braked_by(local))
            }
        }
    }

    /// Cycles whose command had to be reconfigured onto a B_i or B_m, over all planners.
    pub fn reconfigured(&self) -> u64 {
        self.phases.iter().flat_map(LanePhase::planners).map(Planner::reconfigured).sum()
    }

    /// The largest change of a reconfigured command (m/s, weighted metric).
    pub fn reconfigured_max_distance(&self) -> f64 {
        self.phases.iter().flat_map(LanePhase::planners).map(Planner::reconfigured_max_distance).fold(0.0, f64::max)
    }

    /// The first reconfigured command of any planner: (its local cycle, requested, executed).
    pub fn first_reconfiguration(&self) -> Option<(u64, [f64; 3], [f64; 3])> {
        self.phases.iter().flat_map(LanePhase::planners).filter_map(Planner::first_reconfiguration).min_by_key(|f| f.0)
    }
}

/// What a phase of the plan spans (drive cycles from the start).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhaseSpan {
    /// Whether the robots drive coupled.
    pub coupled: bool,
    /// Its first cycle (its settle's, after the first phase).
    pub from: u64,
    /// The cycle after its last.
    pub to: u64,
}

/// A planned drive of phases.
pub struct PhasedPlan {
    /// The settings as planned, which the master installs and forwards to the slaves: with the
    /// drive's length, and every path that begins where its robot stands resolved to that pose.
    pub settings: Settings,
    /// The master's planners.
    pub lanes: Lanes,
    /// Every robot's planned poses (Σ_I), one per drive cycle from the start, fleet order.
    pub poses: Vec<(String, Vec<Pose2>)>,
    /// The fewest align cycles the first phase needs.
    pub align_cycles: u64,
    /// Cycles of the drive.
    pub cycles: u64,
    /// Every phase's span.
    pub spans: Vec<PhaseSpan>,
    /// Every join's check.
    pub joins: Vec<JoinNote>,
    /// Every own phase's lanes and schedule.
    pub schedules: Vec<(Vec<Lane>, Schedule)>,
    /// The coordinator's time over every own phase (ms).
    pub plan_ms: f64,
    /// Every robot's pose before align (Σ_I), fleet order.
    pub initial: Vec<Pose2>,
    /// Whether a planner turns a robot at align.
    pub turns: bool,
    /// When the last robot stands at its end (s from the start).
    pub makespan_s: f64,
    /// The drive's phases without coordination: every own phase's longest drive alone and
    /// every coupled phase's drive (s).
    pub longest_alone_s: f64,
}

/// The plan of one phase of robots on their own paths (`settings` of
/// [`CommandSource::Independent`], planned as `plan`) as a drive of phases.
pub fn single(settings: &Settings, plan: IndependentPlan) -> PhasedPlan {
    let IndependentPlan { planners, poses, lanes, schedule, cycles, plan_ms, longest_alone_s } = plan;
    let mut planned = settings.clone();
    if let CommandSource::Independent(ind) = &mut planned.source {
        ind.cycles = cycles;
    }
    PhasedPlan {
        settings: planned,
        align_cycles: planners.iter().map(Planner::align_cycles).max().unwrap_or(0),
        turns: planners.iter().any(Planner::turns),
        initial: planners.iter().map(Planner::initial).collect(),
        lanes: Lanes::single(planners, 0, settings.cycle_us),
        poses,
        cycles,
        spans: vec![PhaseSpan { coupled: false, from: 0, to: cycles }],
        joins: Vec::new(),
        makespan_s: schedule.makespan,
        schedules: vec![(lanes, schedule)],
        plan_ms,
        longest_alone_s,
    }
}

/// A phase's robots as a drive of robots on their own paths.
fn own_settings(settings: &Settings, p: &PhasedSettings, robots: Vec<RobotPath>) -> Settings {
    let source = CommandSource::Independent(IndependentSettings { clearance: p.clearance, robots, cycles: 0 });
    Settings { source, ..settings.clone() }
}

/// Plans a drive of phases for `fleet`; a refusal names the phase, the robot and why.
pub fn plan(settings: &Settings, fleet: &Fleet) -> Result<PhasedPlan, Refusal> {
    let Some(CommandSource::Phases(p)) = Some(&settings.source) else {
        return Err(Refusal::Failed("not a drive of phases".into()));
    };
    if !p.phases.iter().any(|ph| matches!(ph, Phase::Own(_))) {
        return Err(Refusal::Settings("phase: a drive of phases needs a phase on the robots' own paths".into()));
    }
    let n = fleet.robots.len();
    let lag = fleet.robots.iter().map(|r| settings.drive_lag_for(&r.model)).max().unwrap_or(0) as u64;
    let settle = lag + SETTLE_MARGIN_CYCLES;
    let mut phases = Vec::with_capacity(p.phases.len());
    let mut poses: Vec<Vec<Pose2>> = vec![Vec::new(); n];
    let (mut spans, mut joins, mut schedules) = (Vec::new(), Vec::new(), Vec::new());
    let (mut plan_ms, mut align_cycles, mut turns, mut alone_s) = (0.0, 0u64, false, 0.0);
    let mut initial = Vec::new();
    let mut planned_phases = p.phases.clone();
    // Where every robot stands at the end of the phase before (Σ_I).
    let mut standing: Vec<Pose2> = Vec::new();
    let mut end = 0u64;
    for (i, phase) in p.phases.iter().enumerate() {
        let refused = |e: Refusal| {
            let why = match e {
                Refusal::Settings(why) => why,
                other => other.to_string(),
            };
            Refusal::Settings(format!("phase {}: {why}", i + 1))
        };
        let (settle_from, origin) = if i == 0 { (0, 0) } else { (end, end + settle) };
        let next_coupled = matches!(p.phases.get(i + 1), Some(Phase::Coupled(_)));
        let after_coupled = i > 0 && matches!(p.phases[i - 1], Phase::Coupled(_));
        let (kind, steer, drive) = match phase {
            Phase::Own(robots) => {
                // A path after the first phase that gives a heading begins where the robot stands.
                let mut resolved = robots.clone();
                for r in &mut resolved {
                    let Some(heading) = r.heading.take() else { continue };
                    let at =
                        fleet.robots.iter().position(|m| m.name == r.robot).and_then(|k| standing.get(k)).ok_or_else(
                            || refused(Refusal::Settings(format!("robot '{}': nowhere to begin", r.robot))),
                        )?;
                    r.plan.start = [at.x, at.y, heading];
                    r.plan.initial_heading = Some(at.theta);
                }
                let own = own_settings(settings, p, resolved.clone());
                planned_phases[i] = Phase::Own(resolved);
                let contact = (after_coupled.then_some(p.dock_approach), next_coupled.then_some(p.dock_approach));
                let plan = independent::plan_with_contact(&own, fleet, contact).map_err(refused)?;
                plan_ms += plan.plan_ms;
                alone_s += plan.longest_alone_s;
                let IndependentPlan { planners, poses: planned, lanes, schedule, cycles, .. } = plan;
                if i > 0 {
                    // Every robot begins where it stands (within the join's tolerance of its
                    // place in the formation it leaves, which it was checked against).
                    for (k, planner) in planners.iter().enumerate() {
                        let (at, from) = (standing[k], planner.initial());
                        if (at.x - from.x).hypot(at.y - from.y) > 1e-6 {
                            return Err(refused(Refusal::Settings(format!(
                                "robot '{}': its path begins at ({:.3}, {:.3}), but it stands at ({:.3}, {:.3}): give `heading` instead of `start`",
                                fleet.robots[k].name, from.x, from.y, at.x, at.y
                            ))));
                        }
                    }
                }
                let steer = if i == 0 { 0 } else { planners.iter().map(Planner::align_cycles).max().unwrap_or(0) };
                if i == 0 {
                    align_cycles = planners.iter().map(Planner::align_cycles).max().unwrap_or(0);
                    turns = planners.iter().any(Planner::turns);
                    initial = planners.iter().map(Planner::initial).collect();
                }
                for (k, (_, planned)) in planned.iter().enumerate() {
                    let first = planned.first().copied().unwrap_or_default();
                    let stand = standing.get(k).copied().unwrap_or(first);
                    poses[k].extend(std::iter::repeat_n(stand, (origin - settle_from) as usize));
                    poses[k].extend(std::iter::repeat_n(first, steer as usize));
                    poses[k].extend(planned.iter().take(cycles as usize));
                }
                standing = planned.iter().map(|(_, p)| p.last().copied().unwrap_or_default()).collect();
                schedules.push((lanes, schedule));
                (LaneKind::Own(planners), steer, cycles)
            }
            Phase::Coupled(path) => {
                let coupled = Settings { source: CommandSource::Path(path.clone()), ..settings.clone() };
                let profiled = path.profiled().map_err(|e| refused(Refusal::Settings(format!("path: {e}"))))?;
                let limits = FormationLimits::of_fleet(fleet, coupled.max_speed);
                coupled
                    .check_limits(&limits, Some(&profiled))
                    .map_err(|e| refused(Refusal::Settings(e.to_string())))?;
                let b = Formation::of_fleet(fleet, DEFAULT_TOLERANCE).spaces.b;
                let space = CommandSpace::new(b, DEFAULT_TOLERANCE, coupled.characteristic_length);
                let align = align_limits(fleet.robots.iter().map(|r| (&r.model, r.pose)), coupled.max_speed);
                let planner = Planner::new(&coupled, align, lag as usize, Some(space), Some(limits), Some(profiled))
                    .map_err(refused)?;
                let formation = planner.initial();
                let places: Vec<Pose2> = fleet.robots.iter().map(|r| formation.compose(r.pose)).collect();
                if i > 0 {
                    for (k, place) in places.iter().enumerate() {
                        let at = standing[k];
                        let off = (at.x - place.x).hypot(at.y - place.y);
                        let turned = wrap_angle(at.theta - place.theta).abs();
                        if off > p.dock_tolerance || turned > JOIN_HEADING_TOLERANCE {
                            return Err(refused(Refusal::Settings(format!(
                                "robot '{}' ends phase {i} at ({:.3}, {:.3}, θ {:.3}), {:.1} mm and {:.2}° from its place in the formation ({:.3}, {:.3}, θ {:.3}; tolerance {:.1} mm)",
                                fleet.robots[k].name, at.x, at.y, at.theta, off * 1e3, turned.to_degrees(),
                                place.x, place.y, place.theta, p.dock_tolerance * 1e3
                            ))));
                        }
                    }
                    let cells = join_geometry(fleet).map_err(|e| refused(Refusal::Settings(e)))?;
                    joins.push(JoinNote {
                        phase: i + 1,
                        check_at: settle_from + settle - 1,
                        places: places.clone(),
                        formation,
                        cells,
                    });
                }
                let steer = if i == 0 { 0 } else { planner.align_cycles() };
                if i == 0 {
                    align_cycles = planner.align_cycles();
                    turns = planner.turns();
                    initial = fleet.robots.iter().map(|r| formation.compose(r.pose)).collect();
                }
                let drive = planner.drive_cycles();
                alone_s += drive as f64 * settings.cycle_us as f64 * 1e-6;
                for (k, robot) in fleet.robots.iter().enumerate() {
                    let stand = standing.get(k).copied().unwrap_or(places[k]);
                    poses[k].extend(std::iter::repeat_n(stand, (origin - settle_from) as usize));
                    poses[k].extend(std::iter::repeat_n(places[k], steer as usize));
                    poses[k].extend(
                        (0..drive as usize).map(|j| planner.planned(j).unwrap_or(formation).compose(robot.pose)),
                    );
                }
                let last = planner.planned(drive as usize).unwrap_or(formation);
                standing = fleet.robots.iter().map(|r| last.compose(r.pose)).collect();
                let shifts = fleet.robots.iter().map(|r| TwistShift::formation_to_robot(r.pose)).collect();
                (LaneKind::Coupled { planner: Box::new(planner), shifts }, steer, drive)
            }
        };
        end = origin + steer + drive;
        spans.push(PhaseSpan { coupled: matches!(phase, Phase::Coupled(_)), from: settle_from, to: end });
        phases.push(LanePhase { settle_from, origin, steer, last: i + 1 == p.phases.len(), kind });
    }
    for (k, planned) in poses.iter_mut().enumerate() {
        let last = planned.last().copied().or_else(|| standing.get(k).copied()).unwrap_or_default();
        planned.push(last);
    }
    let own = 0;
    let source = CommandSource::Phases(PhasedSettings { phases: planned_phases, cycles: end, ..p.clone() });
    Ok(PhasedPlan {
        settings: Settings { source, ..settings.clone() },
        lanes: Lanes::new(phases, own, settings.cycle_us),
        poses: fleet.robots.iter().map(|r| r.name.clone()).zip(poses).collect(),
        align_cycles,
        cycles: end,
        spans,
        joins,
        schedules,
        plan_ms,
        initial,
        turns,
        makespan_s: end as f64 * settings.cycle_us as f64 * 1e-6,
        longest_alone_s: alone_s,
    })
}

/// A phase's robots (resolved: every path beginning at its start) as settings of robots on
/// their own paths, for a node that checks its own path.
pub fn phase_settings(settings: &Settings, phase: usize) -> Option<Settings> {
    let CommandSource::Phases(p) = &settings.source else { return None };
    match p.phases.get(phase)? {
        Phase::Own(robots) => Some(own_settings(settings, p, robots.clone())),
        Phase::Coupled(path) => Some(Settings { source: CommandSource::Path(path.clone()), ..settings.clone() }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mprd_common::messages::{PlanSettings, DEFAULT_DOCK_APPROACH, DEFAULT_DOCK_TOLERANCE};
    use mprd_common::path::{DriveMode, Piece};
    use mprd_common::tracking::TrackingMethod;

    fn pair() -> Fleet {
        let file = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/examples/pair.toml");
        crate::files::load_fleet(&file).unwrap_or_else(|e| panic!("{e}"))
    }

    fn line(start: [f64; 3], length: f64) -> PlanSettings {
        PlanSettings {
            start,
            pieces: vec![Piece::Line { length }],
            speed: 0.3,
            accel: 0.3,
            decel: 0.3,
            mode: DriveMode::FixedTheta(0.0),
            tracking: TrackingMethod::Planned { horizon: 0.4 },
            initial_heading: None,
            steering: Vec::new(),
        }
    }

    fn own(robot: &str, plan: PlanSettings, heading: Option<f64>) -> RobotPath {
        RobotPath { robot: robot.into(), plan, heading }
    }

    /// In from 1 m each side, coupled 1 m along x, out 0.5 m each side; `slave_end` is where the
    /// slave's path in ends (its place: 0.346667).
    fn phases(slave_end: f64) -> Settings {
        let pi = std::f64::consts::PI;
        let p = PhasedSettings {
            clearance: 0.1,
            dock_tolerance: DEFAULT_DOCK_TOLERANCE,
            dock_approach: DEFAULT_DOCK_APPROACH,
            phases: vec![
                Phase::Own(vec![
                    own("master", line([-1.26, 0.0, 0.0], 1.0), None),
                    own("slave", line([slave_end + 1.0, 0.0, pi], 1.0), None),
                ]),
                Phase::Coupled(line([0.0, 0.0, 0.0], 1.0)),
                Phase::Own(vec![
                    own("master", line([0.0; 3], 0.5), Some(pi)),
                    own("slave", line([0.0; 3], 0.5), Some(0.0)),
                ]),
            ],
            cycles: 0,
        };
        Settings { source: CommandSource::Phases(p), ..Settings::default() }.for_fleet(&pair())
    }

    #[test]
    fn a_drive_of_phases_joins_at_the_places_and_parts_where_the_formation_left_the_robots() {
        let fleet = pair();
        let settings = phases(0.346667);
        let plan = plan(&settings, &fleet).unwrap_or_else(|e| panic!("{e}"));
        let dt = settings.cycle_us as f64 * 1e-6;
        // Three phases, back to back.
        assert_eq!(plan.spans.len(), 3);
        assert_eq!(plan.spans[0].from, 0);
        for w in plan.spans.windows(2) {
            assert_eq!(w[0].to, w[1].from, "{:?}", plan.spans);
        }
        assert_eq!(plan.spans[2].to, plan.cycles);
        // Every robot's planned poses: one per cycle, no jump beyond its speed.
        for (name, poses) in &plan.poses {
            assert_eq!(poses.len() as u64, plan.cycles + 1, "{name}");
            for w in poses.windows(2) {
                assert!((w[1].x - w[0].x).hypot(w[1].y - w[0].y) <= 0.3 * dt + 1e-6, "{name}: {w:?}");
            }
        }
        // The join: every robot at its place at the check, which falls in the settle.
        assert_eq!(plan.joins.len(), 1);
        let join = &plan.joins[0];
        assert!((plan.spans[1].from..plan.spans[1].from + 10).contains(&join.check_at), "{join:?}");
        for (i, (name, poses)) in plan.poses.iter().enumerate() {
            let (at, place) = (poses[join.check_at as usize], join.places[i]);
            assert!((at.x - place.x).hypot(at.y - place.y) < 1e-6, "{name}: {at:?} vs {place:?}");
            assert!((place.x - fleet.robots[i].pose.x).abs() < 1e-9, "the formation starts at the origin");
        }
        // They part from where the coupled phase left them: 1 m along x, then apart.
        let ends: Vec<Pose2> = plan.poses.iter().map(|(_, p)| *p.last().unwrap_or(&Pose2::IDENTITY)).collect();
        assert!(
            (ends[0].x - (1.0 - 0.26 - 0.5)).abs() < 1e-4 && (ends[1].x - (1.0 + 0.346667 + 0.5)).abs() < 1e-4,
            "{ends:?}"
        );
        // The forwarded settings: the drive's length, and the parting paths' starts resolved.
        let Some(CommandSource::Phases(p)) = Some(&plan.settings.source) else { panic!("phases") };
        assert_eq!(p.cycles, plan.cycles);
        let Phase::Own(out) = &p.phases[2] else { panic!("own") };
        assert!(out.iter().all(|r| r.heading.is_none()));
        assert!(
            (out[0].plan.start[0] - 0.74).abs() < 1e-6 && (out[0].plan.start[2] - std::f64::consts::PI).abs() < 1e-9
        );
    }

    #[test]
    fn robots_given_by_their_cells_join_into_the_robot_their_fleet_file_describes() {
        let file = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/examples/pair-cells.toml");
        let fleet = crate::files::load_fleet(&file).unwrap_or_else(|e| panic!("{e}"));
        let a = join_geometry(&fleet).unwrap_or_else(|e| panic!("{e}")).unwrap_or_else(|| panic!("checked"));
        assert!(a.contacts >= 1 && a.wheel_error_max_m < 1e-3, "{a:?}");
        // The same cells placed 5 mm off: the protocol's robot is not the fleet file's.
        let mut off = fleet.clone();
        off.robots[1].pose.y += 0.005;
        let why = join_geometry(&off).err().unwrap_or_default();
        assert!(why.contains("the cells at the join"), "{why}");
        assert_eq!(join_geometry(&pair()), Ok(None), "model files: nothing to check");
    }

    #[test]
    fn a_robot_whose_path_ends_off_its_place_is_refused_naming_it_and_by_how_much() {
        let why = plan(&phases(0.366667), &pair()).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(why.contains("phase 2") && why.contains("robot 'slave'") && why.contains("20.0 mm"), "{why}");
    }

    #[test]
    fn the_lanes_stand_between_phases_and_move_every_robot_with_the_formation_when_coupled() {
        let fleet = pair();
        let settings = phases(0.346667);
        let plan = plan(&settings, &fleet).unwrap_or_else(|e| panic!("{e}"));
        let now = Instant::now();
        let start = 60;
        let settle = plan.spans[1].from + start;
        let plan_spans = plan.spans.clone();
        let mut lanes = plan.lanes;
        let mut first_last = None;
        for k in 0..start + plan.cycles + 10 {
            let master = lanes.command(0, k, 0, Some(start), now);
            let slave = lanes.command(1, k, 0, Some(start), now);
            assert_eq!((master.k, master.t_us), (k, k * settings.cycle_us as u64));
            if master.last && first_last.is_none() {
                first_last = Some(k);
            }
            if (settle..settle + SETTLE_MARGIN_CYCLES).contains(&k) {
                assert!(master.xi == [0.0; 3] && !master.roll && slave.xi == [0.0; 3], "cycle {k} stands");
            }
            let in_coupled = (start + plan_spans[1].from..start + plan_spans[1].to).contains(&k);
            if in_coupled && master.roll {
                // One rigid motion: each robot's twist is ξ_m moved into its frame.
                let (pm, ps) = (fleet.robots[0].pose, fleet.robots[1].pose);
                let back = TwistShift::formation_to_robot(pm.relative(Pose2::IDENTITY));
                let xi_m = back.apply(Twist::new(master.xi[0], master.xi[1], master.xi[2]));
                let expected = TwistShift::formation_to_robot(ps).apply(xi_m);
                assert!(
                    (expected.vx - slave.xi[0]).abs() < 1e-9 && (expected.vy - slave.xi[1]).abs() < 1e-9,
                    "cycle {k}"
                );
            }
        }
        // Only the last phase ends the drive, at its planned end.
        assert_eq!(first_last, Some(start + plan.cycles - 1));
    }

    #[test]
    fn a_join_names_the_farthest_robot_and_puts_the_formation_where_the_robots_stand() {
        let fleet = pair();
        let places: Vec<Pose2> = fleet.robots.iter().map(|r| Pose2::new(1.0, 2.0, 0.5).compose(r.pose)).collect();
        let join = JoinNote {
            phase: 2,
            check_at: 10,
            places: places.clone(),
            formation: Pose2::new(1.0, 2.0, 0.5),
            cells: None,
        };
        let poses = [places[0], Pose2::new(places[1].x + 0.003, places[1].y - 0.004, places[1].theta)];
        let ((worst, robot), formation) = join_check(&poses, &join, &fleet);
        assert!((worst - 0.005).abs() < 1e-9 && robot == 1, "{worst} {robot}");
        assert!((formation.x - 1.0015).abs() < 1e-9 && (formation.y - 1.998).abs() < 1e-9, "{formation:?}");
    }
}
