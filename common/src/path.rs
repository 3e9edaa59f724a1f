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
//! transition = 0.2             # clothoid length (m) where the curvature jumps; 0: none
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
//!
//! **Curvature-continuous joints.** Where the curvature jumps (line → arc, arc → arc, and in
//! waypoint fillets) the instantaneous centre of rotation would jump, and every steered wheel
//! with it. A clothoid (curvature linear in arc length) of `transition` m replaces half of it
//! from each side of the joint ([`insert_transitions`]); the heading at the end of every segment
//! stays as written; an arc of radius R moves inwards by about L²/(24·R) (8 mm for L = 0.2 m,
//! R = 0.2 m), and everything after it with it.
//!
//! **Speed profile.** [`SpeedProfile`] limits the speed along the path by the travel speed,
//! the acceleration and deceleration limits and, when the path knows the formation's wheels
//! ([`SteeringLimit`]), by every wheel's steering rate and acceleration: β of each wheel depends
//! only on the arc length for a given drive mode, so β̇ = (dβ/ds)·v.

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
    /// Clothoid of `length` m whose curvature changes linearly from `from` to `to` (1/m,
    /// positive to the left).
    Clothoid {
        /// Length (m).
        length: f64,
        /// Curvature at its start (1/m).
        from: f64,
        /// Curvature at its end (1/m).
        to: f64,
    },
}

impl Piece {
    /// Arc length (m).
    pub fn length(&self) -> f64 {
        match *self {
            Piece::Line { length } => length,
            Piece::Arc { radius, angle } => radius * angle.abs(),
            Piece::Clothoid { length, .. } => length,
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
            Piece::Clothoid { length, from, to } => {
                // θ(u) = θ0 + κ0·u + (κ1 − κ0)·u²/(2L); the position by Simpson's rule.
                let rate = (to - from) / length;
                let heading = |u: f64| start.theta + from * u + 0.5 * rate * u * u;
                let n = (2.0 * (s / CLOTHOID_STEP).ceil()).clamp(8.0, 20_000.0) as usize;
                let h = s / n as f64;
                let (mut x, mut y) = (0.0, 0.0);
                for i in 0..=n {
                    let w = if i == 0 || i == n {
                        1.0
                    } else if i % 2 == 1 {
                        4.0
                    } else {
                        2.0
                    };
                    let (sn, cs) = heading(i as f64 * h).sin_cos();
                    x += w * cs;
                    y += w * sn;
                }
                Pose2::new(start.x + x * h / 3.0, start.y + y * h / 3.0, heading(s))
            }
        }
    }

    /// Curvature (1/m, positive to the left) at its start.
    pub fn start_curvature(&self) -> f64 {
        match *self {
            Piece::Line { .. } => 0.0,
            Piece::Arc { radius, angle } => angle.signum() / radius,
            Piece::Clothoid { from, .. } => from,
        }
    }

    /// Curvature (1/m, positive to the left) at its end.
    pub fn end_curvature(&self) -> f64 {
        match *self {
            Piece::Clothoid { to, .. } => to,
            other => other.start_curvature(),
        }
    }

    /// The piece without its first `head` and last `tail` metres (a line or an arc; both less
    /// than its length).
    fn trimmed(&self, head: f64, tail: f64) -> Piece {
        match *self {
            Piece::Line { length } => Piece::Line { length: length - head - tail },
            Piece::Arc { radius, angle } => {
                Piece::Arc { radius, angle: angle - angle.signum() * (head + tail) / radius }
            }
            other => other,
        }
    }
}

/// Simpson step (m) along a clothoid when computing its poses.
const CLOTHOID_STEP: f64 = 0.002;

/// Default clothoid length (m) at curvature jumps of a path read from TOML.
pub const DEFAULT_TRANSITION: f64 = 0.2;

/// Curvature jumps smaller than this (1/m) are not smoothed.
const CURVATURE_JUMP: f64 = 1e-9;

