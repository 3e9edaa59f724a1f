//! The report of one drive (SPEC §10): the tracks of p0,m and of every robot from the recorded
//! data, the summary figures, `drive.csv`, and the plots `path.svg`, `errors.svg`,
//! `steering.svg`, `speeds.svg`, `following.svg`, `twist.svg` and `timing.svg`.
//!
//! - p0,m's track is the master's fused odometry of all wheels (in this slip-free simulation the
//!   true motion of a rigid formation); each robot's own track integrates that robot's own
//!   odometry (its turn rate taken from the formation where one wheel cannot observe it), so
//!   robots that drift apart show it.
//! - Tracking error: the distance of p0,m from the planned path (nearest point) over the drive
//!   cycles, and the heading error against the plan's heading there.
//! - Formation error: the largest distance of any robot from where the nominal formation puts it
//!   relative to the master robot.

use crate::svg::{self, Marker, Panel, Series, PALETTE};
use mprd_common::fleet::Fleet;
use mprd_common::messages::{CycleRecord, DriveData, FaultEvent, PlanSettings, Status};
use mprd_common::path::DriveMode;
use mprd_common::twist::wrap_angle;
use mprd_common::{Pose2, Twist, WheelMode};
use serde::Serialize;
use std::fmt::Write;

/// The figures of one drive (`summary.json`).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// Tracking law: `mprd` or `predecessor`.
    pub tracking: String,
    /// Drive mode, for programs.
    pub mode: ModeSummary,
    /// Drive mode, for people ("fixed θ = 0.000 rad").
    pub mode_text: String,
    /// T_d (ms).
    pub cycle_ms: f64,
    /// Drive cycles recorded (after the start).
    pub cycles: u64,
    /// Align cycles recorded (turn and pre-steering).
    pub align_cycles: u64,
    /// Commands that reached a slave after their cycle had been executed.
    pub late_commands: u64,
    /// Cycles a robot executed without a command (held).
    pub missing_commands: u64,
    /// Underruns of the drives' position tables.
    pub pt_underruns: u64,
    /// Cycles whose ξ_m the master reconfigured onto B_m (infeasible for the formation beyond
    /// the feasibility tolerance).
    pub reconfigured_commands: u64,
    /// The largest change of a reconfigured ξ_m (m/s, in the metric diag(1, 1, L²), L = 0.5 m).
    pub reconfigured_max_distance: f64,
    /// How the master's tracking removed deviations, chosen from B_m: `holonomic`,
    /// `nonholonomic` or `projected`.
    pub tracking_law: Option<String>,
    /// Largest difference of any wheel's actual steering angle from its set value of the drive
    /// lag before (rad), over align and drive: how far the wheels were behind their commands.
    pub steer_error_max_rad: f64,
    /// The drive lag the master planned with (cycles): the slowest robot's drives
    /// (Elmo PT: 3 + lead rows; CiA 402 CSP: 2).
    pub drive_lag_cycles: usize,
    /// The drive delay measured in this drive (cycles, to 0.05): the shift d by which every
    /// wheel's measured speed best follows its set speed of d cycles before (least RMS).
    pub drive_delay_cycles: Option<f64>,
    /// RMS distance of p0,m from the planned path (m).
    pub tracking_rms_m: f64,
    /// Largest distance of p0,m from the planned path (m).
    pub tracking_max_m: f64,
    /// RMS heading error against the plan (rad).
    pub heading_rms_rad: f64,
    /// Largest heading error (rad).
    pub heading_max_rad: f64,
    /// Largest deviation of any robot from its place in the nominal formation (m).
    pub formation_max_m: f64,
    /// Distance of the final pose of p0,m from the end of the path (m).
    pub end_error_m: f64,
    /// True-time spread of the robots' start instants (µs).
    pub start_skew_max_us: Option<f64>,
    /// The longest hold of a node's process by the machine (µs) in the cycle its drives began
    /// and the next: as much of the start skew as the machine alone explains.
    pub start_held_max_us: f64,
    /// Largest error of a slave's estimate of master time seen during the drive (µs).
    pub clock_offset_error_max_us: Option<f64>,
    /// Largest CAN bus load of any robot (busy fraction 0…1, ten-cycle windows).
    pub bus_load_max_fraction: Option<f64>,
    /// What each node process cost the machine during the drive: share of a core (with and
    /// without its simulated drives) and peak memory; empty where `/proc` cannot tell.
    pub footprint: Vec<crate::footprint::NodeFootprint>,
    /// The longest time (ms) the operating system held a node's process during the drive: a
    /// drive with stalls longer than the drives' table lead (three cycles) measured the machine,
    /// not mprd.
    pub process_stall_max_ms: f64,
    /// Cycles during which a node's process was held longer than one cycle time (all robots).
    pub process_stalls: u64,
    /// The latest any node's cycle loop woke after its cycle's instant (ms).
    pub cycle_late_max_ms: f64,
    /// The largest lateness of a cycle loop that its process's stalls do not explain (ms):
    /// something inside the node held the loop up. Stays within 2 ms.
    pub cycle_blocked_max_ms: f64,
    /// How each node's cycle thread was scheduled ("robot: SCHED_FIFO 50, memory locked").
    pub realtime: Vec<String>,
    /// Faults the robots reported.
    pub faults: Vec<String>,
    /// Wheel faults during the drive: the mode each was classified as, B_m before and after,
    /// and what the master decided (`continue` or `stop`) how many cycles after the report.
    pub fault_events: Vec<FaultEvent>,
    /// Why the drive was stopped before its end, if it was.
    pub stop_reason: Option<String>,
    /// Events the master recorded.
    pub events: Vec<String>,
    /// A drive of robots on their own paths: every robot's tracking, the gaps between them and
    /// the coordinated plan (the tracking figures above are then over every robot's reference
    /// point).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub own_paths: Option<crate::own_paths::OwnPathsSummary>,
}

/// The tracking figures of a drive (m, rad), over its drive cycles.
#[derive(Debug, Clone, Copy, Default)]
pub struct TrackingFigures {
    /// RMS distance from the planned path (m).
    pub rms_m: f64,
    /// Largest distance from the planned path (m).
    pub max_m: f64,
    /// RMS heading error (rad).
    pub heading_rms_rad: f64,
    /// Largest heading error (rad).
    pub heading_max_rad: f64,
    /// Largest deviation of a robot from its place in the formation (m).
    pub formation_max_m: f64,
    /// Distance of the final pose from the end of the path (m).
    pub end_error_m: f64,
}

