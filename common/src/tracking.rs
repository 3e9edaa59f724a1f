//! Path tracking (SPEC §7): turning the planned poses of p0,m into one formation command ξ_m per
//! cycle.
//!
//! - [`TrackingMethod::Predecessor`]: the old system's law, ξ_R = R(θ)·ξ̇_I with θ from the
//!   latest odometry, open loop. The odometry lags the commands by the drives' delay, so every
//!   curve bends.
//! - [`TrackingMethod::Planned`]: mprd's law. The feed-forward is the exact SE(2) twist between
//!   consecutive planned poses (θ from the plan, so no drift and no lag in the heading); on top,
//!   a feedback on the odometry error with the delay modelled: the latest measured pose is
//!   predicted forward through the commands already sent but not yet visible in it, and the
//!   predicted deviation from the plan is removed over a time horizon. How the deviation is
//!   removed depends on what the formation can do ([`FeedbackLaw::for_space`], from B_m):
//!   - dim B_m = 3: every component at once (holonomic);
//!   - dim B_m = 2 with one translation direction and rotation (car-like, or a unicycle, about a
//!     point on the line of its instantaneous centres): Kanayama's nonholonomic law (Kanayama et
//!     al. 1990) at that point, which removes lateral error through the heading;
//!   - anything else: the holonomic feedback projected onto B_m, with the plan re-timed along the
//!     path (the reference is the planned pose nearest to where the formation will be).
//!
//!   Every command of the planned law lies in B_m by construction.
//!
//! The tracker is pure: its result depends only on the plan, the commands it returned before,
//! and the odometry it is given.

#[cfg(doc)]
use crate::path::Path;
use crate::path::ProfiledPath;
use crate::subspace::Subspace;
use crate::twist::{wrap_angle, Pose2, Twist};
use nalgebra::{Matrix3, Vector3};

/// Which law turns the plan into commands.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub enum TrackingMethod {
    /// θ from odometry, open loop (the predecessor's method).
    Predecessor,
    /// θ from the plan, plus feedback on the delay-compensated odometry error, removed over
    /// `horizon` s (0: no feedback).
    Planned {
        /// Time (s) over which a deviation is removed.
        horizon: f64,
    },
}

/// How the planned law removes a deviation, chosen from B_m's structure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FeedbackLaw {
    /// dim B_m = 3: the deviation of every component is removed at once.
    Holonomic,
    /// dim B_m = 2, one translation direction plus rotation: Kanayama's law for a unicycle whose
    /// reference point is `point` (m, in Σ_R,m; on the line of the formation's instantaneous
    /// centres, nearest p0,m) and whose forward direction is `heading` (rad, in Σ_R,m).
    Nonholonomic {
        /// The virtual axle point in Σ_R,m (m).
        point: (f64, f64),
        /// Direction of the translation B_m allows, in Σ_R,m (rad).
        heading: f64,
    },
    /// Any other B_m: the holonomic feedback projected onto B_m (`projector`, in the metric
    /// diag(1, 1, L²)), the reference re-timed to the planned pose nearest the formation.
    Projected {
        /// The weighted projector onto B_m.
        projector: Matrix3<f64>,
        /// Characteristic length L (m) of the metric that compares poses when re-timing.
        characteristic_length: f64,
    },
}