/// `pieces` with a clothoid of up to `length` m at every joint where the curvature jumps. Half of
/// it replaces the end of the piece before, half the start of the piece after (at most 45 % of
/// either, so short pieces get shorter transitions); lines and arcs only — clothoids already in
/// the list are kept as they are. The heading at the end of every piece is unchanged.
pub fn insert_transitions(pieces: &[Piece], length: f64) -> Vec<Piece> {
    if length.is_nan() || length <= 0.0 || pieces.len() < 2 {
        return pieces.to_vec();
    }
    let smoothable = |p: &Piece| !matches!(p, Piece::Clothoid { .. });
    // Length of the transition at each joint (between piece i and i + 1).
    let joints: Vec<f64> = pieces
        .windows(2)
        .map(|w| {
            let jump = (w[1].start_curvature() - w[0].end_curvature()).abs();
            if jump <= CURVATURE_JUMP || !smoothable(&w[0]) || !smoothable(&w[1]) {
                0.0
            } else {
                length.min(0.9 * w[0].length()).min(0.9 * w[1].length())
            }
        })
        .collect();
    let mut out = Vec::with_capacity(2 * pieces.len());
    for (i, p) in pieces.iter().enumerate() {
        let head = if i > 0 { 0.5 * joints[i - 1] } else { 0.0 };
        let tail = joints.get(i).map_or(0.0, |j| 0.5 * j);
        out.push(p.trimmed(head, tail));
        if let Some(&j) = joints.get(i) {
            if j > 0.0 {
                out.push(Piece::Clothoid { length: j, from: p.end_curvature(), to: pieces[i + 1].start_curvature() });
            }
        }
    }
    out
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

impl std::fmt::Display for DriveMode {
    /// The mode for people: "fixed θ = 0.000 rad", "eye-catcher p_eye = (1, -0.5)", "tangent".
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            DriveMode::FixedTheta(t) => write!(f, "fixed θ = {t:.3} rad"),
            DriveMode::EyeCatcher(x, y) => write!(f, "eye-catcher p_eye = ({x}, {y})"),
            DriveMode::Tangent => write!(f, "tangent"),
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
    /// The wheels whose steering limits the speed (none: only speed, accel and decel do).
    pub steering: Vec<SteeringLimit>,
    /// Arc length (m) and pose at the start of every piece, in order.
    starts: Vec<(f64, Pose2)>,
    /// How many pieces as written (not transitions) end at or before each piece: names pieces.
    written: Vec<usize>,
    /// Total length (m).
    total: f64,
}

/// A steered wheel of the formation, for the speed profile: where its steering axis sits and how
/// fast it may steer.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct SteeringLimit {
    /// Position of the steering axis in Σ_R,m (m).
    pub x: f64,
    /// Position of the steering axis in Σ_R,m (m).
    pub y: f64,
    /// Steering rate limit (rad/s).
    pub rate: f64,
    /// Steering acceleration limit (rad/s²).
    pub accel: f64,
    /// The fastest its contact point may roll (m/s: wheel-speed limit × radius); 0: no limit.
    #[serde(default)]
    pub speed: f64,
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
    /// Instead of `start`, in a phase after the first: the path begins where its robot stands,
    /// at this heading (rad, Σ_I).
    heading: Option<f64>,
    speed: f64,
    accel: f64,
    decel: f64,
    max_lateral_accel: Option<f64>,
    transition: Option<f64>,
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
        if pieces.len() > MAX_PIECES {
            return Err(format!("the path has {} pieces: at most {MAX_PIECES}", pieces.len()));
        }
        let mut starts = Vec::with_capacity(pieces.len());
        let mut written = Vec::with_capacity(pieces.len());
        let (mut s, mut pose, mut count) = (0.0, start, 0);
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
                Piece::Clothoid { length, from, to }
                    if !(length.is_finite() && length > 0.0 && from.is_finite() && to.is_finite()) =>
                {
                    return Err(format!("segment {}: clothoid needs a positive length and finite curvatures", i + 1))
                }
                _ => {}
            }
            starts.push((s, pose));
            if !matches!(p, Piece::Clothoid { .. }) {
                count += 1;
            }
            written.push(count);
            pose = p.pose_at(pose, p.length());
            s += p.length();
        }
        if !(s.is_finite() && s <= MAX_LENGTH) {
            return Err(format!("the path is {s:.0} m long: at most {MAX_LENGTH} m"));
        }
        Ok(Path { start, pieces, speed, accel, decel, steering: Vec::new(), starts, written, total: s })
    }

    /// The path whose speed also respects the steering of `wheels` (see [`SpeedProfile`]).
    /// Limits that are not positive and finite are refused, naming the wheel.
    pub fn with_steering(mut self, wheels: &[SteeringLimit]) -> Result<Path, String> {
        for (i, w) in wheels.iter().enumerate() {
            if ![w.x, w.y].iter().all(|v| v.is_finite()) {
                return Err(format!("steering limit {}: position must be finite", i + 1));
            }
            if !(w.speed.is_finite() && w.speed >= 0.0) {
                return Err(format!("steering limit {}: speed must be 0 or positive (got {})", i + 1, w.speed));
            }
            for (name, v) in [("rate", w.rate), ("accel", w.accel)] {
                if !(v.is_finite() && v > 0.0) {
                    return Err(format!("steering limit {}: {name} must be positive (got {v})", i + 1));
                }
            }
        }
        self.steering = wheels.to_vec();
        Ok(self)
    }

    /// Parses and checks a path from TOML; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Path, DefinitionError> {
        let src = Source { origin, text };
        let raw: RawPath = toml::from_str(text).map_err(|e| src.toml_error(&e))?;
        let start = match (raw.start, raw.heading) {
            (Some(_), Some(_)) => return Err(src.error(None, "give start or heading, not both")),
            (Some([x, y, t]), None) => Pose2::new(x, y, t),
            // Where the robot will stand is not known here: the pieces are relative to it.
            (None, Some(h)) if raw.segment.iter().any(|s| s.get_ref().waypoints.is_some()) => {
                return Err(src.error(None, format!("heading = {h}: waypoints are absolute and need the path's start")))
            }
            (None, Some(h)) => Pose2::new(0.0, 0.0, h),
            (None, None) => Pose2::IDENTITY,
        };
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
        let transition = raw.transition.unwrap_or(DEFAULT_TRANSITION);
        if !(transition.is_finite() && transition >= 0.0) {
            return Err(src.error(None, format!("transition must be a non-negative length (got {transition})")));
        }
        let pieces = insert_transitions(&pieces, transition);
        Path::new(start, pieces, raw.speed, raw.accel, raw.decel).map_err(|m| src.error(None, m))
    }

    /// The `heading` a path file gives instead of `start` (a path that begins where its robot
    /// stands), if it does; `origin` names it in errors.
    pub fn heading_of_toml(text: &str, origin: &str) -> Result<Option<f64>, DefinitionError> {
        let src = Source { origin, text };
        let raw: RawPath = toml::from_str(text).map_err(|e| src.toml_error(&e))?;
        Ok(raw.heading)
    }

    /// Total length (m).
    pub fn length(&self) -> f64 {
        self.total
    }

    /// The piece that arc length `s` lies on (binary search: the plan check is linear in the
    /// path's size).
    fn piece_of(&self, s: f64) -> usize {
        self.starts.partition_point(|(s0, _)| *s0 <= s).saturating_sub(1)
    }

    /// Pose at arc length `s` (clamped to the path), heading = tangent.
    pub fn pose_at(&self, s: f64) -> Pose2 {
        let s = s.clamp(0.0, self.length());
        let i = self.piece_of(s);
        let (s0, p0) = self.starts[i];
        self.pieces[i].pose_at(p0, s - s0)
    }

    /// The speed profile of a drive along this path with θ from `mode`.
    pub fn profile(&self, mode: DriveMode) -> SpeedProfile {
        SpeedProfile::new(self, mode)
    }

    /// Duration (s) of a drive along this path with θ from `mode`.
    pub fn duration(&self, mode: DriveMode) -> f64 {
        self.profile(mode).duration()
    }

    /// Planned poses of p0,m in Σ_I, one per cycle of `dt` s, from the start to standstill at
    /// the end, with θ from `mode`.
    pub fn sample(&self, dt: f64, mode: DriveMode) -> Vec<Pose2> {
        let profile = self.profile(mode);
        (0..=profile.cycles(dt)).map(|k| self.planned_pose(&profile, mode, k as f64 * dt)).collect()
    }

    /// The planned pose of p0,m (Σ_I) `t` s into a drive along `profile` (this path's for
    /// `mode`), θ from `mode`.
    pub fn planned_pose(&self, profile: &SpeedProfile, mode: DriveMode, t: f64) -> Pose2 {
        let p = self.pose_at(profile.s_at(t));
        Pose2::new(p.x, p.y, mode.theta(p))
    }

    /// Which segment the arc length `s` lies on, for people: "segment 2 (arc)", counting the
    /// pieces as written (a clothoid is "the transition from segment 1 (line) into segment 2
    /// (arc)").
    pub fn segment_at(&self, s: f64) -> String {
        let i = self.piece_of(s);
        let name = |i: usize| match self.pieces.get(i) {
            Some(Piece::Line { .. }) => format!("segment {} (line)", self.written[i]),
            Some(Piece::Arc { .. }) => format!("segment {} (arc)", self.written[i]),
            _ => "the end".to_string(),
        };
        match self.pieces[i] {
            Piece::Clothoid { .. } if i > 0 => format!("the transition from {} into {}", name(i - 1), name(i + 1)),
            _ => name(i),
        }
    }

    /// Where the path (θ from `mode`) first leaves what the formation can do: on the first piece
    /// with a motion `distance` finds too far from B (> 0), the point where it is farthest:
    /// arc length (m), time (s) and the twist per metre there (at p0,m in Σ_R,m). The motion is
    /// checked at every point of the speed profile's grid, from the path's geometry (not from
    /// chords between samples, whose numerical error would refuse every clothoid).
    /// Only the path from arc length `from` (m) on is checked.
    pub fn first_infeasible(
        &self,
        mode: DriveMode,
        from: f64,
        distance: impl Fn(Twist) -> f64,
    ) -> Option<(f64, f64, Twist)> {
        ProfiledPath::new(self.clone(), mode).first_infeasible(from, distance)
    }

    /// The twist per metre of path at arc length `s` with θ from `mode` (at p0,m in Σ_R,m):
    /// ξ = (cos(ψ − θ), sin(ψ − θ), dθ/ds) with ψ the path's tangent; `h` m is the step of the
    /// difference for dθ/ds.
    pub fn unit_twist(&self, s: f64, mode: DriveMode, h: f64) -> Twist {
        let p = self.pose_at(s);
        let theta = mode.theta(p);
        let (a, b) = ((s - h).max(0.0), (s + h).min(self.length()));
        let dtheta =
            if b > a { wrap_angle(mode.theta(self.pose_at(b)) - mode.theta(self.pose_at(a))) / (b - a) } else { 0.0 };
        let (sn, cs) = (p.theta - theta).sin_cos();
        Twist::new(cs, sn, dtheta)
    }
}