/// The drive mode as `summary.json` gives it: `kind` is `fixed_theta`, `eye_catcher` or
/// `tangent`, with the mode's parameters.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ModeSummary {
    /// `fixed_theta`, `eye_catcher` or `tangent`.
    pub kind: &'static str,
    /// The fixed heading (rad, Σ_I), for `fixed_theta`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub theta_rad: Option<f64>,
    /// The point looked at [x m, y m] in Σ_I, for `eye_catcher`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eye_m: Option<[f64; 2]>,
}

impl ModeSummary {
    /// The summary of `mode`.
    pub fn of(mode: DriveMode) -> Self {
        match mode {
            DriveMode::FixedTheta(t) => ModeSummary { kind: "fixed_theta", theta_rad: Some(t), eye_m: None },
            DriveMode::EyeCatcher(x, y) => ModeSummary { kind: "eye_catcher", theta_rad: None, eye_m: Some([x, y]) },
            DriveMode::Tangent => ModeSummary { kind: "tangent", theta_rad: None, eye_m: None },
        }
    }
}

/// Poses over time, from the recorded data.
#[derive(Debug, Clone, Default)]
pub struct Tracks {
    /// Time (s) of each record, from the start of the drive (negative while aligning).
    pub t: Vec<f64>,
    /// Whether each record belongs to the align sequence.
    pub align: Vec<bool>,
    /// p0,m (fused odometry), Σ_I.
    pub formation: Vec<Pose2>,
    /// Each robot's own track (fleet order), Σ_I.
    pub robots: Vec<Vec<Pose2>>,
}

/// Where the formation stands before align.
pub fn initial_pose(plan: &PlanSettings, planned: &[Pose2]) -> Pose2 {
    let start = planned.first().copied().unwrap_or(Pose2::new(plan.start[0], plan.start[1], plan.start[2]));
    Pose2::new(start.x, start.y, plan.initial_heading.unwrap_or(start.theta))
}

/// The recorded cycles in cycle order: the order of every per-record vector of [`Tracks`].
fn in_order(data: &DriveData) -> Vec<&CycleRecord> {
    let mut records: Vec<&CycleRecord> = data.cycles.iter().collect();
    records.sort_by_key(|r| r.k);
    records
}

/// The tracks of a drive that began at `initial`.
pub fn tracks(data: &DriveData, fleet: &Fleet, initial: Pose2) -> Tracks {
    let dt = data.cycle_us as f64 * 1e-6;
    let records = in_order(data);
    let t0 = records.iter().find(|r| !r.align).or(records.last()).map_or(0, |r| r.t_us);
    let mut out = Tracks::default();
    let mut robot_pose: Vec<Pose2> = fleet.robots.iter().map(|r| initial.compose(r.pose)).collect();
    out.robots = vec![Vec::with_capacity(records.len()); fleet.robots.len()];
    let mut previous = initial;
    for r in records {
        let pose = Pose2::new(r.pose[0], r.pose[1], r.pose[2]);
        let fused_omega = previous.twist_to(pose, dt).omega;
        previous = pose;
        out.t.push((r.t_us as f64 - t0 as f64) * 1e-6);
        out.align.push(r.align);
        out.formation.push(pose);
        for (i, robot) in fleet.robots.iter().enumerate() {
            let state = r.robots.iter().find(|s| s.robot == robot.name);
            // A robot none of whose wheels still rolls driven (all faulted free or blocked) has
            // no odometry of its own: it is carried along where the formation puts it.
            let measures = state
                .is_none_or(|s| s.wheels.iter().any(|w| matches!(w.mode, WheelMode::Ok | WheelMode::SteerBlocked)));
            if measures {
                let own = state.map_or([0.0; 3], |s| s.odometry_twist);
                let omega = if robot.model.wheels.len() < 2 { fused_omega } else { own[2] };
                robot_pose[i] = robot_pose[i].integrate(Twist::new(own[0], own[1], omega), dt);
            } else {
                let first = fleet.robots[0].pose;
                robot_pose[i] =
                    if i == 0 { pose.compose(first) } else { robot_pose[0].compose(first.relative(robot.pose)) };
            }
            out.robots[i].push(robot_pose[i]);
        }
    }
    out
}

/// Distance of `p` from the polyline `path`, and the path's heading at the nearest point.
fn nearest(path: &[Pose2], p: Pose2) -> (f64, f64) {
    let mut best = (f64::INFINITY, p.theta);
    for w in path.windows(2) {
        let (a, b) = (w[0], w[1]);
        let (dx, dy) = (b.x - a.x, b.y - a.y);
        let len2 = dx * dx + dy * dy;
        let u = if len2 > 0.0 { (((p.x - a.x) * dx + (p.y - a.y) * dy) / len2).clamp(0.0, 1.0) } else { 0.0 };
        let d = (p.x - a.x - u * dx).hypot(p.y - a.y - u * dy);
        if d < best.0 {
            best = (d, a.theta + u * wrap_angle(b.theta - a.theta));
        }
    }
    if path.len() == 1 {
        best = ((p.x - path[0].x).hypot(p.y - path[0].y), path[0].theta);
    }
    best
}

/// The errors of every record (in [`Tracks`] order).
#[derive(Debug, Clone, Default)]
pub struct Errors {
    /// Distance of p0,m from the planned path (m), the nearest point of the path.
    pub cross_track_m: Vec<f64>,
    /// Heading of p0,m against the plan's at that point (rad, signed).
    pub heading_rad: Vec<f64>,
    /// Largest distance of any robot from its place in the nominal formation, relative to the
    /// first robot (m).
    pub formation_m: Vec<f64>,
}

/// The errors of every record of `tracks` against the plan `planned` and the fleet's nominal
/// figure.
pub fn errors(planned: &[Pose2], fleet: &Fleet, tracks: &Tracks) -> Errors {
    let mut out = Errors::default();
    for (n, p) in tracks.formation.iter().enumerate() {
        let (d, heading) = nearest(planned, *p);
        out.cross_track_m.push(d);
        out.heading_rad.push(wrap_angle(p.theta - heading));
        let mut figure: f64 = 0.0;
        if let Some(first) = fleet.robots.first() {
            for (i, robot) in fleet.robots.iter().enumerate().skip(1) {
                let nominal = first.pose.relative(robot.pose);
                let rel = tracks.robots[0][n].relative(tracks.robots[i][n]);
                figure = figure.max((rel.x - nominal.x).hypot(rel.y - nominal.y));
            }
        }
        out.formation_m.push(figure);
    }
    out
}