impl FeedbackLaw {
    /// The law for a formation whose admissible and controllable motions are `b` (at p0,m in
    /// Σ_R,m); `characteristic_length` (m) weighs rotation against translation where it projects.
    pub fn for_space(b: &Subspace, characteristic_length: f64) -> FeedbackLaw {
        const SMALL: f64 = 1e-9;
        let basis = b.basis();
        match basis.len() {
            3 => FeedbackLaw::Holonomic,
            2 if basis[0].z.abs().max(basis[1].z.abs()) > SMALL => {
                // The translation in B: the combination with no rotation component.
                let (b0, b1) = (basis[0], basis[1]);
                let t = b0 * b1.z - b1 * b0.z;
                let t = t / t.norm();
                // A rotation in B without a component along t: (c_y, −c_x, 1) rotates about c.
                let b = if b0.z.abs() >= b1.z.abs() { b0 } else { b1 };
                let r = (b - t * b.dot(&t)) / b.z;
                FeedbackLaw::Nonholonomic { point: (-r.y, r.x), heading: t.y.atan2(t.x) }
            }
            _ => {
                let l2 = characteristic_length * characteristic_length;
                let w = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, l2));
                let mut m = Matrix3::zeros();
                for (i, v) in basis.iter().enumerate() {
                    m.set_column(i, v);
                }
                let mut gram = m.transpose() * w * m;
                for i in basis.len()..3 {
                    gram[(i, i)] = 1.0;
                }
                let projector = gram.try_inverse().map_or(Matrix3::zeros(), |inv| m * inv * m.transpose() * w);
                FeedbackLaw::Projected { projector, characteristic_length }
            }
        }
    }

    /// A short name for reports: `holonomic`, `nonholonomic` or `projected`.
    pub fn name(&self) -> &'static str {
        match self {
            FeedbackLaw::Holonomic => "holonomic",
            FeedbackLaw::Nonholonomic { .. } => "nonholonomic",
            FeedbackLaw::Projected { .. } => "projected",
        }
    }
}

/// Speed (m/s) below which the nonholonomic gains stop growing: they are scaled to the planned
/// speed so that a deviation decays over the horizon at any speed above it.
const NONHOLONOMIC_SPEED_FLOOR: f64 = 0.05;

/// Planned cycles searched on either side when the projected law re-times the reference.
const RETIME_WINDOW: usize = 25;

/// Commands the tracker remembers for its prediction: odometry older than this many cycles is
/// not used for feedback (the master's watchdog stops a drive long before).
const SENT_RING: usize = 1024;

/// The planned poses of p0,m in Σ_I, one per cycle: a list, or a path sampled as the drive goes
/// (its memory then does not grow with the drive's length: the profile's grid is bounded).
#[derive(Debug, Clone)]
pub enum PlannedPoses {
    /// Poses given one by one.
    Poses(Vec<Pose2>),
    /// A path along its profile, sampled every `dt` s.
    Sampled {
        /// The path, its profile and drive mode.
        plan: Box<ProfiledPath>,
        /// Cycle time (s).
        dt: f64,
    },
}

impl PlannedPoses {
    /// `plan` sampled every `dt` s (the poses of [`Path::sample`], computed when asked for).
    pub fn of_path(plan: ProfiledPath, dt: f64) -> Self {
        PlannedPoses::Sampled { plan: Box::new(plan), dt }
    }

    /// Number of poses.
    pub fn len(&self) -> usize {
        match self {
            PlannedPoses::Poses(p) => p.len(),
            PlannedPoses::Sampled { plan, dt } => plan.profile.cycles(*dt) + 1,
        }
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Pose `k` (the last one past the end).
    pub fn get(&self, k: usize) -> Pose2 {
        let k = k.min(self.len().saturating_sub(1));
        match self {
            PlannedPoses::Poses(p) => p.get(k).copied().unwrap_or(Pose2::IDENTITY),
            PlannedPoses::Sampled { plan, dt } => plan.path.planned_pose(&plan.profile, plan.mode, k as f64 * dt),
        }
    }
}

impl From<Vec<Pose2>> for PlannedPoses {
    fn from(p: Vec<Pose2>) -> Self {
        PlannedPoses::Poses(p)
    }
}

/// The tracker of one drive.
#[derive(Debug, Clone)]
pub struct Tracker {
    plan: PlannedPoses,
    dt: f64,
    lag: usize,
    method: TrackingMethod,
    law: FeedbackLaw,
    /// The commands sent, by cycle, for the last [`SENT_RING`] cycles.
    sent: Box<[(usize, Twist)]>,
}

impl Tracker {
    /// A tracker for planned poses `plan` (one per cycle of `dt` s, in Σ_I) whose commands take
    /// effect `lag` cycles after the cycle they are issued for (drive and measurement delay).
    /// Its feedback is holonomic until [`Tracker::set_space`] says otherwise.
    pub fn new(plan: impl Into<PlannedPoses>, dt: f64, lag: usize, method: TrackingMethod) -> Self {
        let sent = vec![(usize::MAX, Twist::ZERO); SENT_RING].into_boxed_slice();
        Tracker { plan: plan.into(), dt, lag, method, law: FeedbackLaw::Holonomic, sent }
    }