/// The most pieces a path may have (after transitions are inserted): a blended waypoint gives
/// up to four (line, clothoid, arc, clothoid). The check's time grows linearly with the
/// profile's grid and the steered wheels (`common/tests/plan_size.rs`, README "Limits").
pub const MAX_PIECES: usize = 30_000;
/// The longest path (m): the profile grid's 200 000 cells then stay 1 cm or finer.
pub const MAX_LENGTH: f64 = 2_000.0;

/// A path with its speed profile for one drive mode, built once: the plan check, the tracker
/// and the fault monitor all walk the same one.
#[derive(Debug, Clone, PartialEq)]
pub struct ProfiledPath {
    /// The path.
    pub path: Path,
    /// Its speed profile for `mode`.
    pub profile: SpeedProfile,
    /// How θ follows it.
    pub mode: DriveMode,
    /// The twist per metre at every grid point of the profile ([`Path::unit_twist`]).
    unit_twists: Vec<Twist>,
}

impl ProfiledPath {
    /// `path` with its profile for `mode`, and the twist per metre at every grid point.
    pub fn new(path: Path, mode: DriveMode) -> Self {
        let profile = path.profile(mode);
        let unit_twists = (0..profile.speed.len())
            .map(|i| path.unit_twist(i as f64 * profile.step, mode, 0.5 * profile.step))
            .collect();
        ProfiledPath { path, profile, mode, unit_twists }
    }

