//! New settings, checked and planned off the actor's loop (SPEC §2 "save settings"): the plan
//! check, B_m and the path's profile take time linear in the plan's size, up to the documented
//! limits (README, "Limits"), and run on a blocking thread while the actor goes on answering
//! `stop` and `status`. A plain function of its inputs: what it returns, the actor only installs.

use super::faults::FaultMonitor;
use super::independent;
use super::phases::{self, Lanes};
use super::planner::{align_limits, Planner};
use mprd_common::fleet::{Fleet, FleetRobot};
use mprd_common::formation::Formation;
use mprd_common::limits::FormationLimits;
use mprd_common::messages::{CommandSource, Refusal, Role, Settings};
use mprd_common::motion::CommandSpace;
use mprd_common::subspace::DEFAULT_TOLERANCE;
use mprd_common::{Pose2, RobotModel};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// Why settings were not installed when a stop came while they were prepared.
pub const STOPPED: &str = "settings ended by a stop: not installed";

/// What a node is, for preparing its settings.
#[derive(Clone)]
pub struct Preparer {
    /// This robot's name.
    pub robot: String,
    /// Its role.
    pub role: Role,
    /// Its model.
    pub model: RobotModel,
    /// The fleet (master).
    pub fleet: Option<Arc<Fleet>>,
}

/// Settings ready to install.
pub struct Prepared {
    /// The settings, checked.
    pub settings: Settings,
    /// This robot's pose in Σ_R,m.
    pub pose: Pose2,
    /// The master's plan.
    pub planner: Option<Box<Planner>>,
    /// The master's view of wheel faults during the drive.
    pub fault_monitor: Option<FaultMonitor>,
    /// The fewest align cycles before the drive may start.
    pub align_cycles_needed: u64,
    /// Cycles of the drive (`u64::MAX` for teleop).
    pub drive_cycles: u64,
    /// For the reply: the cycle time and the drive's length.
    pub summary: String,
    /// The master's planners of a drive of robots on their own paths.
    pub lanes: Option<Box<Lanes>>,
    /// The master's record of that drive's plan.
    pub independent: Option<IndependentNote>,
}

/// What the master keeps of a planned drive of robots on their own paths, for the record and
/// the report.
#[derive(Debug, Clone)]
pub struct IndependentNote {
    /// Every robot's planned poses (Σ_I, one per drive cycle from the first), fleet order.
    pub poses: Vec<(String, Vec<Pose2>)>,
    /// Every robot's pose before align (Σ_I), fleet order: its odometry starts there.
    pub initial: Vec<Pose2>,
    /// When the last robot arrives (s).
    pub makespan_s: f64,
    /// The longest drive alone (s).
    pub longest_alone_s: f64,
    /// The coordinator's time (ms).
    pub plan_ms: f64,
    /// The smallest footprint gap of the schedule (m; infinite: none came near).
    pub min_gap_m: f64,
    /// The least gap asked for (m).
    pub clearance_m: f64,
    /// How far a robot may stand from its place when it joins (m).
    pub dock_tolerance_m: f64,
    /// Within how far of their places robots that join or part may touch (m).
    pub dock_approach_m: f64,
    /// Every join's check.
    pub joins: Vec<phases::JoinNote>,
    /// Every phase's span.
    pub spans: Vec<phases::PhaseSpan>,
}

