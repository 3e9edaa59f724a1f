//! The report of a drive of robots on their own paths (settings `coupled = false`): every
//! robot's track from its own odometry as the master recorded it, against its own planned
//! poses (the coordinated schedule the master served on `mprd/<fleet>/plan`); the smallest
//! footprint gap recomputed from the recorded poses; `path.svg` with every robot's planned and
//! actual path in its own colour and time marks; `errors.svg`; `drive.csv`.

use crate::report::{RunFigures, Summary, TrackingFigures, Tracks};
use crate::svg::{self, Marker, Panel, Series, PALETTE};
use mprd_common::coordination::Footprint;
use mprd_common::fleet::Fleet;
use mprd_common::messages::{CycleRecord, DriveData, OwnPathsPlan};
use mprd_common::twist::wrap_angle;
use mprd_common::{Pose2, Twist};
use serde::Serialize;
use std::fmt::Write;

/// Seconds between two time marks on `path.svg`.
const MARK_EVERY_S: f64 = 5.0;
/// Gaps larger than the clearance by more than this are not computed exactly (m): the report
/// gives none when no two robots come that near.
const WATCH_M: f64 = 0.25;

/// One robot's tracking of its own path.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct RobotTracking {
    /// The robot.
    pub robot: String,
    /// RMS distance of its reference point from its planned path over the drive (m).
    pub tracking_rms_m: f64,
    /// Largest distance from its planned path (m).
    pub tracking_max_m: f64,
    /// Largest heading error against its plan (rad).
    pub heading_max_rad: f64,
    /// Distance of its final pose from the end of its path (m).
    pub end_error_m: f64,
}

/// What `summary.json` says of a drive of robots on their own paths.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct OwnPathsSummary {
    /// The least gap asked for between two footprints (m).
    pub clearance_m: f64,
    /// The smallest footprint gap over the recorded drive, recomputed from every robot's
    /// recorded poses (m; `None`: no two came within the clearance + 0.25 m).
    pub min_clearance_m: Option<f64>,
    /// Which two robots came that close, and when (s from the start).
    pub min_clearance_at: Option<(String, String, f64)>,
    /// The smallest gap of the plan, as the coordinator checked it (m).
    pub planned_min_clearance_m: Option<f64>,
    /// When the last robot stands at its end, as planned (s).
    pub makespan_s: f64,
    /// The longest drive alone (s).
    pub longest_alone_s: f64,
    /// The master's coordinator time (ms).
    pub plan_ms: f64,
    /// Every robot's tracking, fleet order.
    pub robots: Vec<RobotTracking>,
    /// Every join: how far the robots stood from their places.
    pub joins: Vec<JoinSummary>,
    /// Every coupled phase: how p0,m tracked its path and how the formation kept its figure.
    pub coupled: Vec<CoupledSummary>,
}

/// A join as the recorded poses show it.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct JoinSummary {
    /// The phase (from 1) the robots joined for.
    pub phase: usize,
    /// The largest distance of a robot from its place in the formation at the check (m).
    pub dock_error_max_m: f64,
    /// That robot.
    pub robot: String,
    /// Robots given by their cells: the new cell contacts the geometry protocol found at the
    /// join (`None`: robots of model files).
    pub cell_contacts: Option<u32>,
    /// The largest distance of a wheel of the protocol's joined robot from the fleet file's (m).
    pub cell_wheel_error_m: Option<f64>,
}

/// A coupled phase as the recorded poses show it.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct CoupledSummary {
    /// The phase (from 1).
    pub phase: usize,
    /// RMS distance of p0,m (the formation's odometry) from its planned path (m).
    pub tracking_rms_m: f64,
    /// Largest distance of p0,m from its planned path (m).
    pub tracking_max_m: f64,
    /// Largest deviation of a robot from its place relative to the first robot (m).
    pub formation_max_m: f64,
}

/// Every robot's planned poses (Σ_I), one per cycle from the drive's first, fleet order.
pub fn planned_poses(plan: &OwnPathsPlan, cycle_us: u32, plan_cycle_us: u32) -> Vec<Vec<Pose2>> {
    // A long plan comes every n-th cycle: repeat each pose to give one per cycle.
    let stride = (plan_cycle_us / cycle_us.max(1)).max(1) as usize;
    plan.robots
        .iter()
        .map(|(_, poses)| {
            poses.iter().flat_map(|p| std::iter::repeat_n(Pose2::new(p[0], p[1], p[2]), stride)).collect()
        })
        .collect()
}