    /// [`Path::first_infeasible`] on this path and profile: only a walk over the grid's stored
    /// twists (a fault decision during the drive makes it on the actor).
    pub fn first_infeasible(&self, from: f64, distance: impl Fn(Twist) -> f64) -> Option<(f64, f64, Twist)> {
        let profile = &self.profile;
        let n = profile.time.len() - 1;
        let mut worst: Option<(usize, f64, f64, f64, Twist)> = None;
        let first = ((from / profile.step).floor().max(0.0) as usize).min(n);
        for (i, &xi) in self.unit_twists.iter().enumerate().skip(first) {
            let s = i as f64 * profile.step;
            let piece = self.path.piece_of(s);
            if worst.is_some_and(|w| w.0 != piece) {
                break;
            }
            let d = distance(xi);
            if d > 0.0 && worst.is_none_or(|w| d > w.1) {
                worst = Some((piece, d, s, profile.time[i], xi));
            }
        }
        worst.map(|(_, _, s, t, xi)| (s, t, xi))
    }

    /// Where the drive along the path (at the speed of its profile) first asks for more than
    /// `limits` allow: arc length (m), time (s), speed (m/s) and the worst excess there. Every
    /// point of the profile's grid is checked, in time linear in the grid.
    pub fn first_over_limits(
        &self,
        limits: &crate::limits::FormationLimits,
    ) -> Option<(f64, f64, f64, crate::limits::LimitExceeded)> {
        let profile = &self.profile;
        for (i, ((&v, &t), unit)) in profile.speed.iter().zip(&profile.time).zip(&self.unit_twists).enumerate() {
            if let Err(e) = limits.check(Twist::new(unit.vx * v, unit.vy * v, unit.omega * v)) {
                return Some((i as f64 * profile.step, t, v, e));
            }
        }
        None
    }
}