impl Preparer {
    /// Checks `settings` for this node at `pose` (Σ_R,m) and, on the master, plans the drive:
    /// values, the wheels' limits (every robot's on the master, its own on a slave), B_m. Once
    /// the node's stop count `stops` leaves `epoch` (a stop), it gives up before its next step
    /// (each walks the path's profile once at most) with [`STOPPED`].
    pub fn prepare(
        &self,
        settings: Settings,
        pose: [f64; 3],
        stops: &AtomicU64,
        epoch: u64,
    ) -> Result<Prepared, Refusal> {
        let go_on =
            || if stops.load(Ordering::SeqCst) != epoch { Err(Refusal::Failed(STOPPED.into())) } else { Ok(()) };
        settings.validate().map_err(|e| Refusal::Settings(e.to_string()))?;
        go_on()?;
        if !pose.iter().all(|v| v.is_finite() && v.abs() <= 1e3) {
            return Err(Refusal::Settings(format!("pose {pose:?}: must be finite, within 1 km")));
        }
        let pose = Pose2::new(pose[0], pose[1], pose[2]);
        let master = match (&self.fleet, self.role) {
            (Some(fleet), Role::Master) => Some(fleet),
            _ => None,
        };
        if matches!(settings.source, CommandSource::Independent(_) | CommandSource::Phases(_)) {
            return self.prepare_independent(settings, master.map(|f| &**f), pose, go_on);
        }
        let limits = match master {
            Some(fleet) => FormationLimits::of_fleet(fleet, settings.max_speed),
            None => FormationLimits::of_robot(&self.robot, &self.model, pose, settings.max_speed),
        };
        // A path's profile is built once here and walked by every check below.
        let path =
            settings.plan().map(|p| p.profiled()).transpose().map_err(|e| Refusal::Settings(format!("path: {e}")))?;
        go_on()?;
        settings.check_limits(&limits, path.as_ref()).map_err(|e| Refusal::Settings(e.to_string()))?;
        go_on()?;
        let drive_cycles = match (settings.teleop(), &path) {
            (Some(_), _) => u64::MAX,
            (None, Some(p)) => p.profile.cycles(settings.cycle_us as f64 * 1e-6) as u64,
            (None, None) => settings.drive_cycles(),
        };
        let cycles = match settings.teleop() {
            Some(_) => "teleoperated".to_string(),
            None => format!("{drive_cycles} drive cycles"),
        };
        let (planner, fault_monitor) = match master {
            Some(fleet) => {
                let align = align_limits(fleet.robots.iter().map(|r| (&r.model, r.pose)), settings.max_speed);
                // B_m of the fleet as defined: a plan outside it is refused before anything moves.
                let b = Formation::of_fleet(fleet, DEFAULT_TOLERANCE).spaces.b;
                let space = CommandSpace::new(b, DEFAULT_TOLERANCE, settings.characteristic_length);
                // The formation's lag (`Settings::for_fleet` set it from every robot's drives).
                let lag = settings.drive_lag_for(&self.model);
                let monitor = FaultMonitor::new(fleet, &settings, path.clone()).map_err(Refusal::Settings)?;
                go_on()?;
                let planner = Planner::new(&settings, align, lag, Some(space), Some(limits.clone()), path)?;
                (Some(Box::new(planner)), Some(monitor))
            }
            None => (None, None),
        };
        let align_cycles_needed = planner.as_ref().map_or(0, |p| p.align_cycles());
        let turn = if planner.as_ref().is_some_and(|p| p.turns()) { ", align turns the formation" } else { "" };
        let summary = format!("T_d = {:.1} ms, {cycles}{turn}", settings.cycle_us as f64 / 1000.0);
        Ok(Prepared {
            settings,
            pose,
            planner,
            fault_monitor,
            align_cycles_needed,
            drive_cycles,
            summary,
            lanes: None,
            independent: None,
        })
    }