/// The records in cycle order.
fn in_order(data: &DriveData) -> Vec<&CycleRecord> {
    let mut records: Vec<&CycleRecord> = data.cycles.iter().collect();
    records.sort_by_key(|r| r.k);
    records
}

/// Every robot's track (Σ_I) as the master recorded it from the robot's own odometry, from
/// its start pose `initial` (fleet order); where a record lacks the poses, integrated from the
/// robot's state. `formation` is the formation's odometry (p0,m), meaningful in coupled phases.
pub fn tracks(data: &DriveData, fleet: &Fleet, initial: &[Pose2]) -> Tracks {
    let dt = data.cycle_us as f64 * 1e-6;
    let records = in_order(data);
    let t0 = records.iter().find(|r| !r.align).or(records.last()).map_or(0, |r| r.t_us);
    let mut out = Tracks { robots: vec![Vec::with_capacity(records.len()); fleet.robots.len()], ..Tracks::default() };
    let mut pose: Vec<Pose2> = (0..fleet.robots.len()).map(|i| initial.get(i).copied().unwrap_or_default()).collect();
    for r in records {
        out.t.push((r.t_us as f64 - t0 as f64) * 1e-6);
        out.align.push(r.align);
        for (i, robot) in fleet.robots.iter().enumerate() {
            pose[i] = match r.robot_poses.get(i) {
                Some(p) if r.robot_poses.len() == fleet.robots.len() => Pose2::new(p[0], p[1], p[2]),
                _ => {
                    let own = r.robots.iter().find(|s| s.robot == robot.name).map_or([0.0; 3], |s| s.odometry_twist);
                    pose[i].integrate(Twist::new(own[0], own[1], own[2]), dt)
                }
            };
            out.robots[i].push(pose[i]);
        }
        out.formation.push(Pose2::new(r.pose[0], r.pose[1], r.pose[2]));
    }
    out
}

/// Distance of `p` from the polyline `path`, and the heading error against it there (rad).
fn nearest(path: &[Pose2], p: Pose2) -> (f64, f64) {
    let mut best = (f64::INFINITY, 0.0);
    for w in path.windows(2) {
        let (a, b) = (w[0], w[1]);
        let (dx, dy) = (b.x - a.x, b.y - a.y);
        let len2 = dx * dx + dy * dy;
        let u = if len2 > 0.0 { (((p.x - a.x) * dx + (p.y - a.y) * dy) / len2).clamp(0.0, 1.0) } else { 0.0 };
        let d = (p.x - a.x - u * dx).hypot(p.y - a.y - u * dy);
        if d < best.0 {
            best = (d, wrap_angle(p.theta - (a.theta + u * wrap_angle(b.theta - a.theta))));
        }
    }
    if let [only] = path {
        best = ((p.x - only.x).hypot(p.y - only.y), wrap_angle(p.theta - only.theta));
    }
    best
}

/// Planned poses either side of a record's own drive cycle that its distance from the path is
/// measured against: a robot is near where its schedule puts it (within the drive lag), and a
/// path that crosses itself must not count a far part of it.
const NEAR_CYCLES: usize = 150;

/// Every robot's distance from its planned path (m) and heading error (rad) at every record:
/// the nearest point of the planned poses within [`NEAR_CYCLES`] of the record's drive cycle.
fn errors(planned: &[Vec<Pose2>], tracks: &Tracks) -> Vec<Vec<(f64, f64)>> {
    tracks
        .robots
        .iter()
        .zip(planned)
        .map(|(track, plan)| {
            let mut drive_cycle = 0usize;
            track
                .iter()
                .zip(&tracks.align)
                .map(|(p, &align)| {
                    let last = plan.len().saturating_sub(1);
                    let j = drive_cycle.min(last);
                    if !align {
                        drive_cycle += 1;
                    }
                    let window = &plan[j.saturating_sub(NEAR_CYCLES)..(j + NEAR_CYCLES + 1).min(plan.len())];
                    nearest(window, *p)
                })
                .collect()
        })
        .collect()
}