/// Arc-length step (m) of the speed profile's grid, and the most grid cells it has.
const PROFILE_STEP: f64 = 0.005;
const PROFILE_CELLS: usize = 200_000;

/// Share of a wheel's steering rate and acceleration the plan may use (the rest is left to the
/// tracking feedback).
const STEERING_MARGIN: f64 = 0.8;

/// A wheel whose contact point moves slower than this per metre of path (it sits near the
/// instantaneous centre) does not limit the speed: the IK holds its angle there.
const STEERING_MIN_LEVER: f64 = 0.05;

/// The speed along a path: on a grid of arc lengths, the fastest speed that respects the travel
/// speed, the acceleration and deceleration limits and every [`SteeringLimit`], starting and
/// ending at rest; within a grid cell the acceleration is constant.
#[derive(Debug, Clone, PartialEq)]
pub struct SpeedProfile {
    step: f64,
    /// Speed (m/s) at each grid point.
    speed: Vec<f64>,
    /// Time (s) at each grid point.
    time: Vec<f64>,
}

impl SpeedProfile {
    /// The profile of `path` with θ from `mode`.
    pub fn new(path: &Path, mode: DriveMode) -> SpeedProfile {
        let length = path.length();
        let cells = ((length / PROFILE_STEP).ceil() as usize).clamp(1, PROFILE_CELLS);
        let step = length / cells as f64;
        let mut cap = vec![path.speed; cells + 1];
        if !path.steering.is_empty() {
            // The direction of every wheel's contact velocity along the grid; β follows it.
            let directions: Vec<Vec<Option<f64>>> = (0..=cells)
                .map(|i| {
                    let xi = path.unit_twist(i as f64 * step, mode, 0.5 * step);
                    path.steering
                        .iter()
                        .map(|w| {
                            let (vx, vy) = xi.point_velocity(w.x, w.y);
                            (vx.hypot(vy) > STEERING_MIN_LEVER).then(|| vy.atan2(vx))
                        })
                        .collect()
                })
                .collect();
            // dβ/ds over each cell, modulo π (a wheel may drive flipped).
            let slope = |i: usize, w: usize| -> Option<f64> {
                let (a, b) = (directions[i][w]?, directions[i + 1][w]?);
                Some(0.5 * wrap_angle(2.0 * (b - a)) / step)
            };
            for (w, limit) in path.steering.iter().enumerate() {
                for i in 0..cells {
                    let Some(d1) = slope(i, w) else { continue };
                    let mut v = STEERING_MARGIN * limit.rate / d1.abs().max(1e-12);
                    // β̈ = (d²β/ds²)·v² at constant speed: from the change of slope between cells.
                    if i + 1 < cells {
                        if let Some(d2) = slope(i + 1, w) {
                            let curvature = ((d2 - d1) / step).abs().max(1e-12);
                            v = v.min((STEERING_MARGIN * limit.accel / curvature).sqrt());
                        }
                    }
                    cap[i] = cap[i].min(v);
                    cap[i + 1] = cap[i + 1].min(v);
                }
                // The wheel's rolling speed: its contact point moves |dp/ds|·v.
                if limit.speed > 0.0 {
                    for (i, c) in cap.iter_mut().enumerate() {
                        let xi = path.unit_twist(i as f64 * step, mode, 0.5 * step);
                        let (vx, vy) = xi.point_velocity(limit.x, limit.y);
                        *c = c.min(limit.speed / vx.hypot(vy).max(1e-12));
                    }
                }
            }
        }
        let mut speed = cap;
        rest_to_rest(&mut speed, step, path.accel, path.decel);
        let mut time = Vec::with_capacity(cells + 1);
        let mut t = 0.0;
        time.push(t);
        for i in 0..cells {
            let mean = 0.5 * (speed[i] + speed[i + 1]);
            t += if mean > 0.0 { step / mean } else { 0.0 };
            time.push(t);
        }
        SpeedProfile { step, speed, time }
    }

