//! What the wheels can do, as a check on commanded motions (SPEC §3, §7): every ξ_m a plan asks
//! for — a segment, a path at its travel speed, teleop's largest inputs — drives every wheel of
//! the formation at some speed; none may exceed its model's wheel-speed limit, and no point of
//! the formation (p0,m or a wheel) may move faster than the drive's formation speed limit.
//! The check runs at `settings`, before anything moves, and names the plan's part, the wheel and
//! the limit. In the cycle, the IK's desaturation remains the last guard.

use crate::fleet::Fleet;
use crate::twist::{Pose2, Twist};
use crate::RobotModel;

/// One driven wheel of a formation, for the speed check.
#[derive(Debug, Clone, PartialEq)]
pub struct WheelReach {
    /// The robot it belongs to.
    pub robot: String,
    /// Its id in the robot's model.
    pub wheel: u32,
    /// Its steering axis in Σ_R,m (m).
    pub x: f64,
    /// Its steering axis in Σ_R,m (m).
    pub y: f64,
    /// Wheel radius (m).
    pub radius: f64,
    /// Its model's wheel-speed limit |ω| (rad/s).
    pub wheel_speed: f64,
}

impl WheelReach {
    /// The wheel's rolling speed |ω| (rad/s) under twist `xi` at p0,m in Σ_R,m (its contact
    /// point lies on the steering axis, SPEC §3).
    pub fn wheel_speed_for(&self, xi: Twist) -> f64 {
        self.point_speed_for(xi) / self.radius.max(1e-9)
    }

    /// The contact point's speed (m/s) under `xi`.
    pub fn point_speed_for(&self, xi: Twist) -> f64 {
        let (vx, vy) = xi.point_velocity(self.x, self.y);
        vx.hypot(vy)
    }
}

/// A motion the formation must not be asked for: which wheel, how fast, and the limit.
#[derive(Debug, Clone, PartialEq)]
pub struct LimitExceeded {
    /// What is too fast, for people: "robot 'a' wheel 3 at 100.0 rad/s, above its model's
    /// wheel_speed limit of 20.0 rad/s".
    pub what: String,
    /// The share of the limit the motion needs (> 1).
    pub ratio: f64,
}

/// Every driven wheel of a formation and the formation speed limit.
#[derive(Debug, Clone, PartialEq)]
pub struct FormationLimits {
    wheels: Vec<WheelReach>,
    /// The formation speed limit (m/s): the fastest p0,m or any wheel's contact point may move.
    pub max_speed: f64,
}

impl FormationLimits {
    /// The limits of `fleet`'s wheels (each robot at its pose in Σ_R,m) with the formation speed
    /// limit `max_speed` (m/s).
    pub fn of_fleet(fleet: &Fleet, max_speed: f64) -> Self {
        let mut wheels = Vec::new();
        for r in &fleet.robots {
            wheels.extend(Self::robot_wheels(&r.name, &r.model, r.pose));
        }
        FormationLimits { wheels, max_speed }
    }

    /// The limits of one robot's wheels (the robot at `pose` in Σ_R,m), as a slave checks them.
    pub fn of_robot(name: &str, model: &RobotModel, pose: Pose2, max_speed: f64) -> Self {
        FormationLimits { wheels: Self::robot_wheels(name, model, pose).collect(), max_speed }
    }

    fn robot_wheels<'a>(name: &'a str, model: &'a RobotModel, pose: Pose2) -> impl Iterator<Item = WheelReach> + 'a {
        model.wheels.iter().filter(|w| w.drive_node.is_some() || w.is_steerable()).map(move |w| {
            let at = pose.compose(Pose2::new(w.x, w.y, 0.0));
            WheelReach {
                robot: name.to_string(),
                wheel: w.id,
                x: at.x,
                y: at.y,
                radius: w.radius,
                wheel_speed: model.limits.wheel_speed,
            }
        })
    }

    /// The same wheels with the formation speed limit `max_speed` (m/s).
    pub fn with_max_speed(&self, max_speed: f64) -> Self {
        FormationLimits { wheels: self.wheels.clone(), max_speed }
    }

    /// The wheels checked.
    pub fn wheels(&self) -> &[WheelReach] {
        &self.wheels
    }