/// The planned pose of each record: the plan's pose of that drive cycle (its first while
/// aligning, its last after its end).
pub fn planned_of_records(planned: &[Pose2], tracks: &Tracks) -> Vec<Pose2> {
    let mut drive_cycle = 0usize;
    let last = planned.len().saturating_sub(1);
    tracks
        .align
        .iter()
        .map(|&align| {
            let p = planned.get(drive_cycle.min(last)).copied().unwrap_or(Pose2::IDENTITY);
            if !align {
                drive_cycle += 1;
            }
            p
        })
        .collect()
}

/// Run-time figures of the nodes, gathered while the drive ran.
#[derive(Debug, Clone, Default)]
pub struct RunFigures {
    /// The final status of every robot.
    pub statuses: Vec<Status>,
    /// Errors of the slaves' master-time estimates sampled during the drive (µs).
    pub clock_errors_us: Vec<f64>,
    /// Every robot's status as sampled during align and the drive (the master's first), for
    /// `timing.svg`; at most [`TIMELINE_SAMPLES`] (every other dropped when full).
    pub timeline: Vec<Vec<Status>>,
    /// What each node process cost during the drive (fleet order).
    pub footprint: Vec<crate::footprint::NodeFootprint>,
}

/// The most status samples a [`RunFigures::timeline`] keeps.
pub const TIMELINE_SAMPLES: usize = 4096;

impl RunFigures {
    /// Keeps one status sample; a full timeline keeps every other sample first.
    pub fn sample(&mut self, statuses: Vec<Status>) {
        if self.timeline.len() >= TIMELINE_SAMPLES {
            let mut keep = false;
            self.timeline.retain(|_| {
                keep = !keep;
                keep
            });
        }
        self.timeline.push(statuses);
    }
}

/// The summary of a drive.
#[allow(clippy::too_many_arguments)]
pub fn summarize(
    scenario: &str,
    plan: &PlanSettings,
    planned: &[Pose2],
    data: &DriveData,
    fleet: &Fleet,
    tracks: &Tracks,
    run: &RunFigures,
    lag_cycles: usize,
) -> Summary {
    let e = errors(planned, fleet, tracks);
    let (mut sum_d, mut max_d, mut sum_h, mut max_h, mut n) = (0.0, 0.0f64, 0.0, 0.0f64, 0usize);
    for (i, _) in tracks.align.iter().enumerate().filter(|(_, a)| !**a) {
        let (d, h) = (e.cross_track_m[i], e.heading_rad[i].abs());
        sum_d += d * d;
        sum_h += h * h;
        max_d = max_d.max(d);
        max_h = max_h.max(h);
        n += 1;
    }
    let rms = |s: f64| if n > 0 { (s / n as f64).sqrt() } else { 0.0 };
    let end_error = match (tracks.formation.last(), planned.last()) {
        (Some(a), Some(b)) => (a.x - b.x).hypot(a.y - b.y),
        _ => f64::NAN,
    };
    let figures = TrackingFigures {
        rms_m: rms(sum_d),
        max_m: max_d,
        heading_rms_rad: rms(sum_h),
        heading_max_rad: max_h,
        formation_max_m: e.formation_m.iter().copied().fold(0.0, f64::max),
        end_error_m: end_error,
    };
    let tracking = match plan.tracking {
        mprd_common::tracking::TrackingMethod::Predecessor => "predecessor".to_string(),
        mprd_common::tracking::TrackingMethod::Planned { .. } => "mprd".to_string(),
    };
    let mode = (ModeSummary::of(plan.mode), plan.mode.to_string());
    summary_of(scenario, tracking, mode, data, fleet, tracks, run, lag_cycles, figures)
}

/// The summary of a drive whose tracking `figures` are known: everything else from the data,
/// the tracks and the nodes' figures.
#[allow(clippy::too_many_arguments)]
pub fn summary_of(
    scenario: &str,
    tracking: String,
    (mode, mode_text): (ModeSummary, String),
    data: &DriveData,
    fleet: &Fleet,
    tracks: &Tracks,
    run: &RunFigures,
    lag_cycles: usize,
    figures: TrackingFigures,
) -> Summary {
    let began: Vec<f64> = run.statuses.iter().filter_map(|s| s.began_true_us).collect();
    let skew = (began.len() == run.statuses.len() && !began.is_empty()).then(|| {
        began.iter().cloned().fold(f64::NEG_INFINITY, f64::max) - began.iter().cloned().fold(f64::INFINITY, f64::min)
    });
    let loads: Vec<f64> = run.statuses.iter().filter_map(|s| s.bus_load_max).collect();
    Summary {
        scenario: scenario.to_string(),
        tracking,
        mode,
        mode_text,
        cycle_ms: data.cycle_us as f64 / 1000.0,
        cycles: tracks.align.iter().filter(|a| !**a).count() as u64,
        align_cycles: tracks.align.iter().filter(|a| **a).count() as u64,
        late_commands: run.statuses.iter().map(|s| s.late).sum(),
        missing_commands: run.statuses.iter().map(|s| s.missing).sum(),
        pt_underruns: run.statuses.iter().map(|s| s.pt_underruns).sum(),
        reconfigured_commands: run.statuses.iter().map(|s| s.reconfigured).sum(),
        reconfigured_max_distance: run.statuses.iter().map(|s| s.reconfigured_max_distance).fold(0.0, f64::max),
        tracking_law: run.statuses.iter().find_map(|s| s.tracking_law.clone()),
        steer_error_max_rad: steer_error_max(data, fleet, lag_cycles),
        drive_lag_cycles: lag_cycles,
        drive_delay_cycles: measured_delay_cycles(data, fleet),
        tracking_rms_m: figures.rms_m,
        tracking_max_m: figures.max_m,
        heading_rms_rad: figures.heading_rms_rad,
        heading_max_rad: figures.heading_max_rad,
        formation_max_m: figures.formation_max_m,
        end_error_m: figures.end_error_m,
        start_skew_max_us: skew,
        start_held_max_us: run.statuses.iter().map(|s| s.start_held_us).max().unwrap_or(0) as f64,
        clock_offset_error_max_us: run.clock_errors_us.iter().map(|e| e.abs()).reduce(f64::max),
        footprint: run.footprint.clone(),
        bus_load_max_fraction: loads.into_iter().reduce(f64::max),
        process_stall_max_ms: run.statuses.iter().map(|s| s.stall_max_us).max().unwrap_or(0) as f64 / 1000.0,
        process_stalls: run.statuses.iter().map(|s| s.stalls).sum(),
        cycle_late_max_ms: run.statuses.iter().map(|s| s.cycle_late_max_us).max().unwrap_or(0) as f64 / 1000.0,
        cycle_blocked_max_ms: run.statuses.iter().map(|s| s.cycle_blocked_max_us).max().unwrap_or(0) as f64 / 1000.0,
        realtime: run.statuses.iter().map(|s| format!("{}: {}", s.robot, s.realtime)).collect(),
        faults: run.statuses.iter().flat_map(|s| s.faults.iter().map(move |f| format!("{}: {f}", s.robot))).collect(),
        events: data.events.clone(),
        fault_events: data.fault_events.clone(),
        stop_reason: run.statuses.iter().find_map(|s| s.stop_reason.clone()),
        own_paths: None,
    }
}