    /// Duration (s) from rest to rest.
    pub fn duration(&self) -> f64 {
        self.time[self.time.len() - 1]
    }

    /// Cycles of `dt` s the drive takes (its planned poses are one more: start and standstill).
    pub fn cycles(&self, dt: f64) -> usize {
        (self.duration() / dt).ceil() as usize
    }

    /// The speed (m/s) at arc length `s`.
    pub fn speed_at(&self, s: f64) -> f64 {
        let x = (s / self.step).clamp(0.0, (self.speed.len() - 1) as f64);
        let i = (x.floor() as usize).min(self.speed.len() - 2);
        let (a, b) = (self.speed[i], self.speed[i + 1]);
        // Constant acceleration in the cell: v² is linear in s.
        (a * a + (b * b - a * a) * (x - i as f64)).max(0.0).sqrt()
    }

    /// Arc length (m) reached at time `t` (s).
    pub fn s_at(&self, t: f64) -> f64 {
        let t = t.clamp(0.0, self.duration());
        let i = self.time.partition_point(|&ti| ti <= t).clamp(1, self.time.len() - 1) - 1;
        let (v0, v1) = (self.speed[i], self.speed[i + 1]);
        let cell = self.time[i + 1] - self.time[i];
        let tau = t - self.time[i];
        let s = if cell > 0.0 {
            let a = (v1 - v0) / cell;
            (v0 * tau + 0.5 * a * tau * tau).clamp(0.0, self.step)
        } else {
            0.0
        };
        i as f64 * self.step + s
    }
}