    fn pose(&self, k: usize) -> Pose2 {
        self.plan.get(k)
    }

    /// Chooses the feedback law for a formation with motions `b` (B_m at p0,m in Σ_R,m).
    pub fn set_space(&mut self, b: &Subspace, characteristic_length: f64) {
        self.law = FeedbackLaw::for_space(b, characteristic_length);
    }

    /// The feedback law in use.
    pub fn law(&self) -> FeedbackLaw {
        self.law
    }

    /// The feedback law of the planned method (`None` for the predecessor's, which has none).
    pub fn feedback(&self) -> Option<FeedbackLaw> {
        matches!(self.method, TrackingMethod::Planned { .. }).then_some(self.law)
    }

    /// Cycles of the drive (one command per planned step).
    pub fn cycles(&self) -> usize {
        self.plan.len().saturating_sub(1)
    }

    /// The planned pose of cycle `k`.
    pub fn planned(&self, k: usize) -> Pose2 {
        self.pose(k)
    }

    /// ξ_m (at p0,m in Σ_R,m) for cycle `k`, given the latest odometry: the measured pose after
    /// cycle `j` (if any). Past the end: zero.
    pub fn command(&mut self, k: usize, odometry: Option<(usize, Pose2)>) -> Twist {
        if k >= self.cycles() {
            return Twist::ZERO;
        }
        let xi = match self.method {
            TrackingMethod::Predecessor => {
                let (p, next) = (self.pose(k), self.pose(k + 1));
                // Global velocity of the plan, turned into the frame of the measured heading.
                let theta = odometry.map_or(p.theta, |(_, o)| o.theta);
                let global = Twist::new(
                    (next.x - p.x) / self.dt,
                    (next.y - p.y) / self.dt,
                    wrap_angle(next.theta - p.theta) / self.dt,
                );
                Pose2::new(0.0, 0.0, theta).to_local(global)
            }
            TrackingMethod::Planned { horizon } => {
                let predicted = match odometry {
                    Some((j, measured)) if horizon > 0.0 => self.predict(k, j, measured),
                    _ => None,
                };
                self.planned_command(k, predicted, horizon)
            }
        };
        self.sent[k % SENT_RING] = (k, xi);
        xi
    }

    /// The command sent for cycle `c`, if it is still remembered (zero if it was never sent).
    fn sent_for(&self, c: usize) -> Option<Twist> {
        match self.sent[c % SENT_RING] {
            (at, xi) if at == c => Some(xi),
            (usize::MAX, _) => Some(Twist::ZERO),
            _ => None,
        }
    }

    /// The measured pose after cycle `j` carried forward through the commands sent since it
    /// (those from j + 1 − lag on are not visible in it yet) to the start of cycle `k`.
    /// `None` when the odometry is older than the commands remembered.
    fn predict(&self, k: usize, j: usize, measured: Pose2) -> Option<Pose2> {
        let mut predicted = measured;
        let first = (j + 1).saturating_sub(self.lag);
        if k.saturating_sub(first) >= SENT_RING {
            return None;
        }
        for c in first..k {
            predicted = predicted.integrate(self.sent_for(c).unwrap_or(Twist::ZERO), self.dt);
        }
        Some(predicted)
    }