/// The most cycles [`measured_delay_cycles`] tries.
const MAX_MEASURED_DELAY: f64 = 10.0;

/// The drive delay (cycles, to 0.05) of a drive: the shift d that minimises the RMS of
/// ω_actual(k) − ω_set(k − d) over every driven wheel of every robot in `ok` mode and every
/// cycle, ω_set interpolated linearly between cycles. `None` if no wheel's set speed changed (a
/// delay has nothing to show itself in).
pub fn measured_delay_cycles(data: &DriveData, fleet: &Fleet) -> Option<f64> {
    let records = in_order(data);
    let mut series: Vec<(Vec<f64>, Vec<f64>)> = Vec::new();
    for robot in &fleet.robots {
        for (j, wheel) in robot.model.wheels.iter().enumerate() {
            if wheel.drive_node.is_none() {
                continue;
            }
            let (mut set, mut actual) = (Vec::with_capacity(records.len()), Vec::with_capacity(records.len()));
            for r in &records {
                let w = r.robots.iter().find(|s| s.robot == robot.name).and_then(|s| s.wheels.get(j));
                let w = w.filter(|w| w.mode == wheel.mode);
                set.push(w.map_or(f64::NAN, |w| w.omega_set));
                actual.push(w.map_or(f64::NAN, |w| w.omega_actual));
            }
            if set.iter().filter(|v| v.is_finite()).any(|v| (v - set[0]).abs() > 1e-6) {
                series.push((set, actual));
            }
        }
    }
    if series.is_empty() {
        return None;
    }
    let rms = |d: f64| {
        let (mut sum, mut n) = (0.0, 0usize);
        for (set, actual) in &series {
            for (k, a) in actual.iter().enumerate() {
                let t = k as f64 - d;
                if t < 0.0 {
                    continue;
                }
                let i = (t.floor() as usize).min(set.len().saturating_sub(2));
                let u = t - i as f64;
                let s = set[i] * (1.0 - u) + set[i + 1] * u;
                let e = a - s;
                if e.is_finite() {
                    sum += e * e;
                    n += 1;
                }
            }
        }
        if n > 0 {
            (sum / n as f64).sqrt()
        } else {
            f64::INFINITY
        }
    };
    let steps = (MAX_MEASURED_DELAY / 0.05) as usize;
    let best = (0..=steps).map(|i| i as f64 * 0.05).map(|d| (d, rms(d))).fold((0.0, f64::INFINITY), |b, c| {
        if c.1 < b.1 {
            c
        } else {
            b
        }
    });
    best.1.is_finite().then_some(best.0)
}

/// The largest |β_actual(k) − β_set(k − lag)| of any wheel with a steering axis (rad).
fn steer_error_max(data: &DriveData, fleet: &Fleet, lag: usize) -> f64 {
    let records = in_order(data);
    let mut worst: f64 = 0.0;
    for robot in &fleet.robots {
        for (j, wheel) in robot.model.wheels.iter().enumerate() {
            if wheel.steer_node.is_none() {
                continue;
            }
            // A wheel that has faulted out of `ok` no longer follows its set angle.
            let beta = |r: &&CycleRecord| {
                r.robots
                    .iter()
                    .find(|s| s.robot == robot.name)
                    .and_then(|s| s.wheels.get(j))
                    .filter(|w| w.mode == wheel.mode)
                    .map(|w| (w.beta_set, w.beta_actual))
            };
            for pair in records.windows(lag + 1) {
                if let (Some((set, _)), Some((_, actual))) = (beta(&pair[0]), beta(&pair[lag])) {
                    worst = worst.max(wrap_angle(actual - set).abs());
                }
            }
        }
    }
    worst
}

/// `drive.csv`: one row per cycle and wheel — time, phase, ξ_m, the pose of p0,m, the planned
/// pose of the cycle, the robot's own pose, and the wheel's set and actual steering angle (rad)
/// and speed (rad/s).
pub fn csv(data: &DriveData, fleet: &Fleet, tracks: &Tracks, planned: &[Pose2]) -> String {
    let mut out = String::from(
        "k,t_s,phase,xi_x_mps,xi_y_mps,xi_theta_radps,x_m,y_m,theta_rad,plan_x_m,plan_y_m,plan_theta_rad,\
         robot,robot_x_m,robot_y_m,robot_theta_rad,\
         wheel,beta_set_rad,beta_actual_rad,omega_set_radps,omega_actual_radps,held\n",
    );
    let records = in_order(data);
    let plan = planned_of_records(planned, tracks);
    for (n, r) in records.iter().enumerate() {
        let p = tracks.formation[n];
        let q0 = plan[n];
        for (i, robot) in fleet.robots.iter().enumerate() {
            let Some(state) = r.robots.iter().find(|s| s.robot == robot.name) else { continue };
            let q = tracks.robots[i][n];
            for w in &state.wheels {
                let _ = writeln!(
                    out,
                    "{},{:.4},{},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{},{:.6},{:.6},{:.6},{},{:.6},{:.6},{:.5},{:.5},{}",
                    r.k,
                    tracks.t[n],
                    if r.align { "align" } else { "drive" },
                    r.xi_m[0],
                    r.xi_m[1],
                    r.xi_m[2],
                    p.x,
                    p.y,
                    p.theta,
                    q0.x,
                    q0.y,
                    q0.theta,
                    robot.name,
                    q.x,
                    q.y,
                    q.theta,
                    w.id,
                    w.beta_set,
                    w.beta_actual,
                    w.omega_set,
                    w.omega_actual,
                    state.held
                );
            }
        }
    }
    out
}