/// Limits `speed` (m/s at grid points `step` m apart) to a drive from rest to rest: 0 at both
/// ends, and the forward (acceleration, `accel` m/s²) and backward (deceleration, `decel` m/s²)
/// passes, so that no cell asks for more.
pub fn rest_to_rest(speed: &mut [f64], step: f64, accel: f64, decel: f64) {
    let Some(last) = speed.len().checked_sub(1) else { return };
    speed[0] = 0.0;
    speed[last] = 0.0;
    for i in 0..last {
        speed[i + 1] = speed[i + 1].min((speed[i] * speed[i] + 2.0 * accel * step).sqrt());
    }
    for i in (0..last).rev() {
        speed[i] = speed[i].min((speed[i + 1] * speed[i + 1] + 2.0 * decel * step).sqrt());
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
        assert!((short.duration(DriveMode::FixedTheta(0.0)) - 2.0 * (0.1f64 / 0.5).sqrt()).abs() < 1e-9);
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
        let p = Path::from_toml_str(&format!("transition = 0.0\n{text}"), "p.toml").expect("valid");
        assert_eq!(p.pieces.len(), 3);
        let end = p.pose_at(p.length());
        assert!((end.x - 1.0).abs() < 1e-9 && (end.y - 1.0).abs() < 1e-9 && (end.theta - FRAC_PI_2).abs() < 1e-9);
        // With the default transitions: line, clothoid, arc, clothoid, line; same end heading,
        // the arc moved inwards by about L²/(24·R) = 8 mm.
        let p = Path::from_toml_str(text, "p.toml").expect("valid");
        assert_eq!(p.pieces.len(), 5);
        let end = p.pose_at(p.length());
        assert!((end.theta - FRAC_PI_2).abs() < 1e-9 && (end.x - 1.0).hypot(end.y - 1.0) < 0.015, "{end:?}");
    }

    #[test]
    fn transitions_make_the_curvature_continuous_and_keep_the_headings() {
        let pieces = vec![
            Piece::Line { length: 0.5 },
            Piece::Arc { radius: 0.6, angle: FRAC_PI_2 },
            Piece::Arc { radius: 0.5, angle: -1.0 },
            Piece::Line { length: 0.05 },
        ];
        let smooth = insert_transitions(&pieces, 0.2);
        assert_eq!(smooth.len(), 7, "{smooth:?}");
        for w in smooth.windows(2) {
            assert!((w[0].end_curvature() - w[1].start_curvature()).abs() < 1e-12, "{w:?}");
        }
        // The last joint is short: at most 90 % of the short line.
        assert!(matches!(smooth[5], Piece::Clothoid { length, .. } if (length - 0.045).abs() < 1e-12));
        let (a, b) = (
            Path::new(Pose2::IDENTITY, pieces, 0.3, 0.3, 0.3).expect("valid"),
            Path::new(Pose2::IDENTITY, smooth, 0.3, 0.3, 0.3).expect("valid"),
        );
        let (ea, eb) = (a.pose_at(a.length()), b.pose_at(b.length()));
        assert!(wrap_angle(ea.theta - eb.theta).abs() < 1e-12);
        assert!((ea.x - eb.x).hypot(ea.y - eb.y) < 0.01, "{ea:?} {eb:?}");
        // A clothoid's pose: its heading is exact, its position matches a fine integration.
        let c = Piece::Clothoid { length: 0.3, from: 0.0, to: 2.0 };
        let end = c.pose_at(Pose2::IDENTITY, 0.3);
        assert!((end.theta - 0.3).abs() < 1e-12);
        let mut p = Pose2::IDENTITY;
        let n = 30_000;
        for i in 0..n {
            let u = (i as f64 + 0.5) * 0.3 / n as f64;
            p = p.integrate(Twist::new(1.0, 0.0, 2.0 * u / 0.3), 0.3 / n as f64);
        }
        assert!((p.x - end.x).hypot(p.y - end.y) < 1e-8, "{p:?} {end:?}");
    }

    #[test]
    fn the_speed_profile_keeps_every_wheel_within_its_steering_limits() {
        // A car-like formation in tangent mode: the front wheels 0.52 m ahead of p0,m steer
        // through 40° into each arc.
        let text = "speed = 0.5\naccel = 0.5\ndecel = 0.5\ntransition = 0.1\n[[segment]]\nline = 0.5\n\
                    [[segment]]\narc = { radius = 0.5, angle = 1.5 }\n[[segment]]\nline = 0.5\n";
        let limits = [SteeringLimit { x: 0.52, y: 0.26, rate: 1.0, accel: 10.0, speed: 0.0 }];
        let free = Path::from_toml_str(text, "p.toml").expect("valid");
        let limited = free.clone().with_steering(&limits).expect("valid limits");
        let dt = 0.01;
        let steering_rate = |path: &Path| -> f64 {
            let poses = path.sample(dt, DriveMode::Tangent);
            let mut worst: f64 = 0.0;
            let mut previous: Option<f64> = None;
            for w in poses.windows(2) {
                let xi = w[0].twist_to(w[1], dt);
                let (vx, vy) = xi.point_velocity(0.52, 0.26);
                if vx.hypot(vy) < 1e-3 {
                    previous = None;
                    continue;
                }
                let a = vy.atan2(vx);
                if let Some(b) = previous {
                    worst = worst.max(wrap_angle(a - b).abs() / dt);
                }
                previous = Some(a);
            }
            worst
        };
        let (fast, slow) = (steering_rate(&free), steering_rate(&limited));
        assert!(fast > 1.0, "without limits the wheel steers at {fast} rad/s");
        assert!(slow <= 1.0, "with them at {slow} rad/s");
        assert!(limited.duration(DriveMode::Tangent) > free.duration(DriveMode::Tangent));
        assert!(free.clone().with_steering(&[SteeringLimit { rate: 0.0, ..limits[0] }]).is_err());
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
        assert!(e(&format!("transition = -1.0\n{head}[[segment]]\nline = 1.0\n")).contains("transition"));
    }

    #[test]
    fn paths_beyond_the_size_limits_are_refused_naming_them() {
        let line = |length| Piece::Line { length };
        assert!(Path::new(Pose2::IDENTITY, vec![line(MAX_LENGTH)], 0.3, 0.3, 0.3).is_ok());
        let e = Path::new(Pose2::IDENTITY, vec![line(MAX_LENGTH), line(1.0)], 0.3, 0.3, 0.3).err();
        assert!(e.is_some_and(|e| e.contains("2001 m long: at most 2000 m")));
        assert!(Path::new(Pose2::IDENTITY, vec![line(0.01); MAX_PIECES], 0.3, 0.3, 0.3).is_ok());
        let e = Path::new(Pose2::IDENTITY, vec![line(0.01); MAX_PIECES + 1], 0.3, 0.3, 0.3).err();
        assert!(e.is_some_and(|e| e.contains(&format!("{} pieces: at most {MAX_PIECES}", MAX_PIECES + 1))));
    }
}