    /// The planned law's command for cycle `k` (< cycles), the formation predicted at
    /// `predicted` when it acts (no feedback without one).
    fn planned_command(&self, k: usize, predicted: Option<Pose2>, horizon: f64) -> Twist {
        match self.law {
            FeedbackLaw::Holonomic => {
                let feed_forward = self.pose(k).twist_to(self.pose(k + 1), self.dt);
                let Some(predicted) = predicted else { return feed_forward };
                let e = self.pose(k).relative(predicted);
                Twist::new(
                    feed_forward.vx - e.x / horizon,
                    feed_forward.vy - e.y / horizon,
                    feed_forward.omega - e.theta / horizon,
                )
            }
            FeedbackLaw::Nonholonomic { point: (cx, cy), heading } => {
                // The virtual unicycle at c, heading along the translation B_m allows.
                let axle = Pose2::new(cx, cy, heading);
                let reference = self.pose(k).compose(axle);
                let ff = reference.twist_to(self.pose(k + 1).compose(axle), self.dt);
                let (v_r, w_r) = (ff.vx, ff.omega);
                let (v, w) = match predicted {
                    None => (v_r, w_r),
                    Some(p) => {
                        // Kanayama's error: the reference seen from the vehicle.
                        let e = p.compose(axle).relative(reference);
                        let rate = 1.0 / horizon;
                        let v_gain = v_r.abs().max(NONHOLONOMIC_SPEED_FLOOR);
                        let k_y = rate * rate / (v_gain * v_gain);
                        let k_theta = 2.0 * rate / v_gain;
                        (v_r * e.theta.cos() + rate * e.x, w_r + v_r * k_y * e.y + v_r.abs() * k_theta * e.theta.sin())
                    }
                };
                // Back to p0,m: translation along the heading plus rotation about c.
                let (s, c) = heading.sin_cos();
                Twist::new(v * c + w * cy, v * s - w * cx, w)
            }
            FeedbackLaw::Projected { projector, characteristic_length } => {
                let i = predicted.map_or(k, |p| self.retimed(k, p, characteristic_length));
                let feed_forward = self.pose(i).twist_to(self.pose(i + 1), self.dt);
                let xi = match predicted {
                    None => feed_forward,
                    Some(p) => {
                        let e = self.pose(i).relative(p);
                        Twist::new(
                            feed_forward.vx - e.x / horizon,
                            feed_forward.vy - e.y / horizon,
                            feed_forward.omega - e.theta / horizon,
                        )
                    }
                };
                Twist::from_vector(projector * xi.to_vector())
            }
        }
    }