/// Every record's drive cycle (from the start; 0 while aligning).
fn drive_cycles(tracks: &Tracks) -> Vec<u64> {
    let mut j = 0u64;
    tracks
        .align
        .iter()
        .map(|&align| {
            let here = j;
            if !align {
                j += 1;
            }
            here
        })
        .collect()
}

/// Whether the pair of robots `a`, `b` is exempt from the clearance at record `n`: in a phase
/// on their own paths that ends in a join, both within `approach` (straight line) of their
/// places; in one that follows a coupled phase, both within it of where they parted.
fn in_contact(
    plan: &OwnPathsPlan,
    planned: &[Vec<Pose2>],
    tracks: &Tracks,
    j: u64,
    n: usize,
    pair: (usize, usize),
) -> bool {
    let Some(i) = plan.phases.iter().position(|p| (p.from..p.to).contains(&j)) else { return false };
    let near = |robot: usize, at: Pose2| {
        let p = tracks.robots[robot][n];
        (p.x - at.x).hypot(p.y - at.y) <= plan.dock_approach_m + 1e-9
    };
    let place = |robot: usize, cycle: u64| {
        let poses = &planned[robot];
        poses.get((cycle as usize).min(poses.len().saturating_sub(1))).copied().unwrap_or_default()
    };
    let phase = plan.phases[i];
    let joins_next = plan.phases.get(i + 1).is_some_and(|p| p.coupled);
    let parted = i > 0 && plan.phases[i - 1].coupled;
    let (a, b) = pair;
    (joins_next && near(a, place(a, phase.to)) && near(b, place(b, phase.to)))
        || (parted && near(a, place(a, phase.from)) && near(b, place(b, phase.from)))
}

/// The smallest footprint gap between two robots on their own paths (every record in a phase
/// that is not coupled, robots that join or part exempt near their places), with the two
/// robots and the time; `None` when no two come within `clearance + WATCH_M`.
pub fn min_clearance_of_plan(
    fleet: &Fleet,
    plan: &OwnPathsPlan,
    planned: &[Vec<Pose2>],
    tracks: &Tracks,
) -> Option<(f64, String, String, f64)> {
    let cycles = drive_cycles(tracks);
    let own = |j: u64| !plan.phases.iter().any(|p| p.coupled && (p.from..p.to).contains(&j));
    let skip = |n: usize, a: usize, b: usize| {
        let j = cycles[n];
        !own(j) || in_contact(plan, planned, tracks, j, n, (a, b))
    };
    closest(fleet, tracks, plan.clearance_m, skip)
}

/// Every join's largest distance of a robot from its place, at the record of its check.
fn joins(fleet: &Fleet, plan: &OwnPathsPlan, tracks: &Tracks) -> Vec<JoinSummary> {
    let cycles = drive_cycles(tracks);
    plan.joins
        .iter()
        .filter_map(|join| {
            let n = cycles.iter().zip(&tracks.align).position(|(&j, &a)| !a && j == join.check_at)?;
            let (error, robot) = join
                .places
                .iter()
                .enumerate()
                .map(|(i, p)| {
                    let at = tracks.robots[i][n];
                    ((at.x - p[0]).hypot(at.y - p[1]), i)
                })
                .fold((0.0, 0), |best, e| if e.0 >= best.0 { e } else { best });
            Some(JoinSummary {
                phase: join.phase,
                dock_error_max_m: error,
                robot: fleet.robots[robot].name.clone(),
                cell_contacts: join.cell_contacts,
                cell_wheel_error_m: join.cell_wheel_error_m,
            })
        })
        .collect()
}