    /// The worst excess of `xi` (at p0,m in Σ_R,m) over the limits, if it exceeds any: the wheel
    /// farthest over its wheel-speed limit, or the point farthest over the formation speed limit.
    /// A twist that is not finite exceeds everything.
    pub fn check(&self, xi: Twist) -> Result<(), LimitExceeded> {
        if ![xi.vx, xi.vy, xi.omega].iter().all(|v| v.is_finite()) {
            return Err(LimitExceeded { what: "a twist that is not finite".into(), ratio: f64::INFINITY });
        }
        let mut worst: Option<LimitExceeded> = None;
        let mut consider = |ratio: f64, what: &dyn Fn() -> String| {
            if ratio > 1.0 + 1e-9 && worst.as_ref().is_none_or(|w| ratio > w.ratio) {
                worst = Some(LimitExceeded { what: what(), ratio });
            }
        };
        let centre = xi.vx.hypot(xi.vy);
        consider(centre / self.max_speed, &|| {
            format!("p0,m at {centre:.3} m/s, above the formation speed limit max_speed = {} m/s", self.max_speed)
        });
        for w in &self.wheels {
            let omega = w.wheel_speed_for(xi);
            consider(omega / w.wheel_speed, &|| {
                format!(
                    "robot '{}' wheel {} at {omega:.1} rad/s, above its model's wheel_speed limit of {} rad/s",
                    w.robot, w.wheel, w.wheel_speed
                )
            });
            let v = w.point_speed_for(xi);
            consider(v / self.max_speed, &|| {
                format!(
                    "robot '{}' wheel {} at {v:.3} m/s, above the formation speed limit max_speed = {} m/s",
                    w.robot, w.wheel, self.max_speed
                )
            });
        }
        worst.map_or(Ok(()), Err)
    }

    /// The largest share of a limit that `xi` needs (≤ 1: within every limit; infinite for a
    /// twist that is not finite). Does not allocate: the planner scales live input with it.
    pub fn ratio(&self, xi: Twist) -> f64 {
        if ![xi.vx, xi.vy, xi.omega].iter().all(|v| v.is_finite()) {
            return f64::INFINITY;
        }
        let mut worst = xi.vx.hypot(xi.vy) / self.max_speed;
        for w in &self.wheels {
            let v = w.point_speed_for(xi);
            worst = worst.max(v / self.max_speed).max(v / (w.radius * w.wheel_speed));
        }
        worst
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> FormationLimits {
        let wheel = |id, x, y| WheelReach { robot: "a".into(), wheel: id, x, y, radius: 0.05, wheel_speed: 20.0 };
        FormationLimits { wheels: vec![wheel(1, 0.5, 0.0), wheel(2, -0.5, 0.0)], max_speed: 0.8 }
    }

    #[test]
    fn a_twist_within_every_limit_passes_and_the_worst_excess_is_named() {
        let l = limits();
        assert!(l.check(Twist::new(0.3, 0.2, 0.5)).is_ok());
        // 20 rad/s · 0.05 m = 1 m/s: the formation limit (0.8 m/s) binds first.
        let e = l.check(Twist::new(0.9, 0.0, 0.0)).err().map(|e| e.what).unwrap_or_default();
        assert!(e.contains("max_speed = 0.8"), "{e}");
        let fast = FormationLimits { max_speed: 10.0, ..l };
        let e = fast.check(Twist::new(5.0, 0.0, 0.0)).err().map(|e| e.what).unwrap_or_default();
        assert!(e.contains("wheel 1 at 100.0 rad/s") && e.contains("wheel_speed limit of 20 rad/s"), "{e}");
        // Rotation drives the outer wheels: 4 rad/s · 0.5 m = 2 m/s → 40 rad/s.
        let e = fast.check(Twist::new(0.0, 0.0, 4.0)).err().map(|e| e.what).unwrap_or_default();
        assert!(e.contains("at 40.0 rad/s"), "{e}");
        assert!(fast.check(Twist::new(1e300, 0.0, 0.0)).is_err());
        assert!(fast.check(Twist::new(f64::NAN, 0.0, 0.0)).is_err());
    }

    #[test]
    fn the_ratio_is_the_share_of_the_tightest_limit() {
        let l = limits();
        assert!((l.ratio(Twist::new(0.4, 0.0, 0.0)) - 0.5).abs() < 1e-12);
        assert!((l.ratio(Twist::new(0.0, 0.0, 4.0)) - 2.5).abs() < 1e-12, "2 m/s at a wheel, limit 0.8 m/s");
        assert!(l.ratio(Twist::new(f64::INFINITY, 0.0, 0.0)).is_infinite());
    }
}