    /// The planned cycle near `k` whose pose is nearest `predicted` (position, and heading
    /// weighted by `length` m): the formation's progress along the path.
    fn retimed(&self, k: usize, predicted: Pose2, length: f64) -> usize {
        let last = self.cycles() - 1;
        let (lo, hi) = (k.saturating_sub(RETIME_WINDOW), (k + RETIME_WINDOW).min(last));
        let mut best = (k.min(last), f64::INFINITY);
        for i in lo..=hi {
            let e = self.pose(i).relative(predicted);
            let d = e.x * e.x + e.y * e.y + length * length * e.theta * e.theta;
            if d < best.1 {
                best = (i, d);
            }
        }
        best.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::path::{DriveMode, Path, Piece};

    /// A formation that executes each command `lag` cycles late, 4 % too fast and with a slight
    /// turn bias; returns the RMS and largest position error against the plan.
    fn drive(method: TrackingMethod, lag: usize) -> (f64, f64) {
        let path = Path::new(
            Pose2::IDENTITY,
            vec![
                Piece::Line { length: 0.5 },
                Piece::Arc { radius: 0.6, angle: 1.5 },
                Piece::Arc { radius: 0.6, angle: -1.5 },
                Piece::Line { length: 0.5 },
            ],
            0.3,
            0.3,
            0.3,
        )
        .expect("valid");
        let dt = 0.01;
        let plan = path.sample(dt, DriveMode::FixedTheta(0.0));
        let mut tracker = Tracker::new(plan.clone(), dt, lag, method);
        let mut pose = Pose2::IDENTITY;
        let mut queue = vec![Twist::ZERO; lag];
        let (mut sum, mut worst) = (0.0f64, 0.0f64);
        let n = tracker.cycles();
        for k in 0..n + lag {
            // The odometry of the pose after cycle k − 1 is known when cycle k is planned.
            let odometry = k.checked_sub(1).map(|j| (j, pose));
            let xi = tracker.command(k, odometry);
            queue.push(xi);
            let applied = queue.remove(0);
            pose = pose.integrate(Twist::new(applied.vx * 1.04, applied.vy * 1.04, applied.omega * 1.04 + 0.01), dt);
            let want = tracker.planned(k + 1 - lag.min(k + 1));
            let e = (pose.x - want.x).hypot(pose.y - want.y);
            sum += e * e;
            worst = worst.max(e);
        }
        ((sum / (n + lag) as f64).sqrt(), worst)
    }

    #[test]
    fn planned_heading_with_delay_compensated_feedback_beats_the_predecessor() {
        let (old_rms, old_max) = drive(TrackingMethod::Predecessor, 3);
        let (ff_rms, _) = drive(TrackingMethod::Planned { horizon: 0.0 }, 3);
        let (new_rms, new_max) = drive(TrackingMethod::Planned { horizon: 0.3 }, 3);
        assert!(new_rms < 0.5 * old_rms, "mprd {new_rms} vs predecessor {old_rms}");
        assert!(new_max < 0.5 * old_max, "mprd {new_max} vs predecessor {old_max}");
        assert!(new_rms < ff_rms, "feedback helps: {new_rms} vs {ff_rms}");
    }

    #[test]
    fn a_car_like_formation_removes_lateral_error_through_its_heading() {
        use crate::subspace::{Subspace, DEFAULT_TOLERANCE};
        use nalgebra::Vector3;
        let path = Path::new(
            Pose2::IDENTITY,
            vec![Piece::Line { length: 1.0 }, Piece::Arc { radius: 0.8, angle: 1.2 }, Piece::Line { length: 1.0 }],
            0.3,
            0.3,
            0.3,
        )
        .expect("valid");
        let dt = 0.02;
        let plan = path.sample(dt, DriveMode::Tangent);
        // B_m = span(ẋ, θ̇) at p0,m: no sideways motion at all.
        let b = Subspace::span(&[Vector3::x(), Vector3::z()], DEFAULT_TOLERANCE);
        let mut tracker = Tracker::new(plan.clone(), dt, 0, TrackingMethod::Planned { horizon: 0.4 });
        tracker.set_space(&b, 0.5);
        let FeedbackLaw::Nonholonomic { point, heading } = tracker.law() else { panic!("{:?}", tracker.law()) };
        assert!(point.0.hypot(point.1) < 1e-12 && heading.abs() < 1e-12, "{point:?} {heading}");
        // Start 3 cm to the left of the path.
        let mut pose = Pose2::new(0.0, 0.03, 0.0);
        let mut late = 0.0f64;
        for k in 0..tracker.cycles() {
            let xi = tracker.command(k, Some((k, pose)));
            assert!(xi.vy.abs() < 1e-12, "cycle {k}: {xi:?}");
            pose = pose.integrate(xi, dt);
            if k as f64 * dt > 4.0 {
                let lateral = tracker.planned(k + 1).relative(pose).y.abs();
                late = late.max(lateral);
            }
        }
        assert!(late < 1e-3, "lateral error after 4 s: {late}");
    }

    #[test]
    fn a_perfect_plant_follows_the_plan_exactly() {
        let path =
            Path::new(Pose2::IDENTITY, vec![Piece::Arc { radius: 0.5, angle: 2.0 }], 0.3, 0.3, 0.3).expect("valid");
        let plan = path.sample(0.01, DriveMode::EyeCatcher(1.0, -0.5));
        let mut tracker = Tracker::new(plan.clone(), 0.01, 0, TrackingMethod::Planned { horizon: 0.3 });
        let mut pose = plan[0];
        for k in 0..tracker.cycles() {
            let xi = tracker.command(k, Some((k, pose)));
            pose = pose.integrate(xi, 0.01);
            let want = plan[k + 1];
            assert!(
                (pose.x - want.x).abs() < 1e-9
                    && (pose.y - want.y).abs() < 1e-9
                    && (pose.theta - want.theta).abs() < 1e-9
            );
        }
        assert_eq!(tracker.command(tracker.cycles(), None), Twist::ZERO);
    }
}
