//! Paths of the multi-robot centre p0,m (SPEC §7): lines, arcs and waypoint lists with blend
//! radius, a speed profile with acceleration and deceleration limits, drive modes (fixed θ,
//! eye-catcher, tangent), and the sampling into one planned pose per cycle.
//!
//! ```toml
//! start = [0.0, 0.0, 0.0]      # x (m), y (m), heading (rad) of the path's start in Σ_I
//! speed = 0.3                  # travel speed (m/s)
//! accel = 0.3                  # m/s²
//! decel = 0.3                  # m/s²
//! max_lateral_accel = 1.0      # v²/r limit in arcs (m/s²), optional
//! [[segment]]
//! line = 1.0                   # straight ahead, length (m)
//! [[segment]]
//! arc = { radius = 0.6, angle = 1.5708 }   # left for angle > 0, right for < 0
//! [[segment]]
//! waypoints = [[3.0, 1.0], [4.0, 0.0]]    # lines through the points …
//! blend = 0.3                              # … with arcs of this radius at the corners
//! ```
//!
//! Segments follow each other tangentially; a waypoint list must leave in the current heading.

use crate::model::{DefinitionError, Source};
use crate::twist::{wrap_angle, Pose2, Twist};
use serde::{Deserialize, Serialize};
use toml::Spanned;

/// One piece of path geometry, from the end of the previous one.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub enum Piece {
    /// Straight, `length` m.
    Line {
        /// Length (m).
        length: f64,
    },
    /// Circular arc of `radius` m turning by `angle` rad (left if positive).
    Arc {
        /// Radius (m).
        radius: f64,
        /// Turning angle (rad).
        angle: f64,
    },
}

impl Piece {
    /// Arc length (m).
    pub fn length(&self) -> f64 {
        match *self {
            Piece::Line { length } => length,
            Piece::Arc { radius, angle } => radius * angle.abs(),
        }
    }

    /// Pose after `s` m from `start` (heading = tangent).
    pub fn pose_at(&self, start: Pose2, s: f64) -> Pose2 {
        match *self {
            Piece::Line { .. } => {
                let (sn, cs) = start.theta.sin_cos();
                Pose2::new(start.x + s * cs, start.y + s * sn, start.theta)
            }
            Piece::Arc { radius, angle } => {
                let k = angle.signum() / radius;
                start.integrate(Twist::new(1.0, 0.0, k), s)
            }
        }
    }

    /// Curvature (1/m, positive to the left).
    pub fn curvature(&self) -> f64 {
        match *self {
            Piece::Line { .. } => 0.0,
            Piece::Arc { radius, angle } => angle.signum() / radius,
        }
    }
}

/// How the formation's orientation θ follows the path (SPEC §7).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub enum DriveMode {
    /// θ constant.
    FixedTheta(f64),
    /// x_R,m always points at a fixed point (x, y) in Σ_I.
    EyeCatcher(f64, f64),
    /// x_R,m along the path's tangent.
    Tangent,
}

impl DriveMode {
    /// θ (rad) at path pose `p` (heading = tangent).
    pub fn theta(&self, p: Pose2) -> f64 {
        match *self {
            DriveMode::FixedTheta(t) => t,
            DriveMode::EyeCatcher(x, y) => (y - p.y).atan2(x - p.x),
            DriveMode::Tangent => p.theta,
        }
    }
}