/// `path.svg`: planned (dashed) and actual (solid) x–y paths of p0,m and of each robot.
pub fn path_svg(title: &str, plan: &PlanSettings, planned: &[Pose2], fleet: &Fleet, tracks: &Tracks) -> String {
    let xy = |poses: &[Pose2]| poses.iter().map(|p| (p.x, p.y)).collect::<Vec<_>>();
    let mut series =
        vec![Series::new("", xy(planned), "black", true), Series::new("p0,m", xy(&tracks.formation), "black", false)];
    if fleet.robots.len() > 1 {
        for (i, robot) in fleet.robots.iter().enumerate() {
            let colour = PALETTE[i % PALETTE.len()];
            let planned_robot: Vec<Pose2> = planned.iter().map(|p| p.compose(robot.pose)).collect();
            series.push(Series::new("", xy(&planned_robot), colour, true));
            series.push(Series::new(robot.name.clone(), xy(&tracks.robots[i]), colour, false));
        }
    }
    let mut markers = Vec::new();
    if let Some(p) = planned.first() {
        markers.push(Marker { label: "start".into(), at: (p.x, p.y) });
    }
    if let DriveMode::EyeCatcher(x, y) = plan.mode {
        markers.push(Marker { label: "p_eye".into(), at: (x, y) });
    }
    let panel = Panel {
        title: "planned (dashed) vs. actual (solid)".into(),
        y_label: "y [m]".into(),
        series,
        markers,
        ..Panel::default()
    };
    svg::xy_plot(title, "x [m]", &panel)
}

/// Points (x, y) of a plot series.
type Points = Vec<(f64, f64)>;

/// Wheel `j` of `robot` over time (s): set and actual steering angle (°, `steering`) or speed
/// (rad/s), at every record that has it.
fn wheel_series(records: &[&CycleRecord], tracks: &Tracks, robot: &str, j: usize, steering: bool) -> (Points, Points) {
    let (mut set, mut actual) = (Vec::new(), Vec::new());
    for (n, r) in records.iter().enumerate() {
        let Some(w) = r.robots.iter().find(|s| s.robot == robot).and_then(|s| s.wheels.get(j)) else { continue };
        let t = tracks.t[n];
        if steering {
            set.push((t, w.beta_set.to_degrees()));
            actual.push((t, w.beta_actual.to_degrees()));
        } else {
            set.push((t, w.omega_set));
            actual.push((t, w.omega_actual));
        }
    }
    (set, actual)
}

/// One panel per wheel: set (dashed) and actual (solid) values over time.
fn wheel_panels(data: &DriveData, fleet: &Fleet, tracks: &Tracks, steering: bool, lag_s: f64) -> Vec<Panel> {
    let records = in_order(data);
    let mut panels = Vec::new();
    for robot in &fleet.robots {
        for (j, wheel) in robot.model.wheels.iter().enumerate() {
            let (set, actual) = wheel_series(&records, tracks, &robot.name, j, steering);
            let colour = PALETTE[panels.len() % PALETTE.len()];
            // What the actual value should follow: the set value, shifted by the drives' lag.
            let delayed: Vec<(f64, f64)> = set.iter().map(|&(t, v)| (t + lag_s, v)).collect();
            let following = following_error(&actual, &delayed);
            let unit = if steering { "°" } else { "rad/s" };
            panels.push(Panel {
                title: format!("robot {} · wheel {}", robot.name, wheel.id),
                y_label: if steering { "β [°]".into() } else { "ω [rad/s]".into() },
                series: vec![
                    Series::new("set", set, "#999", true),
                    Series::new(format!("set + drive lag {:.0} ms", lag_s * 1e3), delayed, "#333", true),
                    Series::new("actual", actual, colour, false),
                ],
                note: format!("following error (drive): {}", rms_max(&following, unit, 2)),
                shade: align_shade(),
                ..Panel::default()
            });
        }
    }
    panels
}

/// `steering.svg`: every wheel's steering angle, set, set delayed by the drives' lag `lag_s` (s),
/// and actual, over time (align at t < 0).
pub fn steering_svg(title: &str, data: &DriveData, fleet: &Fleet, tracks: &Tracks, lag_s: f64) -> String {
    svg::stacked(title, "t [s] (the drive starts at 0; align before)", &wheel_panels(data, fleet, tracks, true, lag_s))
}

/// `speeds.svg`: every wheel's speed, set, set delayed by the drives' lag, and actual, over time.
pub fn speeds_svg(title: &str, data: &DriveData, fleet: &Fleet, tracks: &Tracks, lag_s: f64) -> String {
    svg::stacked(title, "t [s] (the drive starts at 0; align before)", &wheel_panels(data, fleet, tracks, false, lag_s))
}

/// `errors.svg`: over time, the distance of p0,m from the plan, its heading error, and the
/// formation figure's error; each with its RMS and max over the drive, the align phase shaded.
pub fn errors_svg(title: &str, planned: &[Pose2], fleet: &Fleet, tracks: &Tracks) -> String {
    let e = errors(planned, fleet, tracks);
    let series = |values: &[f64], scale: f64| -> Vec<(f64, f64)> {
        tracks.t.iter().zip(values).map(|(&t, &v)| (t, v * scale)).collect()
    };
    let panel = |title: &str, y_label: &str, unit: &str, points: Vec<(f64, f64)>, colour: &str| Panel {
        title: title.into(),
        y_label: y_label.into(),
        note: rms_max(&points, unit, 1),
        series: vec![Series::new("", points, colour, false)],
        shade: align_shade(),
        ..Panel::default()
    };
    let panels = [
        panel("distance of p0,m from the planned path", "[mm]", "mm", series(&e.cross_track_m, 1e3), PALETTE[0]),
        panel(
            "heading error of p0,m against the plan",
            "[°]",
            "°",
            series(&e.heading_rad, 180.0 / std::f64::consts::PI),
            PALETTE[1],
        ),
        panel(
            "formation figure: largest robot offset from its place",
            "[mm]",
            "mm",
            series(&e.formation_m, 1e3),
            PALETTE[2],
        ),
    ];
    svg::stacked(title, TIME_AXIS, &panels)
}

/// The x axis of every plot over time.
const TIME_AXIS: &str = "t [s] (the drive starts at 0; align before, shaded)";

/// The align phase (t < 0), shaded in plots over time.
fn align_shade() -> Option<(f64, f64, String)> {
    Some((f64::NEG_INFINITY, 0.0, "align".to_string()))
}

