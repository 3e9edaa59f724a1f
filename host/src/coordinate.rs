//! `mprd-host coordinate SETTINGS --fleet FLEET`: robots on their own paths (`coupled = false`,
//! one `[[robot]]` per robot of the fleet), planned as the nodes will drive them. Every robot's
//! path is checked as a formation of that one robot (its limits, its B_i, its align: the same
//! checks a node makes before it drives), then `mprd_common::coordination` gives every robot a
//! time scaling that keeps the footprints `clearance_m` apart, or refuses naming both robots,
//! the place and the time. Prints (or writes as JSON) what every robot does and an SVG of the
//! paths with time marks.

use crate::settings_file::{load_raw, settings_from};
use crate::svg::{xy_plot, Marker, Panel, Series};
use anyhow::{anyhow, bail, Result};
use mprd_common::coordination::{coordinate, Footprint, Lane, Schedule};
use mprd_common::fleet::{Fleet, FleetRobot};
use mprd_common::formation::Formation;
use mprd_common::limits::FormationLimits;
use mprd_common::motion::CommandSpace;
use mprd_common::subspace::DEFAULT_TOLERANCE;
use mprd_common::Pose2;
use mprd_node::runtime::planner::{align_limits, Planner};
use serde::Serialize;
use std::path::Path;
use std::time::Instant;

/// The default least gap between two robots' footprints (m).
pub const DEFAULT_CLEARANCE_M: f64 = 0.10;
/// The largest clearance a settings file may ask for (m).
pub const MAX_CLEARANCE_M: f64 = 10.0;
/// Seconds between two time marks on the plot.
const MARK_EVERY_S: f64 = 5.0;

/// What one robot does in the coordinated drive.
#[derive(Debug, Clone, Serialize)]
pub struct RobotReport {
    /// Its name.
    pub name: String,
    /// Its path's length (m).
    pub length_m: f64,
    /// Its drive alone, unhindered (s).
    pub alone_s: f64,
    /// When it stands at its end (s from the start).
    pub arrival_s: f64,
    /// How long it stands on the way (s).
    pub waiting_s: f64,
}

/// The coordinated drive.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// The least gap asked for (m).
    pub clearance_m: f64,
    /// The smallest gap between two footprints over the schedule, as checked (m; null: none
    /// came within 0.25 m more than the clearance).
    pub min_clearance_m: Option<f64>,
    /// When the last robot arrives (s).
    pub makespan_s: f64,
    /// The longest drive alone (s).
    pub longest_alone_s: f64,
    /// The coordinator's time (ms).
    pub plan_ms: f64,
    /// Robots in the file's order.
    pub robots: Vec<RobotReport>,
}

/// Reads the settings and plans the drive of `fleet`: the report, the lanes and the schedule.
pub fn plan(settings_path: &Path, fleet: &Fleet) -> Result<(Report, Vec<Lane>, Schedule)> {
    let file = settings_path.display();
    let mut raw = load_raw(settings_path)?;
    if raw.coupled != Some(false) {
        bail!("{file}: coordinate plans robots on their own paths: set coupled = false and give a [[robot]] per robot");
    }
    if raw.has_formation_source() {
        bail!("{file}: coupled = false: every robot's path goes in its [[robot]] table, not in path, [[segment]] or teleop");
    }
    let clearance = raw.clearance_m.unwrap_or(DEFAULT_CLEARANCE_M);
    if !(clearance.is_finite() && (0.0..=MAX_CLEARANCE_M).contains(&clearance)) {
        bail!("{file}: clearance_m {clearance} must be from 0 to {MAX_CLEARANCE_M} m");
    }
    let robots = std::mem::take(&mut raw.robot);
    if robots.is_empty() {
        bail!("{file}: no [[robot]] tables: every robot of the fleet needs its own path");
    }
    for (i, r) in robots.iter().enumerate() {
        if robots[..i].iter().any(|o| o.name == r.name) {
            bail!("{file}: robot '{}' has two [[robot]] tables", r.name);
        }
    }
    if let Some(missing) = fleet.robots.iter().find(|f| !robots.iter().any(|r| r.name == f.name)) {
        bail!("{file}: robot '{}' of fleet '{}' has no [[robot]] table (its own path)", missing.name, fleet.name);
    }
    let mut lanes = Vec::with_capacity(robots.len());
    for r in &robots {
        let Some(member) = fleet.robots.iter().find(|f| f.name == r.name) else {
            bail!("{file}: robot '{}' is not in fleet '{}'", r.name, fleet.name);
        };
        lanes.push(lane_of(raw.for_robot(r), member, settings_path)?);
    }
    let began = Instant::now();
    let schedule = coordinate(&lanes, clearance).map_err(|e| anyhow!("{file}: {e}"))?;
    let plan_ms = began.elapsed().as_secs_f64() * 1e3;
    let report = Report {
        clearance_m: clearance,
        min_clearance_m: schedule.min_gap.is_finite().then_some(schedule.min_gap),
        makespan_s: schedule.makespan,
        longest_alone_s: lanes.iter().map(Lane::duration).fold(0.0, f64::max),
        plan_ms,
        robots: lanes
            .iter()
            .zip(&schedule.trajectories)
            .map(|(lane, t)| RobotReport {
                name: lane.name.clone(),
                length_m: lane.last() as f64 * lane.step(),
                alone_s: lane.duration(),
                arrival_s: t.arrival(),
                waiting_s: t.waiting(),
            })
            .collect(),
    };
    Ok((report, lanes, schedule))
}