/// A validated path with its speed limits.
#[derive(Debug, Clone, PartialEq)]
pub struct Path {
    /// Start pose (heading = initial tangent) in Σ_I.
    pub start: Pose2,
    /// The pieces, in order.
    pub pieces: Vec<Piece>,
    /// Travel speed (m/s).
    pub speed: f64,
    /// Acceleration limit (m/s²).
    pub accel: f64,
    /// Deceleration limit (m/s²).
    pub decel: f64,
    starts: Vec<(f64, Pose2)>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawArc {
    radius: f64,
    angle: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSegment {
    line: Option<f64>,
    arc: Option<RawArc>,
    waypoints: Option<Vec<[f64; 2]>>,
    blend: Option<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPath {
    start: Option<[f64; 3]>,
    speed: f64,
    accel: f64,
    decel: f64,
    max_lateral_accel: Option<f64>,
    segment: Vec<Spanned<RawSegment>>,
}

/// Tolerance for "the waypoint list leaves in the current heading" (rad).
const HEADING_TOLERANCE: f64 = 1e-3;

impl Path {
    /// A path from pieces, checked.
    pub fn new(start: Pose2, pieces: Vec<Piece>, speed: f64, accel: f64, decel: f64) -> Result<Path, String> {
        for (name, v) in [("speed", speed), ("accel", accel), ("decel", decel)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be a positive number (got {v})"));
            }
        }
        if pieces.is_empty() {
            return Err("the path has no segments".into());
        }
        let mut starts = Vec::with_capacity(pieces.len());
        let (mut s, mut pose) = (0.0, start);
        for (i, p) in pieces.iter().enumerate() {
            match *p {
                Piece::Line { length } if !(length.is_finite() && length > 0.0) => {
                    return Err(format!("segment {}: line length must be positive (got {length})", i + 1))
                }
                Piece::Arc { radius, angle }
                    if !(radius.is_finite() && radius > 0.0 && angle.is_finite() && angle != 0.0) =>
                {
                    return Err(format!("segment {}: arc needs a positive radius and a non-zero angle", i + 1))
                }
                _ => {}
            }
            starts.push((s, pose));
            pose = p.pose_at(pose, p.length());
            s += p.length();
        }
        Ok(Path { start, pieces, speed, accel, decel, starts })
    }

    /// Parses and checks a path from TOML; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Path, DefinitionError> {
        let src = Source { origin, text };
        let raw: RawPath = toml::from_str(text).map_err(|e| src.toml_error(&e))?;
        let start = raw.start.map_or(Pose2::IDENTITY, |[x, y, t]| Pose2::new(x, y, t));
        if ![start.x, start.y, start.theta].iter().all(|v| v.is_finite()) {
            return Err(src.error(None, "start must be three finite numbers"));
        }
        let mut pieces = Vec::new();
        let mut pose = start;
        for (i, seg) in raw.segment.iter().enumerate() {
            let at = Some(seg.span().start);
            let r = seg.get_ref();
            let err = |m: String| src.error(at, format!("segment {}: {m}", i + 1));
            let new: Vec<Piece> = match (r.line, &r.arc, &r.waypoints) {
                (Some(length), None, None) => vec![Piece::Line { length }],
                (None, Some(a), None) => vec![Piece::Arc { radius: a.radius, angle: a.angle }],
                (None, None, Some(points)) => waypoint_pieces(pose, points, r.blend.unwrap_or(0.0)).map_err(err)?,
                _ => return Err(err("give exactly one of line, arc or waypoints".into())),
            };
            if r.blend.is_some() && r.waypoints.is_none() {
                return Err(err("blend belongs to a waypoints segment".into()));
            }
            for p in new {
                if let Piece::Arc { radius, .. } = p {
                    let lateral = raw.speed * raw.speed / radius;
                    if let Some(limit) = raw.max_lateral_accel {
                        if lateral > limit {
                            return Err(err(format!(
                                "radius {radius} m at {} m/s needs {lateral:.2} m/s² lateral acceleration, more than max_lateral_accel = {limit}",
                                raw.speed
                            )));
                        }
                    }
                }
                pose = p.pose_at(pose, p.length());
                pieces.push(p);
            }
        }
        Path::new(start, pieces, raw.speed, raw.accel, raw.decel).map_err(|m| src.error(None, m))
    }

    /// Total length (m).
    pub fn length(&self) -> f64 {
        self.pieces.iter().map(Piece::length).sum()
    }

    /// Pose at arc length `s` (clamped to the path), heading = tangent.
    pub fn pose_at(&self, s: f64) -> Pose2 {
        let s = s.clamp(0.0, self.length());
        let i = self.starts.iter().rposition(|(s0, _)| *s0 <= s).unwrap_or(0);
        let (s0, p0) = self.starts[i];
        self.pieces[i].pose_at(p0, s - s0)
    }

    /// Duration (s) of the drive with the trapezoidal speed profile.
    pub fn duration(&self) -> f64 {
        let (t, _) = self.profile();
        t[3]
    }

    /// Times of the profile's corners [0, end of accel, start of decel, end] and the peak speed.
    fn profile(&self) -> ([f64; 4], f64) {
        let l = self.length();
        let (a, d) = (self.accel, self.decel);
        let mut v = self.speed;
        if v * v / (2.0 * a) + v * v / (2.0 * d) > l {
            v = (2.0 * l * a * d / (a + d)).sqrt();
        }
        let t1 = v / a;
        let cruise = (l - v * v / (2.0 * a) - v * v / (2.0 * d)).max(0.0) / v;
        let t2 = t1 + cruise;
        ([0.0, t1, t2, t2 + v / d], v)
    }

    /// Arc length (m) reached at time `t` (s).
    pub fn s_at(&self, t: f64) -> f64 {
        let ([_, t1, t2, t3], v) = self.profile();
        let t = t.clamp(0.0, t3);
        if t <= t1 {
            0.5 * self.accel * t * t
        } else if t <= t2 {
            0.5 * self.accel * t1 * t1 + v * (t - t1)
        } else {
            let td = t - t2;
            0.5 * self.accel * t1 * t1 + v * (t2 - t1) + v * td - 0.5 * self.decel * td * td
        }
    }

    /// Planned poses of p0,m in Σ_I, one per cycle of `dt` s, from the start to standstill at
    /// the end, with θ from `mode`.
    pub fn sample(&self, dt: f64, mode: DriveMode) -> Vec<Pose2> {
        let n = (self.duration() / dt).ceil() as usize;
        (0..=n)
            .map(|k| {
                let p = self.pose_at(self.s_at(k as f64 * dt));
                Pose2::new(p.x, p.y, mode.theta(p))
            })
            .collect()
    }
}

/// Lines through `points` from `pose` with fillet arcs of radius `blend` at the corners.
fn waypoint_pieces(pose: Pose2, points: &[[f64; 2]], blend: f64) -> Result<Vec<Piece>, String> {
    if points.is_empty() {
        return Err("waypoints needs at least one point".into());
    }
    if !(blend.is_finite() && blend >= 0.0) {
        return Err(format!("blend must be a non-negative number (got {blend})"));
    }
    let mut all = vec![(pose.x, pose.y)];
    for p in points {
        if !(p[0].is_finite() && p[1].is_finite()) {
            return Err("waypoints must be finite".into());
        }
        all.push((p[0], p[1]));
    }
    let headings: Vec<f64> = all.windows(2).map(|w| (w[1].1 - w[0].1).atan2(w[1].0 - w[0].0)).collect();
    let lengths: Vec<f64> = all.windows(2).map(|w| (w[1].0 - w[0].0).hypot(w[1].1 - w[0].1)).collect();
    if let Some(i) = lengths.iter().position(|l| *l < 1e-9) {
        return Err(format!("waypoint {} repeats the point before it", i + 1));
    }
    let leave = wrap_angle(headings[0] - pose.theta);
    if leave.abs() > HEADING_TOLERANCE {
        return Err(format!(
            "the path is not continuous: the first waypoint lies {:.1}° off the current heading",
            leave.to_degrees()
        ));
    }
    // Each corner's fillet takes d = r·tan(|Δ|/2) from both adjacent lines.
    let turns: Vec<f64> = headings.windows(2).map(|h| wrap_angle(h[1] - h[0])).collect();
    let cut: Vec<f64> = turns.iter().map(|t| blend * (t.abs() / 2.0).tan()).collect();
    let mut pieces = Vec::new();
    for (i, &len) in lengths.iter().enumerate() {
        let before = if i > 0 { cut[i - 1] } else { 0.0 };
        let after = cut.get(i).copied().unwrap_or(0.0);
        let straight = len - before - after;
        if straight < -1e-9 {
            return Err(format!("blend radius {blend} m is too large for the corners at waypoint {} and {}", i, i + 1));
        }
        if straight > 1e-9 {
            pieces.push(Piece::Line { length: straight });
        }
        if let Some(&turn) = turns.get(i) {
            if turn.abs() > 1e-12 {
                if blend <= 0.0 {
                    return Err(format!(
                        "waypoint {} is a corner of {:.1}°: give a blend radius",
                        i + 1,
                        turn.to_degrees()
                    ));
                }
                pieces.push(Piece::Arc { radius: blend, angle: turn });
            }
        }
    }
    Ok(pieces)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    #[test]
    fn arcs_and_lines_join_tangentially() {
        let p = Path::new(
            Pose2::IDENTITY,
            vec![
                Piece::Line { length: 1.0 },
                Piece::Arc { radius: 0.5, angle: FRAC_PI_2 },
                Piece::Line { length: 1.0 },
            ],
            0.3,
            0.3,
            0.3,
        )
        .expect("valid");
        assert!((p.length() - (2.0 + 0.25 * std::f64::consts::PI)).abs() < 1e-12);
        let end = p.pose_at(p.length());
        assert!((end.x - 1.5).abs() < 1e-9 && (end.y - 1.5).abs() < 1e-9 && (end.theta - FRAC_PI_2).abs() < 1e-9);
    }

    #[test]
    fn speed_profile_respects_limits_and_ends_at_rest() {
        let p = Path::new(Pose2::IDENTITY, vec![Piece::Line { length: 2.0 }], 0.5, 0.25, 0.5).expect("valid");
        let dt = 0.01;
        let poses = p.sample(dt, DriveMode::FixedTheta(0.0));
        let mut last_v = 0.0;
        for w in poses.windows(2) {
            let v = (w[1].x - w[0].x) / dt;
            assert!(v <= 0.5 + 1e-9);
            assert!((v - last_v) / dt <= 0.25 + 1e-6 && (last_v - v) / dt <= 0.5 + 1e-6);
            last_v = v;
        }
        let end = poses[poses.len() - 1];
        assert!((end.x - 2.0).abs() < 1e-9, "{end:?}");
        // A short path never reaches the travel speed: a triangular profile.
        let short = Path::new(Pose2::IDENTITY, vec![Piece::Line { length: 0.1 }], 1.0, 0.5, 0.5).expect("valid");
        assert!((short.duration() - 2.0 * (0.1f64 / 0.5).sqrt()).abs() < 1e-9);
    }

    #[test]
    fn drive_modes_set_theta() {
        let p = Pose2::new(1.0, 0.5, 0.3);
        assert_eq!(DriveMode::FixedTheta(0.0).theta(p), 0.0);
        assert_eq!(DriveMode::Tangent.theta(p), 0.3);
        assert!((DriveMode::EyeCatcher(1.0, -0.5).theta(p) + FRAC_PI_2).abs() < 1e-12);
    }

    #[test]
    fn every_drive_mode_holds_along_a_sampled_path() {
        let pieces = vec![
            Piece::Line { length: 0.5 },
            Piece::Arc { radius: 0.6, angle: FRAC_PI_2 },
            Piece::Arc { radius: 0.5, angle: -std::f64::consts::PI },
            Piece::Line { length: 0.3 },
        ];
        let p = Path::new(Pose2::IDENTITY, pieces, 0.3, 0.3, 0.3).expect("valid");
        let dt = 0.02;
        for mode in [DriveMode::FixedTheta(0.4), DriveMode::Tangent, DriveMode::EyeCatcher(1.0, -0.5)] {
            let poses = p.sample(dt, mode);
            for w in poses.windows(2) {
                let (a, b) = (w[0], w[1]);
                let moved = (b.x - a.x).hypot(b.y - a.y);
                match mode {
                    DriveMode::FixedTheta(t) => assert!((a.theta - t).abs() < 1e-12),
                    DriveMode::Tangent if moved > 1e-6 => {
                        // The heading is the path direction: the chord between two samples
                        // differs from their mean heading by less than the turn over the chord
                        // (curvature at most 1 / 0.5 m).
                        let chord = (b.y - a.y).atan2(b.x - a.x);
                        let turn = moved / 0.5;
                        assert!(wrap_angle(chord - 0.5 * (a.theta + b.theta)).abs() <= turn, "{a:?} {b:?}");
                    }
                    DriveMode::EyeCatcher(ex, ey) => {
                        let to_eye = (ey - a.y).atan2(ex - a.x);
                        assert!(wrap_angle(to_eye - a.theta).abs() < 1e-12, "{a:?}");
                    }
                    _ => {}
                }
                // Consecutive planned poses give the command that reaches the next exactly.
                let reached = a.integrate(a.twist_to(b, dt), dt);
                assert!((reached.x - b.x).abs() < 1e-12 && (reached.y - b.y).abs() < 1e-12);
                assert!(wrap_angle(reached.theta - b.theta).abs() < 1e-12);
            }
            let end = poses[poses.len() - 1];
            let want = p.pose_at(p.length());
            assert!((end.x - want.x).hypot(end.y - want.y) < 1e-9, "{mode:?} ends at {end:?}");
        }
    }

    #[test]
    fn waypoints_are_blended() {
        let text =
            "speed = 0.3\naccel = 0.3\ndecel = 0.3\n[[segment]]\nwaypoints = [[1.0, 0.0], [1.0, 1.0]]\nblend = 0.2\n";
        let p = Path::from_toml_str(text, "p.toml").expect("valid");
        assert_eq!(p.pieces.len(), 3);
        let end = p.pose_at(p.length());
        assert!((end.x - 1.0).abs() < 1e-9 && (end.y - 1.0).abs() < 1e-9 && (end.theta - FRAC_PI_2).abs() < 1e-9);
    }

    #[test]
    fn bad_paths_are_named() {
        let e = |t: &str| Path::from_toml_str(t, "p.toml").expect_err("invalid").to_string();
        let head = "speed = 0.3\naccel = 0.3\ndecel = 0.3\n";
        assert!(e(&format!("{head}[[segment]]\nwaypoints = [[0.0, 1.0]]\n")).contains("not continuous"));
        assert!(
            e(&format!("{head}[[segment]]\nwaypoints = [[1.0, 0.0], [1.0, 1.0]]\n")).contains("give a blend radius")
        );
        assert!(
            e(&format!("{head}[[segment]]\nwaypoints = [[1.0, 0.0], [1.0, 0.1]]\nblend = 1.0\n")).contains("too large")
        );
        assert!(e(&format!("{head}[[segment]]\nline = -1.0\n")).contains("segment 1: line length must be positive"));
        assert!(e(&format!("{head}[[segment]]\nline = 1.0\narc = {{ radius = 1.0, angle = 1.0 }}\n"))
            .contains("exactly one"));
        assert!(e(&format!("{head}max_lateral_accel = 0.01\n[[segment]]\narc = {{ radius = 0.5, angle = 1.0 }}\n"))
            .contains("lateral"));
        assert!(
            e("speed = 0.0\naccel = 0.3\ndecel = 0.3\n[[segment]]\nline = 1.0\n").contains("speed must be a positive")
        );
        assert!(e(&format!("{head}[[segment]]\nlien = 1.0\n")).starts_with("p.toml:5:"));
    }
}