/// "RMS … · max …" of |y| over the drive (t ≥ 0), or "—" without drive samples.
fn rms_max(points: &[(f64, f64)], unit: &str, decimals: usize) -> String {
    let drive: Vec<f64> = points.iter().filter(|(t, v)| *t >= 0.0 && v.is_finite()).map(|(_, v)| v.abs()).collect();
    if drive.is_empty() {
        return "RMS — · max —".to_string();
    }
    let rms = (drive.iter().map(|v| v * v).sum::<f64>() / drive.len() as f64).sqrt();
    let max = drive.iter().copied().fold(0.0, f64::max);
    format!("RMS {rms:.decimals$} {unit} · max {max:.decimals$} {unit}")
}

/// actual − reference at every actual sample that has a reference at or before it (both
/// sorted by time).
fn following_error(actual: &[(f64, f64)], reference: &[(f64, f64)]) -> Vec<(f64, f64)> {
    actual
        .iter()
        .filter_map(|&(t, v)| {
            let i = reference.partition_point(|(tr, _)| *tr <= t + 1e-9);
            (i > 0).then(|| (t, v - reference[i - 1].1))
        })
        .collect()
}

/// `following.svg`: every wheel's following error over time, steering (actual β − set β
/// delayed by the drives' lag `lag_s`) and speed (likewise ω), with RMS and max over the drive.
pub fn following_svg(title: &str, data: &DriveData, fleet: &Fleet, tracks: &Tracks, lag_s: f64) -> String {
    let records = in_order(data);
    let mut panels = Vec::new();
    for robot in &fleet.robots {
        for (j, wheel) in robot.model.wheels.iter().enumerate() {
            for steering in [true, false] {
                let (set, actual) = wheel_series(&records, tracks, &robot.name, j, steering);
                let delayed: Vec<(f64, f64)> = set.iter().map(|&(t, v)| (t + lag_s, v)).collect();
                let error = following_error(&actual, &delayed);
                let (what, unit) = if steering { ("steering", "°") } else { ("speed", "rad/s") };
                panels.push(Panel {
                    title: format!("robot {} · wheel {} · {what}", robot.name, wheel.id),
                    y_label: format!("error [{unit}]"),
                    note: rms_max(&error, unit, 2),
                    series: vec![Series::new("", error, PALETTE[panels.len() / 2 % PALETTE.len()], false)],
                    shade: align_shade(),
                    ..Panel::default()
                });
            }
        }
    }
    svg::stacked(title, TIME_AXIS, &panels)
}

/// `twist.svg`: the commanded ξ_m against the fused odometry's twist of p0,m (Σ_R,m), each
/// component over time, with the odometry's deviation from the command delayed by the drives'
/// lag `lag_s` (RMS and max over the drive).
pub fn twist_svg(title: &str, data: &DriveData, tracks: &Tracks, lag_s: f64) -> String {
    let records = in_order(data);
    let parts = [("ẋ", "[m/s]", "m/s"), ("ẏ", "[m/s]", "m/s"), ("θ̇", "[rad/s]", "rad/s")];
    let panels: Vec<Panel> = parts
        .iter()
        .enumerate()
        .map(|(i, (name, y_label, unit))| {
            let cmd: Vec<(f64, f64)> = records.iter().enumerate().map(|(n, r)| (tracks.t[n], r.xi_m[i])).collect();
            let odom: Vec<(f64, f64)> = records.iter().enumerate().map(|(n, r)| (tracks.t[n], r.twist[i])).collect();
            let delayed: Vec<(f64, f64)> = cmd.iter().map(|&(t, v)| (t + lag_s, v)).collect();
            Panel {
                title: format!("{name} of p0,m: commanded ξ_m and odometry"),
                y_label: y_label.to_string(),
                note: format!(
                    "odometry − command (drive lag aligned): {}",
                    rms_max(&following_error(&odom, &delayed), unit, 4)
                ),
                series: vec![
                    Series::new("ξ_m commanded", cmd, "#333", true),
                    Series::new("odometry", odom, PALETTE[i], false),
                ],
                shade: align_shade(),
                ..Panel::default()
            }
        })
        .collect();
    svg::stacked(title, TIME_AXIS, &panels)
}

/// `timing.svg`: what the network and the machine did to the drive, over time: each slave's
/// error of its master-time estimate with its uncertainty band (µs), the commands each robot
/// held (late or missing, counted), the longest process hold and the latest cycle wake-up so
/// far (ms), and the bus load (largest ten-cycle window so far). From the recorded states and
/// the statuses `launch` sampled during the drive (`timeline`; master drift `master_drift_ppm`).
pub fn timing_svg(
    title: &str,
    data: &DriveData,
    fleet: &Fleet,
    tracks: &Tracks,
    timeline: &[Vec<Status>],
    master_drift_ppm: f64,
) -> String {
    let records = in_order(data);
    // Master time (µs) at t = 0: the first drive cycle's.
    let t0 = records.iter().zip(&tracks.t).find(|(_, t)| **t >= 0.0).map(|(r, t)| r.t_us as f64 - t * 1e6);
    let t_of = |master_us: f64| t0.map_or(f64::NAN, |t0| (master_us - t0) * 1e-6);
    let mut clock = Panel {
        title: "error of each slave's master-time estimate, and its uncertainty band".into(),
        y_label: "[µs]".into(),
        shade: align_shade(),
        ..Panel::default()
    };
    let mut held = Panel {
        title: "commands held (late or missing), counted".into(),
        y_label: "[cycles]".into(),
        shade: align_shade(),
        min_y_span: 2.0,
        ..Panel::default()
    };
    let mut machine = Panel {
        title: "longest process hold and latest cycle wake-up so far".into(),
        y_label: "[ms]".into(),
        shade: align_shade(),
        ..Panel::default()
    };
    let mut bus = Panel {
        title: "CAN bus load: busiest ten-cycle window so far".into(),
        y_label: "[busy fraction]".into(),
        shade: align_shade(),
        min_y_span: 0.2,
        ..Panel::default()
    };
    let mut worst_error: Option<f64> = None;
    for (i, robot) in fleet.robots.iter().enumerate() {
        let colour = PALETTE[i % PALETTE.len()];
        let mut count = 0u64;
        let counted: Vec<(f64, f64)> = records
            .iter()
            .zip(&tracks.t)
            .filter_map(|(r, t)| {
                let st = r.robots.iter().find(|s| s.robot == robot.name)?;
                count += u64::from(st.held);
                Some((*t, count as f64))
            })
            .collect();
        held.series.push(Series::new(robot.name.clone(), counted, colour, false));
        let (mut stall, mut late, mut load) = (Vec::new(), Vec::new(), Vec::new());
        let (mut error, mut upper, mut lower) = (Vec::new(), Vec::new(), Vec::new());
        for sample in timeline {
            let (Some(master), Some(s)) = (sample.first(), sample.iter().find(|s| s.robot == robot.name)) else {
                continue;
            };
            let t = t_of(master.local_us);
            stall.push((t, s.stall_max_us as f64 * 1e-3));
            late.push((t, s.cycle_late_max_us as f64 * 1e-3));
            if let Some(b) = s.bus_load_max {
                load.push((t, b));
            }
            if i > 0 && s.clock_offset_us.is_finite() && s.clock_uncertainty_us.is_finite() {
                let errors = crate::launch::clock_errors(&[master.clone(), s.clone()], master_drift_ppm);
                if let Some(e) = errors.first() {
                    error.push((t, *e));
                    upper.push((t, s.clock_uncertainty_us));
                    lower.push((t, -s.clock_uncertainty_us));
                    worst_error = Some(worst_error.unwrap_or(0.0).max(e.abs()));
                }
            }
        }
        if i > 0 {
            clock.series.push(Series::band(format!("{} bound", robot.name), upper, lower, colour));
            clock.series.push(Series::new(robot.name.clone(), error, colour, false));
        }
        machine.series.push(Series::new(format!("{} held", robot.name), stall, colour, false));
        machine.series.push(Series::new(format!("{} late", robot.name), late, colour, true));
        if !load.is_empty() {
            bus.series.push(Series::new(robot.name.clone(), load, colour, false));
        }
    }
    clock.note = worst_error.map_or("largest error —".to_string(), |e| format!("largest error {e:.0} µs"));
    let total: f64 = held.series.iter().filter_map(|s| s.points.last().map(|p| p.1)).sum();
    held.note = format!("{total:.0} held in all");
    let mut panels = vec![clock, held, machine];
    if bus.series.is_empty() {
        bus.note = "not observed (no simulated bus)".into();
    }
    panels.push(bus);
    svg::stacked(title, TIME_AXIS, &panels)
}