/// One robot's path as a formation of that robot alone, checked as a node checks a plan, and
/// its lane.
fn lane_of(raw: crate::settings_file::RawSettings, member: &FleetRobot, file: &Path) -> Result<Lane> {
    let name = &member.name;
    let alone = Fleet {
        name: format!("{name} alone"),
        robots: vec![FleetRobot { pose: Pose2::new(0.0, 0.0, 0.0), ..member.clone() }],
    };
    let settings = settings_from(raw, file)?.for_fleet(&alone);
    let refused = |e: &dyn std::fmt::Display| anyhow!("{}: robot '{name}': {e}", file.display());
    let plan = settings.plan().ok_or_else(|| refused(&"no path"))?;
    let profiled = plan.profiled().map_err(|e| refused(&format!("path: {e}")))?;
    let limits = FormationLimits::of_fleet(&alone, settings.max_speed);
    settings.check_limits(&limits, Some(&profiled)).map_err(|e| refused(&e))?;
    let b = Formation::of_fleet(&alone, DEFAULT_TOLERANCE).spaces.b;
    let space = CommandSpace::new(b, DEFAULT_TOLERANCE, settings.characteristic_length);
    let align = align_limits(alone.robots.iter().map(|r| (&r.model, r.pose)), settings.max_speed);
    let lag = settings.drive_lag_for(&member.model);
    Planner::new(&settings, align, lag, Some(space), Some(limits), Some(profiled.clone())).map_err(|e| refused(&e))?;
    let footprint = Footprint::of_model(&member.model).map_err(|e| refused(&e))?;
    Lane::new(name, footprint, &profiled.path, profiled.mode).map_err(|e| refused(&e))
}

/// The report as text.
pub fn text(report: &Report) -> String {
    let mut out = String::new();
    out.push_str(&format!(
        "{} robots on their own paths, clearance {} m: makespan {:.2} s (longest drive alone {:.2} s), planned in {:.1} ms\n",
        report.robots.len(),
        report.clearance_m,
        report.makespan_s,
        report.longest_alone_s,
        report.plan_ms
    ));
    match report.min_clearance_m {
        Some(g) => out.push_str(&format!("smallest gap between two footprints: {g:.3} m\n")),
        None => out.push_str(&format!("no two footprints come within {:.2} m\n", report.clearance_m + 0.25)),
    }
    out.push_str("robot          length   alone   arrives  waits\n");
    for r in &report.robots {
        out.push_str(&format!(
            "{:<14} {:>5.2} m {:>6.2} s {:>6.2} s {:>5.2} s\n",
            r.name, r.length_m, r.alone_s, r.arrival_s, r.waiting_s
        ));
    }
    out
}

/// Every robot's path in its own colour, with its position every [`MARK_EVERY_S`] s.
pub fn svg(lanes: &[Lane], schedule: &Schedule) -> String {
    const COLOURS: [&str; 8] = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#8c564b", "#e377c2"];
    let mut panel =
        Panel { title: "robots on their own paths (Σ_I)".into(), y_label: "y (m)".into(), ..Panel::default() };
    for (i, (lane, t)) in lanes.iter().zip(&schedule.trajectories).enumerate() {
        let points = (0..=lane.last()).map(|k| lane.pose_at_point(k)).map(|p| (p.x, p.y)).collect();
        panel.series.push(Series::new(lane.name.clone(), points, COLOURS[i % COLOURS.len()], false));
        let marks = (t.arrival() / MARK_EVERY_S).floor() as usize;
        for m in 0..=marks {
            let at = m as f64 * MARK_EVERY_S;
            let p = lane.pose(t.at(at));
            panel.markers.push(Marker { label: format!("{} {at:.0} s", lane.name), at: (p.x, p.y) });
        }
    }
    panel.note = format!(
        "makespan {:.1} s · smallest gap {}",
        schedule.makespan,
        if schedule.min_gap.is_finite() { format!("{:.3} m", schedule.min_gap) } else { "—".into() }
    );
    xy_plot("coordinated drive", "x (m)", &panel)
}
