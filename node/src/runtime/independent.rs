//! A drive of robots on their own paths (SPEC §1 "coupled or not"; settings
//! [`mprd_common::messages::CommandSource::Independent`]): every robot's path checked as a formation of that robot
//! alone (its wheels' limits, its B_i, its align), the coordinator's schedule that keeps every
//! two footprints the clearance apart, and one [`Planner`] per robot that tracks its path with
//! the schedule's time scaling. Plain functions of their inputs, run where settings are
//! prepared (off the actor's loop); `mprd-host coordinate` plans with the same ones.

use super::planner::{align_limits, Planner};
use mprd_common::coordination::{coordinate, Footprint, Lane, Schedule};
use mprd_common::fleet::{Fleet, FleetRobot};
use mprd_common::formation::Formation;
use mprd_common::limits::FormationLimits;
use mprd_common::messages::{IndependentSettings, Refusal, Settings};
use mprd_common::motion::CommandSpace;
use mprd_common::path::ProfiledPath;
use mprd_common::subspace::DEFAULT_TOLERANCE;
use mprd_common::Pose2;
use std::time::Instant;

/// One robot's path, checked as a formation of that robot alone.
pub struct CheckedRobot {
    /// The robot.
    pub name: String,
    /// Its settings as a formation of one (its own path as the source).
    pub settings: Settings,
    /// Its path with its own speed profile.
    pub path: ProfiledPath,
    /// Its B_i, for its planner.
    pub space: CommandSpace,
    /// Its wheels' limits (at the origin of the formation of one).
    pub limits: FormationLimits,
    /// Its align limits.
    pub align: mprd_common::align::AlignLimits,
    /// The drive lag its commands are planned with (the fleet's).
    pub lag: usize,
    /// Its lane for the coordinator.
    pub lane: Lane,
}

/// Checks robot `member`'s own path of `settings` (robots on their own paths) as a node checks
/// a formation's plan: its wheels' limits, its B_i, its align; and gives its lane. The refusal
/// names the robot.
pub fn check_robot(settings: &Settings, member: &FleetRobot) -> Result<CheckedRobot, Refusal> {
    let name = &member.name;
    let refused = |e: &dyn std::fmt::Display| Refusal::Settings(format!("robot '{name}': {e}"));
    let alone = Fleet::alone(member);
    let own = settings.for_robot(name).ok_or_else(|| refused(&"has no path of its own"))?.for_fleet(&alone);
    let plan = own.plan().ok_or_else(|| refused(&"has no path of its own"))?;
    let path = plan.profiled().map_err(|e| refused(&format!("path: {e}")))?;
    let limits = FormationLimits::of_fleet(&alone, own.max_speed);
    own.check_limits(&limits, Some(&path)).map_err(|e| refused(&e))?;
    let b = Formation::of_fleet(&alone, DEFAULT_TOLERANCE).spaces.b;
    let space = CommandSpace::new(b, DEFAULT_TOLERANCE, own.characteristic_length);
    let align = align_limits(alone.robots.iter().map(|r| (&r.model, r.pose)), own.max_speed);
    let lag = own.drive_lag_for(&member.model);
    // The plan check of a formation of one: B_i holds the path's motions and align's turn.
    Planner::new(&own, align, lag, Some(space), Some(limits.clone()), Some(path.clone())).map_err(|e| refused(&e))?;
    let footprint = Footprint::of_model(&member.model).map_err(|e| refused(&e))?;
    let lane = Lane::new(name, footprint, &path.path, path.mode).map_err(|e| refused(&e))?;
    Ok(CheckedRobot { name: name.clone(), settings: own, path, space, limits, align, lag, lane })
}

/// Every robot's path of `settings` checked, in the fleet's order (refused when a robot of the
/// fleet has none, or a path names a robot outside it).
pub fn check_all(settings: &Settings, fleet: &Fleet) -> Result<Vec<CheckedRobot>, Refusal> {
    let ind = independent(settings)?;
    if let Some(stranger) = ind.robots.iter().find(|r| !fleet.robots.iter().any(|m| m.name == r.robot)) {
        return Err(Refusal::Settings(format!("robot '{}' is not in fleet '{}'", stranger.robot, fleet.name)));
    }
    fleet
        .robots
        .iter()
        .map(|member| {
            if !ind.robots.iter().any(|r| r.robot == member.name) {
                return Err(Refusal::Settings(format!(
                    "robot '{}' of fleet '{}' has no path of its own",
                    member.name, fleet.name
                )));
            }
            check_robot(settings, member)
        })
        .collect()
}

fn independent(settings: &Settings) -> Result<&IndependentSettings, Refusal> {
    settings.independent().ok_or_else(|| Refusal::Failed("not a drive of robots on their own paths".into()))
}

/// The coordinated drive: every robot's planner (fleet order) and what the report needs.
pub struct IndependentPlan {
    /// Every robot's planner, in the fleet's order.
    pub planners: Vec<Planner>,
    /// Every robot's planned poses (Σ_I), one per drive cycle from the first, fleet order.
    pub poses: Vec<(String, Vec<Pose2>)>,
    /// Every robot's lane (fleet order).
    pub lanes: Vec<Lane>,
    /// The schedule.
    pub schedule: Schedule,
    /// Cycles of the drive: every robot stands at its end by the last.
    pub cycles: u64,
    /// The coordinator's time (ms).
    pub plan_ms: f64,
    /// The longest drive alone (s).
    pub longest_alone_s: f64,
}

