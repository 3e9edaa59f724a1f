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
//!   predicted deviation from the plan is removed over a time horizon.
//!
//! The tracker is pure: its result depends only on the plan, the commands it returned before,
//! and the odometry it is given.

use crate::twist::{wrap_angle, Pose2, Twist};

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

/// The tracker of one drive.
#[derive(Debug, Clone)]
pub struct Tracker {
    plan: Vec<Pose2>,
    dt: f64,
    lag: usize,
    method: TrackingMethod,
    sent: Vec<Twist>,
}

impl Tracker {
    /// A tracker for planned poses `plan` (one per cycle of `dt` s, in Σ_I) whose commands take
    /// effect `lag` cycles after the cycle they are issued for (drive and measurement delay).
    pub fn new(plan: Vec<Pose2>, dt: f64, lag: usize, method: TrackingMethod) -> Self {
        let n = plan.len();
        Tracker { plan, dt, lag, method, sent: vec![Twist::ZERO; n] }
    }

    /// Cycles of the drive (one command per planned step).
    pub fn cycles(&self) -> usize {
        self.plan.len().saturating_sub(1)
    }

    /// The planned pose of cycle `k`.
    pub fn planned(&self, k: usize) -> Pose2 {
        self.plan[k.min(self.plan.len() - 1)]
    }

    /// ξ_m (at p0,m in Σ_R,m) for cycle `k`, given the latest odometry: the measured pose after
    /// cycle `j` (if any). Past the end: zero.
    pub fn command(&mut self, k: usize, odometry: Option<(usize, Pose2)>) -> Twist {
        if k >= self.cycles() {
            return Twist::ZERO;
        }
        let (p, next) = (self.plan[k], self.plan[k + 1]);
        let xi = match self.method {
            TrackingMethod::Predecessor => {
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
                let feed_forward = p.twist_to(next, self.dt);
                match odometry {
                    Some((j, measured)) if horizon > 0.0 => {
                        // The measured pose after cycle j shows commands up to j − lag; carry it
                        // forward through the ones sent since, to where the formation will be when
                        // this command acts.
                        let mut predicted = measured;
                        let first = (j + 1).saturating_sub(self.lag);
                        for c in first..k {
                            predicted = predicted.integrate(self.sent[c], self.dt);
                        }
                        let target = self.plan[k];
                        let (s, c) = target.theta.sin_cos();
                        let (dx, dy) = (predicted.x - target.x, predicted.y - target.y);
                        let ex = c * dx + s * dy;
                        let ey = -s * dx + c * dy;
                        let et = wrap_angle(predicted.theta - target.theta);
                        Twist::new(
                            feed_forward.vx - ex / horizon,
                            feed_forward.vy - ey / horizon,
                            feed_forward.omega - et / horizon,
                        )
                    }
                    _ => feed_forward,
                }
            }
        };
        self.sent[k] = xi;
        xi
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