/// The summary as a table for the terminal.
pub fn table(s: &Summary) -> String {
    let opt = |v: Option<f64>, unit: &str, scale: f64, decimals: usize| {
        v.map_or("n/a".to_string(), |v| format!("{:.decimals$} {unit}", v * scale))
    };
    // Figures of the drive itself are not zeros when it never drove (stopped during align).
    let drove = |figure: String| if s.cycles == 0 { "— (no drive cycles)".to_string() } else { figure };
    let rows: Vec<(&str, String)> = vec![
        ("scenario", s.scenario.clone()),
        (
            "tracking",
            match &s.tracking_law {
                Some(law) => format!("{} ({law} feedback)", s.tracking),
                None => s.tracking.clone(),
            },
        ),
        ("mode", s.mode_text.clone()),
        ("T_d", format!("{:.1} ms", s.cycle_ms)),
        ("cycles (align + drive)", format!("{} + {}", s.align_cycles, s.cycles)),
        ("late / missing commands", format!("{} / {}", s.late_commands, s.missing_commands)),
        ("PT underruns", s.pt_underruns.to_string()),
        (
            "reconfigured ξ_m",
            if s.reconfigured_commands == 0 {
                "0".to_string()
            } else {
                format!("{} (largest change {:.4} m/s)", s.reconfigured_commands, s.reconfigured_max_distance)
            },
        ),
        ("tracking RMS / max", drove(format!("{:.1} / {:.1} mm", s.tracking_rms_m * 1e3, s.tracking_max_m * 1e3))),
        (
            "heading RMS / max",
            drove(format!("{:.2} / {:.2} °", s.heading_rms_rad.to_degrees(), s.heading_max_rad.to_degrees())),
        ),
        ("formation max", format!("{:.1} mm", s.formation_max_m * 1e3)),
        (
            "steering error max",
            format!("{:.1} ° (actual vs set, drive lag aligned)", s.steer_error_max_rad.to_degrees()),
        ),
        (
            "drive delay",
            match s.drive_delay_cycles {
                Some(d) => format!("{d:.2} cycles measured, {} planned with", s.drive_lag_cycles),
                None => format!("{} cycles planned with (no speed change to measure it in)", s.drive_lag_cycles),
            },
        ),
        ("end error", drove(format!("{:.1} mm", s.end_error_m * 1e3))),
        (
            "start skew",
            match s.start_skew_max_us {
                Some(skew) if s.start_held_max_us > 0.0 => {
                    format!("{skew:.0} µs (a node's process held {:.0} µs as it began)", s.start_held_max_us)
                }
                other => opt(other, "µs", 1.0, 0),
            },
        ),
        ("clock offset error max", opt(s.clock_offset_error_max_us, "µs", 1.0, 0)),
        ("bus load max", opt(s.bus_load_max_fraction, "%", 100.0, 1)),
        (
            "process stalls",
            format!(
                "{} cycles, longest {:.1} ms (cycle loop at most {:.1} ms late, {:.1} ms of it blocked)",
                s.process_stalls, s.process_stall_max_ms, s.cycle_late_max_ms, s.cycle_blocked_max_ms
            ),
        ),
        ("scheduling", s.realtime.join("; ")),
        (
            "CPU (share of a core)",
            if s.footprint.is_empty() {
                "n/a".into()
            } else {
                s.footprint
                    .iter()
                    .map(|f| {
                        let rss = f.rss_max_mib.map_or(String::new(), |m| format!(", {m:.0} MiB"));
                        format!(
                            "{} {:.1} % ({:.1} % without its simulated drives{rss})",
                            f.robot, f.cpu_percent, f.node_cpu_percent
                        )
                    })
                    .collect::<Vec<_>>()
                    .join("; ")
            },
        ),
        ("faults", if s.faults.is_empty() { "none".into() } else { s.faults.join("; ") }),
        (
            "wheel faults",
            if s.fault_events.is_empty() {
                "none".into()
            } else {
                s.fault_events
                    .iter()
                    .map(|e| {
                        format!(
                            "cycle {}: {} wheel {} {}, dim B_m {} → {}: {} after {} cycles",
                            e.cycle,
                            e.robot,
                            e.wheel,
                            e.mode.name(),
                            e.dim_b_before,
                            e.dim_b_after,
                            e.decision,
                            e.reaction_cycles
                        )
                    })
                    .collect::<Vec<_>>()
                    .join("; ")
            },
        ),
        ("events", if s.events.is_empty() { "none".into() } else { s.events.join("; ") }),
    ];
    let mut out = String::new();
    for (k, v) in rows {
        let _ = writeln!(out, "  {k:<26} {v}");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use mprd_common::messages::{CycleRecord, RobotState, WheelSample};

    fn fleet() -> Fleet {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/examples/distributed.toml");
        mprd_node::files::load_fleet(&dir).expect("fleet")
    }

    /// Records of a formation moving straight along x at `v` m/s for `n` cycles, the right robot
    /// rolling `slow` times as fast.
    fn data(n: u64, v: f64, slow: f64) -> DriveData {
        let mut cycles = Vec::new();
        let dt = 0.01;
        for k in 0..n {
            let state = |name: &str, vx: f64| RobotState {
                robot: name.into(),
                k,
                t_us: k * 10_000,
                xi: [v, 0.0, 0.0],
                held: false,
                rows_behind: 0,
                wheels: vec![WheelSample {
                    id: 1,
                    beta_set: 0.1,
                    omega_set: 2.0,
                    beta_actual: 0.1,
                    omega_actual: 2.0,
                    beta_mean: 0.1,
                    ..WheelSample::default()
                }],
                odometry_twist: [vx, 0.0, 0.0],
            };
            cycles.push(CycleRecord {
                k,
                t_us: k * 10_000,
                xi_m: [v, 0.0, 0.0],
                align: k < 2,
                robots: vec![state("left", v), state("right", v * slow)],
                pose: [v * dt * (k + 1) as f64, 0.0, 0.0],
                twist: [v, 0.0, 0.0],
                robot_poses: Vec::new(),
            });
        }
        DriveData {
            cycle_us: 10_000,
            robots: vec!["left".into(), "right".into()],
            cycles,
            events: vec![],
            fault_events: vec![],
        }
    }

    fn plan() -> PlanSettings {
        PlanSettings {
            start: [0.0, 0.0, 0.0],
            pieces: vec![mprd_common::path::Piece::Line { length: 1.0 }],
            speed: 0.5,
            accel: 1.0,
            decel: 1.0,
            mode: DriveMode::FixedTheta(0.0),
            tracking: mprd_common::tracking::TrackingMethod::Planned { horizon: 0.3 },
            initial_heading: None,
            steering: Vec::new(),
        }
    }

    #[test]
    fn a_faithful_drive_has_no_errors_and_a_slow_robot_opens_a_gap() {
        let fleet = fleet();
        let planned: Vec<Pose2> = (0..=200).map(|k| Pose2::new(k as f64 * 0.005, 0.0, 0.0)).collect();
        let d = data(100, 0.5, 1.0);
        let t = tracks(&d, &fleet, Pose2::IDENTITY);
        let s = summarize("t", &plan(), &planned, &d, &fleet, &t, &RunFigures::default(), 3);
        assert_eq!((s.cycles, s.align_cycles), (98, 2));
        assert!(s.tracking_max_m < 1e-12 && s.formation_max_m < 1e-12, "{s:?}");
        assert!((t.t[2] - 0.0).abs() < 1e-12 && t.t[0] < 0.0);
        // The right robot rolls 2 % slower: after 1 s at 0.5 m/s it is 10 mm behind.
        let d = data(100, 0.5, 0.98);
        let t = tracks(&d, &fleet, Pose2::IDENTITY);
        let s = summarize("t", &plan(), &planned, &d, &fleet, &t, &RunFigures::default(), 3);
        assert!((s.formation_max_m - 0.01).abs() < 1e-9, "{}", s.formation_max_m);
        let csv = csv(&d, &fleet, &t, &planned);
        assert_eq!(csv.lines().count(), 1 + 100 * 2);
        assert!(csv.lines().nth(1).is_some_and(|l| l.contains(",align,") && l.contains(",left,")));
        let svg = path_svg("p", &plan(), &planned, &fleet, &t);
        assert_eq!(svg.matches("<polyline").count(), 6);
        assert_eq!(steering_svg("s", &d, &fleet, &t, 0.03).matches("<polyline").count(), 6);
        assert_eq!(errors_svg("e", &planned, &fleet, &t).matches("<polyline").count(), 3);
        let header: Vec<&str> = csv.lines().next().unwrap_or("").split(',').collect();
        let row: Vec<&str> = csv.lines().nth(3).unwrap_or("").split(',').collect();
        let col = |name: &str| header.iter().position(|h| *h == name).unwrap_or(usize::MAX);
        // Align records show the plan's first pose; the second drive cycle, its second.
        let row3: Vec<&str> = csv.lines().nth(7).unwrap_or("").split(',').collect();
        assert_eq!(row.get(col("plan_x_m")), Some(&"0.000000"), "{row:?}");
        assert_eq!(row3.get(col("plan_x_m")), Some(&"0.005000"), "{row3:?}");
    }

    #[test]
    fn a_drive_stopped_during_align_shows_no_tracking_figures_as_zeros() {
        let fleet = fleet();
        let planned: Vec<Pose2> = (0..=200).map(|k| Pose2::new(k as f64 * 0.005, 0.0, 0.0)).collect();
        let mut d = data(2, 0.0, 1.0);
        d.cycles.retain(|c| c.align);
        let t = tracks(&d, &fleet, Pose2::IDENTITY);
        let s = summarize("t", &plan(), &planned, &d, &fleet, &t, &RunFigures::default(), 3);
        assert_eq!((s.cycles, s.align_cycles), (0, 2));
        let text = table(&s);
        let row = |name: &str| text.lines().find(|l| l.contains(name)).unwrap_or("").to_string();
        for name in ["tracking RMS / max", "heading RMS / max", "end error"] {
            assert!(row(name).contains("— (no drive cycles)"), "{name}: {text}");
        }
        // A drive that drove shows its figures.
        let d = data(100, 0.5, 1.0);
        let t = tracks(&d, &fleet, Pose2::IDENTITY);
        let s = summarize("t", &plan(), &planned, &d, &fleet, &t, &RunFigures::default(), 3);
        assert!(table(&s).lines().any(|l| l.contains("tracking RMS / max") && l.contains(" mm")));
    }

    #[test]
    fn cross_track_distance_and_heading_of_the_nearest_point() {
        let path = [Pose2::new(0.0, 0.0, 0.0), Pose2::new(1.0, 0.0, 0.0), Pose2::new(1.0, 1.0, 1.0)];
        let (d, h) = nearest(&path, Pose2::new(0.5, 0.2, 0.0));
        assert!((d - 0.2).abs() < 1e-12 && h.abs() < 1e-12);
        let (d, h) = nearest(&path, Pose2::new(1.1, 0.5, 0.0));
        assert!((d - 0.1).abs() < 1e-12 && (h - 0.5).abs() < 1e-12);
    }
}