/// Every coupled phase's tracking of p0,m and the formation's figure, from the first robot's
/// planned poses (its place in the formation).
fn coupled(fleet: &Fleet, plan: &OwnPathsPlan, planned: &[Vec<Pose2>], tracks: &Tracks) -> Vec<CoupledSummary> {
    let cycles = drive_cycles(tracks);
    let Some(first) = fleet.robots.first() else { return Vec::new() };
    let to_formation = first.pose.relative(Pose2::IDENTITY);
    let formation_plan: Vec<Pose2> = planned[0].iter().map(|p| p.compose(to_formation)).collect();
    plan.phases
        .iter()
        .enumerate()
        .filter(|(_, p)| p.coupled)
        .map(|(i, phase)| {
            // From the join on: before it, the drives still run out the last motion in flight.
            let from = plan.joins.iter().find(|j| j.phase == i + 1).map_or(phase.from, |j| j.check_at);
            let (mut sum, mut max, mut figure, mut n) = (0.0, 0.0f64, 0.0f64, 0usize);
            for (k, &j) in cycles.iter().enumerate() {
                if tracks.align[k] || !(from..phase.to).contains(&j) {
                    continue;
                }
                let lo = (j as usize).saturating_sub(NEAR_CYCLES);
                let hi = (j as usize + NEAR_CYCLES + 1).min(formation_plan.len());
                let (d, _) = nearest(&formation_plan[lo.min(hi)..hi], tracks.formation[k]);
                sum += d * d;
                max = max.max(d);
                n += 1;
                for (r, robot) in fleet.robots.iter().enumerate().skip(1) {
                    let nominal = first.pose.relative(robot.pose);
                    let rel = tracks.robots[0][k].relative(tracks.robots[r][k]);
                    figure = figure.max((rel.x - nominal.x).hypot(rel.y - nominal.y));
                }
            }
            CoupledSummary {
                phase: i + 1,
                tracking_rms_m: if n > 0 { (sum / n as f64).sqrt() } else { 0.0 },
                tracking_max_m: max,
                formation_max_m: figure,
            }
        })
        .collect()
}

/// The smallest footprint gap between two robots over every record of `tracks`, with the two
/// robots and the time; `None` when no two come within `clearance + WATCH_M`.
#[cfg(test)]
fn min_clearance(fleet: &Fleet, tracks: &Tracks, clearance: f64) -> Option<(f64, String, String, f64)> {
    closest(fleet, tracks, clearance, |_, _, _| false)
}

/// [`min_clearance`] without the pairs `skip` (record, robot, robot) names.
fn closest(
    fleet: &Fleet,
    tracks: &Tracks,
    clearance: f64,
    skip: impl Fn(usize, usize, usize) -> bool,
) -> Option<(f64, String, String, f64)> {
    let footprints: Vec<Footprint> = fleet.robots.iter().filter_map(|r| Footprint::of_model(&r.model).ok()).collect();
    if footprints.len() != fleet.robots.len() {
        return None;
    }
    let watch = clearance + WATCH_M;
    let mut best: Option<(f64, String, String, f64)> = None;
    for n in 0..tracks.t.len() {
        let posed: Vec<_> = footprints.iter().zip(&tracks.robots).map(|(f, track)| f.at(track[n])).collect();
        for a in 0..posed.len() {
            for b in a + 1..posed.len() {
                if !posed[a].may_be_within(&posed[b], watch) || skip(n, a, b) {
                    continue;
                }
                let gap = posed[a].gap(&posed[b]);
                if gap <= watch && best.as_ref().is_none_or(|(g, ..)| gap < *g) {
                    let names = (fleet.robots[a].name.clone(), fleet.robots[b].name.clone());
                    best = Some((gap, names.0, names.1, tracks.t[n]));
                }
            }
        }
    }
    best
}

