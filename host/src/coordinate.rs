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
use mprd_common::coordination::{Lane, Schedule};
use mprd_common::fleet::Fleet;
use mprd_node::runtime::independent;
use serde::Serialize;
use std::path::Path;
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

/// Reads the settings and plans the drive of `fleet` as its master will: the report, the
/// lanes and the schedule.
pub fn plan(settings_path: &Path, fleet: &Fleet) -> Result<(Report, Vec<Lane>, Schedule)> {
    let file = settings_path.display();
    let raw = load_raw(settings_path)?;
    if raw.coupled != Some(false) {
        bail!("{file}: coordinate plans robots on their own paths: set coupled = false and give a [[robot]] per robot");
    }
    let settings = settings_from(raw, settings_path)?.for_fleet(fleet);
    let clearance = settings.independent().map_or(0.0, |i| i.clearance);
    let plan = independent::plan(&settings, fleet).map_err(|e| anyhow!("{file}: {e}"))?;
    let schedule = plan.schedule;
    let report = Report {
        clearance_m: clearance,
        min_clearance_m: schedule.min_gap.is_finite().then_some(schedule.min_gap),
        makespan_s: schedule.makespan,
        longest_alone_s: plan.longest_alone_s,
        plan_ms: plan.plan_ms,
        robots: plan
            .lanes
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
    Ok((report, plan.lanes, schedule))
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