/// Plans the drive of robots on their own paths of `settings` for `fleet`: every path checked
/// ([`check_all`]), coordinated in time (or refused naming both robots, the place and the
/// time), and every robot's planner on its schedule.
pub fn plan(settings: &Settings, fleet: &Fleet) -> Result<IndependentPlan, Refusal> {
    plan_with_contact(settings, fleet, (None, None))
}

/// [`plan`] with contact zones (m along every path, see `Lane::with_contact`): within
/// `contact.0` of their starts (robots that part) and `contact.1` of their ends (robots that
/// join) the robots may come closer than the clearance to each other.
pub fn plan_with_contact(
    settings: &Settings,
    fleet: &Fleet,
    contact: (Option<f64>, Option<f64>),
) -> Result<IndependentPlan, Refusal> {
    let clearance = independent(settings)?.clearance;
    let checked = check_all(settings, fleet)?;
    let lanes: Vec<Lane> = checked.iter().map(|c| c.lane.clone().with_contact(contact.0, contact.1)).collect();
    let began = Instant::now();
    let schedule = coordinate(&lanes, clearance).map_err(|e| Refusal::Settings(e.to_string()))?;
    let plan_ms = began.elapsed().as_secs_f64() * 1e3;
    let dt = settings.cycle_us as f64 * 1e-6;
    let cycles = (schedule.makespan / dt).ceil().max(1.0) as u64;
    let mut planners = Vec::with_capacity(checked.len());
    let mut poses = Vec::with_capacity(checked.len());
    for (c, trajectory) in checked.into_iter().zip(&schedule.trajectories) {
        let step = c.lane.step();
        let planned: Vec<Pose2> = trajectory
            .sampled(dt, cycles as usize + 1)
            .into_iter()
            .map(|g| {
                let p = c.path.path.pose_at(g * step);
                Pose2::new(p.x, p.y, c.path.mode.theta(p))
            })
            .collect();
        let planner = Planner::on_schedule(&c.settings, c.align, c.lag, c.space, c.limits, c.path, planned.clone())
            .map_err(|e| Refusal::Settings(format!("robot '{}': {e}", c.name)))?;
        planners.push(planner);
        poses.push((c.name, planned));
    }
    let longest_alone_s = lanes.iter().map(Lane::duration).fold(0.0, f64::max);
    Ok(IndependentPlan { planners, poses, lanes, schedule, cycles, plan_ms, longest_alone_s })
}

#[cfg(test)]
mod tests {
    use super::*;
    use mprd_common::messages::{CommandSource, PlanSettings, RobotPath};
    use mprd_common::path::{DriveMode, Piece};
    use mprd_common::tracking::TrackingMethod;

    fn fleet() -> Fleet {
        let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/examples/swap4/fleet.toml"))
            .unwrap_or_default();
        let dir = std::path::PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/examples/swap4"));
        Fleet::from_toml_str(&text, "fleet.toml", &mut |p: &str| {
            let path = dir.join(p);
            std::fs::read_to_string(&path).map(|t| (t, path.display().to_string())).map_err(|e| e.to_string())
        })
        .map_err(|e| e.to_string())
        .unwrap_or_else(|e| panic!("{e}"))
    }

    fn line(start: [f64; 3], length: f64) -> PlanSettings {
        PlanSettings {
            start,
            pieces: vec![Piece::Line { length }],
            speed: 0.3,
            accel: 0.3,
            decel: 0.3,
            mode: DriveMode::FixedTheta(start[2]),
            tracking: TrackingMethod::Planned { horizon: 0.4 },
            initial_heading: None,
            steering: Vec::new(),
        }
    }

    #[test]
    fn every_robot_gets_a_planner_on_its_schedule_and_a_stranger_is_refused() {
        let fleet = fleet();
        let names: Vec<String> = fleet.robots.iter().map(|r| r.name.clone()).collect();
        // Four parallel lines, far apart: no one waits.
        let robots: Vec<RobotPath> = names
            .iter()
            .enumerate()
            .map(|(i, n)| RobotPath {
                robot: n.clone(),
                plan: line([0.0, 2.0 * i as f64, 0.0], 1.0 + i as f64),
                heading: None,
            })
            .collect();
        let settings = Settings {
            source: CommandSource::Independent(IndependentSettings { clearance: 0.1, robots, cycles: 0 }),
            ..Settings::default()
        }
        .for_fleet(&fleet);
        let plan = plan(&settings, &fleet).map_err(|e| e.to_string()).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(plan.planners.len(), names.len());
        let dt = settings.cycle_us as f64 * 1e-6;
        for (i, (name, poses)) in plan.poses.iter().enumerate() {
            assert_eq!(name, &names[i]);
            assert_eq!(poses.len() as u64, plan.cycles + 1);
            let end = poses.last().copied().unwrap_or(Pose2::IDENTITY);
            assert!((end.x - (1.0 + i as f64)).abs() < 1e-9 && (end.y - 2.0 * i as f64).abs() < 1e-9, "{end:?}");
            let fastest = poses.windows(2).map(|w| (w[1].x - w[0].x).hypot(w[1].y - w[0].y) / dt).fold(0.0, f64::max);
            assert!(fastest <= 0.3 + 1e-6, "{name}: {fastest} m/s");
        }
        let mut stranger = settings.clone();
        if let CommandSource::Independent(ind) = &mut stranger.source {
            ind.robots[0].robot = "nobody".into();
        }
        let why = plan_refusal(&stranger, &fleet);
        assert!(why.contains("'nobody' is not in fleet"), "{why}");
    }

    fn plan_refusal(settings: &Settings, fleet: &Fleet) -> String {
        plan(settings, fleet).err().map(|e| e.to_string()).unwrap_or_default()
    }
}