/// The summary of a drive of robots on their own paths: the common figures, the tracking
/// figures over every robot's reference point, and [`OwnPathsSummary`].
#[allow(clippy::too_many_arguments)]
pub fn summarize(
    scenario: &str,
    tracking: String,
    plan: &OwnPathsPlan,
    planned: &[Vec<Pose2>],
    data: &DriveData,
    fleet: &Fleet,
    tracks: &Tracks,
    run: &RunFigures,
    lag_cycles: usize,
) -> Summary {
    let errors = errors(planned, tracks);
    let mut robots = Vec::new();
    let (mut sum_d, mut sum_h, mut n) = (0.0, 0.0, 0usize);
    let mut all = TrackingFigures::default();
    for (i, robot) in fleet.robots.iter().enumerate() {
        let (mut s, mut max, mut hmax, mut m) = (0.0, 0.0f64, 0.0f64, 0usize);
        for (k, &(d, h)) in errors[i].iter().enumerate() {
            if tracks.align[k] {
                continue;
            }
            s += d * d;
            sum_d += d * d;
            sum_h += h * h;
            max = max.max(d);
            hmax = hmax.max(h.abs());
            m += 1;
            n += 1;
        }
        let end = match (tracks.robots[i].last(), planned[i].last()) {
            (Some(a), Some(b)) => (a.x - b.x).hypot(a.y - b.y),
            _ => f64::NAN,
        };
        all.max_m = all.max_m.max(max);
        all.heading_max_rad = all.heading_max_rad.max(hmax);
        all.end_error_m = if all.end_error_m.is_nan() { end } else { all.end_error_m.max(end) };
        robots.push(RobotTracking {
            robot: robot.name.clone(),
            tracking_rms_m: if m > 0 { (s / m as f64).sqrt() } else { 0.0 },
            tracking_max_m: max,
            heading_max_rad: hmax,
            end_error_m: end,
        });
    }
    if n > 0 {
        all.rms_m = (sum_d / n as f64).sqrt();
        all.heading_rms_rad = (sum_h / n as f64).sqrt();
    }
    let closest = min_clearance_of_plan(fleet, plan, planned, tracks);
    let text = match plan.phases.len() {
        0 | 1 => format!("{} robots on their own paths", fleet.robots.len()),
        n => format!("{} robots in {n} phases ({} joins)", fleet.robots.len(), plan.joins.len()),
    };
    let mode = (crate::report::ModeSummary { kind: "own_paths", theta_rad: None, eye_m: None }, text);
    let mut summary = crate::report::summary_of(scenario, tracking, mode, data, fleet, tracks, run, lag_cycles, all);
    summary.own_paths = Some(OwnPathsSummary {
        clearance_m: plan.clearance_m,
        min_clearance_m: closest.as_ref().map(|c| c.0),
        min_clearance_at: closest.map(|(_, a, b, t)| (a, b, t)),
        planned_min_clearance_m: plan.min_gap_m,
        makespan_s: plan.makespan_s,
        longest_alone_s: plan.longest_alone_s,
        plan_ms: plan.plan_ms,
        robots,
        joins: joins(fleet, plan, tracks),
        coupled: coupled(fleet, plan, planned, tracks),
    });
    summary
}

/// `path.svg`: every robot's planned (dashed) and actual (solid) path in its own colour, with
/// where each stands every [`MARK_EVERY_S`] s.
pub fn path_svg(title: &str, fleet: &Fleet, planned: &[Vec<Pose2>], tracks: &Tracks, cycle_s: f64) -> String {
    let xy = |poses: &[Pose2]| poses.iter().map(|p| (p.x, p.y)).collect::<Vec<_>>();
    let mut panel =
        Panel {
            title: "planned (dashed) vs. actual (solid), Σ_I".into(), y_label: "y [m]".into(), ..Panel::default()
        };
    let every = (MARK_EVERY_S / cycle_s).round().max(1.0) as usize;
    for (i, robot) in fleet.robots.iter().enumerate() {
        let colour = PALETTE[i % PALETTE.len()];
        panel.series.push(Series::new("", xy(&planned[i]), colour, true));
        let drive: Vec<Pose2> =
            tracks.robots[i].iter().zip(&tracks.align).filter(|(_, a)| !**a).map(|(p, _)| *p).collect();
        // One mark per place: a robot that stands over several marks gets one, "r2 0–5 s".
        let mut marks: Vec<(Pose2, f64, f64)> = Vec::new();
        for (m, p) in drive.iter().enumerate().step_by(every) {
            let t = m as f64 * cycle_s;
            match marks.last_mut() {
                Some((at, _, until)) if (at.x - p.x).hypot(at.y - p.y) < 0.01 => *until = t,
                _ => marks.push((*p, t, t)),
            }
        }
        for (at, from, until) in marks {
            let label = if until > from {
                format!("{} {from:.0}–{until:.0} s", robot.name)
            } else {
                format!("{} {from:.0} s", robot.name)
            };
            panel.markers.push(Marker { label, at: (at.x, at.y) });
        }
        panel.series.push(Series::new(robot.name.clone(), xy(&tracks.robots[i]), colour, false));
    }
    svg::xy_plot(title, "x [m]", &panel)
}