    /// Robots on their own paths: the master checks and coordinates every robot's path and
    /// plans each ([`independent::plan`]); a slave checks its own path against its own wheels
    /// ([`independent::check_robot`]). Every robot executes its own twist: its pose in Σ_R,m
    /// is the origin.
    fn prepare_independent(
        &self,
        settings: Settings,
        fleet: Option<&Fleet>,
        pose: Pose2,
        go_on: impl Fn() -> Result<(), Refusal>,
    ) -> Result<Prepared, Refusal> {
        let ms = settings.cycle_us as f64 / 1000.0;
        let Some(fleet) = fleet else {
            let me =
                FleetRobot { name: self.robot.clone(), model: self.model.clone(), pose: Pose2::IDENTITY, cells: None };
            let phases = match &settings.source {
                CommandSource::Phases(p) => p.phases.len(),
                _ => 0,
            };
            if phases == 0 {
                independent::check_robot(&settings, &me)?;
            }
            for i in 0..phases {
                let named = |e: Refusal| Refusal::Settings(format!("phase {}: {e}", i + 1));
                let Some(phase) = phases::phase_settings(&settings, i) else { continue };
                if phase.independent().is_some() {
                    independent::check_robot(&phase, &me).map_err(named)?;
                } else {
                    // A coupled phase: this robot's wheels at its place in the formation.
                    let limits = FormationLimits::of_robot(&self.robot, &self.model, pose, settings.max_speed);
                    phase.check_limits(&limits, None).map_err(|e| named(Refusal::Settings(e.to_string())))?;
                }
                go_on()?;
            }
            let drive_cycles = settings.drive_cycles();
            let what = if phases > 0 { format!("{phases} phases") } else { "its own path".into() };
            let summary = format!("T_d = {ms:.1} ms, {drive_cycles} drive cycles, {what}");
            return Ok(Prepared {
                settings,
                pose: Pose2::IDENTITY,
                planner: None,
                fault_monitor: None,
                align_cycles_needed: 0,
                drive_cycles,
                summary,
                lanes: None,
                independent: None,
            });
        };
        go_on()?;
        let (plan, clearance_m, (dock_tolerance_m, dock_approach_m)) = match &settings.source {
            CommandSource::Phases(p) => {
                (phases::plan(&settings, fleet)?, p.clearance, (p.dock_tolerance, p.dock_approach))
            }
            _ => {
                let clearance = settings.independent().map_or(0.0, |i| i.clearance);
                (phases::single(&settings, independent::plan(&settings, fleet)?), clearance, (0.0, 0.0))
            }
        };
        let settings = plan.settings.clone();
        go_on()?;
        let min_gap_m = plan.schedules.iter().map(|(_, s)| s.min_gap).fold(f64::INFINITY, f64::min);
        let turns = if plan.turns { ", align turns a robot" } else { "" };
        let gap = if min_gap_m.is_finite() {
            format!("smallest gap {min_gap_m:.3} m")
        } else {
            "no two robots come near".into()
        };
        let cells: String = plan
            .joins
            .iter()
            .filter_map(|j| {
                let c = j.cells.as_ref()?;
                Some(format!(
                    "; the join for phase {} checked on the cells: {} new contact{}, every wheel within {:.2} mm of the fleet file",
                    j.phase,
                    c.contacts,
                    if c.contacts == 1 { "" } else { "s" },
                    c.wheel_error_max_m * 1e3
                ))
            })
            .collect();
        let phases = match plan.spans.len() {
            1 => String::new(),
            n => format!(" in {n} phases ({} joins{cells})", plan.joins.len()),
        };
        let summary = format!(
            "T_d = {ms:.1} ms, {} drive cycles, {} robots on their own paths{phases}: makespan {:.2} s (longest alone {:.2} s), {gap}, planned in {:.1} ms{turns}",
            plan.cycles,
            fleet.robots.len(),
            plan.makespan_s,
            plan.longest_alone_s,
            plan.plan_ms
        );
        // A wheel fault brakes every robot (`faults::remaining_fits`): the schedule keeps the
        // gaps only while every robot follows it, and standing keeps them.
        let monitor = FaultMonitor::new(fleet, &settings, None).map_err(Refusal::Settings)?;
        let note = IndependentNote {
            initial: plan.initial,
            poses: plan.poses,
            makespan_s: plan.makespan_s,
            longest_alone_s: plan.longest_alone_s,
            plan_ms: plan.plan_ms,
            min_gap_m,
            clearance_m,
            dock_tolerance_m,
            dock_approach_m,
            joins: plan.joins,
            spans: plan.spans,
        };
        Ok(Prepared {
            settings,
            pose: Pose2::IDENTITY,
            planner: None,
            fault_monitor: Some(monitor),
            align_cycles_needed: plan.align_cycles,
            drive_cycles: plan.cycles,
            summary,
            lanes: Some(Box::new(plan.lanes)),
            independent: Some(note),
        })
    }
}