/// `errors.svg`: every robot's distance from its planned path over time, and the smallest gap
/// between two footprints.
pub fn errors_svg(title: &str, fleet: &Fleet, planned: &[Vec<Pose2>], tracks: &Tracks) -> String {
    let errors = errors(planned, tracks);
    let mut distance = Panel {
        title: "distance of each robot from its planned path".into(),
        y_label: "[mm]".into(),
        shade: Some((f64::NEG_INFINITY, 0.0, "align".to_string())),
        ..Panel::default()
    };
    for (i, robot) in fleet.robots.iter().enumerate() {
        let points = tracks.t.iter().zip(&errors[i]).map(|(&t, &(d, _))| (t, d * 1e3)).collect();
        distance.series.push(Series::new(robot.name.clone(), points, PALETTE[i % PALETTE.len()], false));
    }
    svg::stacked(title, "t [s] (the drive starts at 0; align before, shaded)", &[distance])
}

/// `drive.csv`: one row per record: time, cycle, align, and every robot's planned and actual
/// pose (Σ_I).
pub fn csv(fleet: &Fleet, planned: &[Vec<Pose2>], tracks: &Tracks) -> String {
    let mut out = String::from("t_s,align");
    for r in &fleet.robots {
        let n = &r.name;
        let _ = write!(out, ",{n}_x_plan_m,{n}_y_plan_m,{n}_theta_plan_rad,{n}_x_m,{n}_y_m,{n}_theta_rad");
    }
    out.push('\n');
    let mut drive_cycle = 0usize;
    for (k, (&t, &align)) in tracks.t.iter().zip(&tracks.align).enumerate() {
        let _ = write!(out, "{t:.4},{}", u8::from(align));
        for (i, plan) in planned.iter().enumerate() {
            let p = plan.get(drive_cycle.min(plan.len().saturating_sub(1))).copied().unwrap_or_default();
            let a = tracks.robots[i][k];
            let _ = write!(out, ",{:.5},{:.5},{:.5},{:.5},{:.5},{:.5}", p.x, p.y, p.theta, a.x, a.y, a.theta);
        }
        out.push('\n');
        if !align {
            drive_cycle += 1;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use mprd_common::fleet::FleetRobot;

    fn fleet_of(n: usize) -> Fleet {
        let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/examples/robot3.toml"))
            .unwrap_or_default();
        let model = mprd_common::RobotModel::from_toml_str(&text, "robot3.toml")
            .map_err(|e| e.to_string())
            .unwrap_or_else(|e| panic!("{e}"));
        Fleet {
            name: "t".into(),
            robots: (0..n)
                .map(|i| FleetRobot { name: format!("r{i}"), model: model.clone(), pose: Pose2::IDENTITY, cells: None })
                .collect(),
        }
    }

    #[test]
    fn the_smallest_gap_is_found_between_the_right_robots_at_the_right_time() {
        let fleet = fleet_of(3);
        // r0 stands; r1 drives past it at 1.0 m, then comes to 0.8 m; r2 stays far away.
        let mut tracks = Tracks { robots: vec![Vec::new(); 3], ..Tracks::default() };
        for k in 0..10 {
            tracks.t.push(k as f64);
            tracks.align.push(false);
            tracks.robots[0].push(Pose2::IDENTITY);
            tracks.robots[1].push(Pose2::new(if k == 6 { 0.8 } else { 1.0 }, 0.0, 0.0));
            tracks.robots[2].push(Pose2::new(0.0, 20.0, 0.0));
        }
        let one = Footprint::of_model(&fleet.robots[0].model).unwrap_or_else(|e| panic!("{e}"));
        let expected = one.at(Pose2::IDENTITY).gap(&one.at(Pose2::new(0.8, 0.0, 0.0)));
        let found = min_clearance(&fleet, &tracks, 0.5).unwrap_or_else(|| panic!("a gap"));
        assert!((found.0 - expected).abs() < 1e-9, "{found:?} vs {expected}");
        assert_eq!((found.1.as_str(), found.2.as_str(), found.3), ("r0", "r1", 6.0));
        // Far apart: none.
        tracks.robots[1].iter_mut().for_each(|p| p.y = 10.0);
        assert_eq!(min_clearance(&fleet, &tracks, 0.1), None);
    }
}
