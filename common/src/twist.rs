//! Planar rigid-body quantities: twists, poses on SE(2), the instantaneous centre of rotation,
//! and the linear maps that move a twist to another point and frame (SPEC §5, §6).

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// Wraps an angle (rad) into (−π, π].
pub fn wrap_angle(angle: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let mut a = angle % two_pi;
    if a <= -std::f64::consts::PI {
        a += two_pi;
    } else if a > std::f64::consts::PI {
        a -= two_pi;
    }
    a
}

/// A chassis twist ξ = (ẋ, ẏ, θ̇): velocity (m/s) of a reference point and angular rate (rad/s),
/// both expressed in one frame named by the context (Σ_R of a robot, Σ_R,m of a formation, or Σ_I).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Twist {
    /// Velocity of the reference point along the frame's x axis (m/s).
    pub vx: f64,
    /// Velocity of the reference point along the frame's y axis (m/s).
    pub vy: f64,
    /// Angular rate about the frame's z axis (rad/s, counter-clockwise positive).
    pub omega: f64,
}

impl Twist {
    /// The zero twist (standstill).
    pub const ZERO: Twist = Twist { vx: 0.0, vy: 0.0, omega: 0.0 };

    /// A twist from its components: vx, vy in m/s, omega in rad/s.
    pub const fn new(vx: f64, vy: f64, omega: f64) -> Self {
        Twist { vx, vy, omega }
    }

    /// The twist as a column vector (ẋ, ẏ, θ̇).
    pub fn to_vector(self) -> Vector3<f64> {
        Vector3::new(self.vx, self.vy, self.omega)
    }

    /// The twist from a column vector (ẋ, ẏ, θ̇).
    pub fn from_vector(v: Vector3<f64>) -> Self {
        Twist::new(v.x, v.y, v.z)
    }

    /// Every component scaled by `factor`.
    pub fn scaled(self, factor: f64) -> Self {
        Twist::new(self.vx * factor, self.vy * factor, self.omega * factor)
    }

    /// Whether all three components are finite numbers.
    pub fn is_finite(self) -> bool {
        self.vx.is_finite() && self.vy.is_finite() && self.omega.is_finite()
    }

    /// Velocity (m/s) of the point at `(x, y)` (m, same frame) of a body moving with this twist:
    /// v = (ẋ − θ̇·y, ẏ + θ̇·x) (SPEC §3).
    pub fn point_velocity(self, x: f64, y: f64) -> (f64, f64) {
        (self.vx - self.omega * y, self.vy + self.omega * x)
    }

    /// The instantaneous centre of rotation of this twist, in the twist's frame (SPEC §6).
    /// `epsilon` (rad/s) decides when θ̇ counts as zero.
    pub fn icr(self, epsilon: f64) -> Icr {
        if self.omega.abs() > epsilon {
            Icr::Point { x: -self.vy / self.omega, y: self.vx / self.omega }
        } else if self.vx.hypot(self.vy) > 0.0 {
            let norm = self.vx.hypot(self.vy);
            Icr::AtInfinity { dx: -self.vy / norm, dy: self.vx / norm }
        } else {
            Icr::Undefined
        }
    }
}

/// The instantaneous centre of rotation of a twist (SPEC §6).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Icr {
    /// A finite point (x, y) in m, in the frame of the twist.
    Point {
        /// x coordinate (m).
        x: f64,
        /// y coordinate (m).
        y: f64,
    },
    /// A pure translation: the ICR lies at infinity in the unit direction (dx, dy) = (−ẏ, ẋ)/|v|.
    AtInfinity {
        /// x component of the unit direction.
        dx: f64,
        /// y component of the unit direction.
        dy: f64,
    },
    /// The zero twist: every point is (trivially) an ICR.
    Undefined,
}

/// A pose (x, y, θ) of one frame in another: position in m, orientation in rad (SPEC §6: ξ_I).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose2 {
    /// x position of the frame origin (m).
    pub x: f64,
    /// y position of the frame origin (m).
    pub y: f64,
    /// Orientation of the frame (rad).
    pub theta: f64,
}

impl Pose2 {
    /// The identity pose.
    pub const IDENTITY: Pose2 = Pose2 { x: 0.0, y: 0.0, theta: 0.0 };

    /// A pose from its components: x, y in m, theta in rad.
    pub const fn new(x: f64, y: f64, theta: f64) -> Self {
        Pose2 { x, y, theta }
    }

    /// This pose followed by `local` (a pose given in this pose's frame): the pose of `local`'s
    /// frame in the frame this pose is given in.
    pub fn compose(self, local: Pose2) -> Pose2 {
        let (s, c) = self.theta.sin_cos();
        Pose2::new(self.x + c * local.x - s * local.y, self.y + s * local.x + c * local.y, self.theta + local.theta)
    }

    /// The pose of `other` seen from this pose's frame (the inverse of [`Pose2::compose`]).
    pub fn relative(self, other: Pose2) -> Pose2 {
        let (s, c) = self.theta.sin_cos();
        let (dx, dy) = (other.x - self.x, other.y - self.y);
        Pose2::new(c * dx + s * dy, -s * dx + c * dy, wrap_angle(other.theta - self.theta))
    }

    /// The global (Σ_I) twist ξ̇_I turned into this pose's local frame: ξ_R = R(θ)·ξ̇_I (SPEC §6).
    pub fn to_local(self, global: Twist) -> Twist {
        let (s, c) = self.theta.sin_cos();
        Twist::new(c * global.vx + s * global.vy, -s * global.vx + c * global.vy, global.omega)
    }

    /// The local twist ξ_R turned into the global frame: ξ̇_I = R(θ)ᵀ·ξ_R.
    pub fn to_global(self, local: Twist) -> Twist {
        let (s, c) = self.theta.sin_cos();
        Twist::new(c * local.vx - s * local.vy, s * local.vx + c * local.vy, local.omega)
    }

    /// The pose reached by moving with the constant local (body) twist `local` for `dt` seconds:
    /// the exact SE(2) exponential (an arc for θ̇ ≠ 0, a line for θ̇ = 0) (SPEC §6).
    pub fn integrate(self, local: Twist, dt: f64) -> Pose2 {
        let dtheta = local.omega * dt;
        let (a, b) = arc_coefficients(dtheta);
        // Displacement in the body frame: V(dθ)·v·dt with V = [[a, −b], [b, a]].
        let dx_body = (a * local.vx - b * local.vy) * dt;
        let dy_body = (b * local.vx + a * local.vy) * dt;
        let (s, c) = self.theta.sin_cos();
        Pose2::new(self.x + c * dx_body - s * dy_body, self.y + s * dx_body + c * dy_body, self.theta + dtheta)
    }

    /// The constant local (body) twist that moves this pose to `target` in `dt` seconds:
    /// the SE(2) logarithm of the relative pose, divided by `dt`. Inverse of [`Pose2::integrate`]
    /// for |Δθ| < π. Use it to turn planned poses into per-cycle commands without drift.
    pub fn twist_to(self, target: Pose2, dt: f64) -> Twist {
        let dtheta = wrap_angle(target.theta - self.theta);
        let (s, c) = self.theta.sin_cos();
        let gx = target.x - self.x;
        let gy = target.y - self.y;
        // Relative displacement in the body frame.
        let bx = c * gx + s * gy;
        let by = -s * gx + c * gy;
        let (a, b) = arc_coefficients(dtheta);
        let det = a * a + b * b;
        // Invert V = [[a, −b], [b, a]].
        let vx = (a * bx + b * by) / det;
        let vy = (-b * bx + a * by) / det;
        Twist::new(vx / dt, vy / dt, dtheta / dt)
    }
}

/// Coefficients (sin φ / φ, (1 − cos φ) / φ) of the SE(2) exponential, with series near φ = 0.
fn arc_coefficients(phi: f64) -> (f64, f64) {
    if phi.abs() < 1e-4 {
        let p2 = phi * phi;
        (1.0 - p2 / 6.0, phi / 2.0 - phi * p2 / 24.0)
    } else {
        (phi.sin() / phi, (1.0 - phi.cos()) / phi)
    }
}

/// The linear map that moves a twist given at point P in frame A to point Q in frame B
/// (SPEC §5, "virtual shift of the centre"): ξ_Q = T_γ·(ξ + θ̇·(−y_r, x_r, 0)), where Q lies at
/// (x_r, y_r) m from P in A and B is rotated by γ rad against A.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwistShift {
    matrix: Matrix3<f64>,
}

impl TwistShift {
    /// The shift to the point (x_r, y_r) (m, in frame A) and the frame rotated by `gamma` (rad).
    pub fn new(x_r: f64, y_r: f64, gamma: f64) -> Self {
        let (s, c) = gamma.sin_cos();
        let rotate = Matrix3::new(c, s, 0.0, -s, c, 0.0, 0.0, 0.0, 1.0);
        let translate = Matrix3::new(1.0, 0.0, -y_r, 0.0, 1.0, x_r, 0.0, 0.0, 1.0);
        TwistShift { matrix: rotate * translate }
    }

    /// The shift that takes a formation command at p0,m in Σ_R,m to the robot whose frame has
    /// pose `pose` in Σ_R,m: (x_r, y_r) = (x_i, y_i), γ = θ_i (SPEC §5).
    pub fn formation_to_robot(pose: Pose2) -> Self {
        TwistShift::new(pose.x, pose.y, pose.theta)
    }

    /// The shift that takes a twist of the robot with pose `pose` (at p0,i in Σ_R,i) to p0,m in
    /// Σ_R,m: (x_r, y_r) = position of p0,m seen from Σ_R,i, γ = −θ_i (SPEC §5).
    pub fn robot_to_formation(pose: Pose2) -> Self {
        let (x_r, y_r) = formation_centre_in_robot(pose);
        TwistShift::new(x_r, y_r, -pose.theta)
    }

    /// Applies the shift to a twist.
    pub fn apply(&self, xi: Twist) -> Twist {
        Twist::from_vector(self.matrix * xi.to_vector())
    }

    /// The 3×3 matrix of the map.
    pub fn matrix(&self) -> &Matrix3<f64> {
        &self.matrix
    }
}

/// Position (m) of the formation centre p0,m seen from the frame Σ_R,i whose pose in Σ_R,m is `pose`.
pub fn formation_centre_in_robot(pose: Pose2) -> (f64, f64) {
    let (s, c) = pose.theta.sin_cos();
    // p_i = R(θ_i)ᵀ·(0 − (x_i, y_i))
    (-(c * pose.x + s * pose.y), -(-s * pose.x + c * pose.y))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9
    }

    #[test]
    fn relative_undoes_compose() {
        let a = Pose2::new(1.0, -2.0, 0.7);
        let b = Pose2::new(0.3, 0.4, -2.0);
        let c = a.compose(b);
        let back = a.relative(c);
        assert!(close(back.x, b.x) && close(back.y, b.y) && close(back.theta, b.theta));
        let d = Pose2::IDENTITY.compose(Pose2::new(0.0, 1.0, 0.0));
        assert!(close(Pose2::new(0.0, 0.0, PI / 2.0).compose(Pose2::new(1.0, 0.0, 0.0)).y, 1.0) && close(d.y, 1.0));
    }

    #[test]
    fn wrap_angle_range() {
        assert!(close(wrap_angle(PI), PI));
        assert!(close(wrap_angle(-PI), PI));
        assert!(close(wrap_angle(3.0 * PI / 2.0), -PI / 2.0));
        assert!(close(wrap_angle(-7.0 * PI), PI));
        assert!(close(wrap_angle(0.3), 0.3));
    }

    #[test]
    fn point_velocity_follows_spec() {
        let xi = Twist::new(1.0, 2.0, 3.0);
        assert_eq!(xi.point_velocity(0.5, -1.0), (1.0 + 3.0, 2.0 + 1.5));
    }

    #[test]
    fn icr_of_rotation_and_translation() {
        assert_eq!(Twist::new(1.0, 0.0, 1.0).icr(1e-9), Icr::Point { x: 0.0, y: 1.0 });
        assert_eq!(Twist::new(0.0, 0.0, 2.0).icr(1e-9), Icr::Point { x: 0.0, y: 0.0 });
        assert_eq!(Twist::new(2.0, 0.0, 0.0).icr(1e-9), Icr::AtInfinity { dx: 0.0, dy: 1.0 });
        assert_eq!(Twist::ZERO.icr(1e-9), Icr::Undefined);
    }

    #[test]
    fn shift_moves_velocity_to_new_point() {
        // Pure rotation about P seen at Q = (1, 0): Q moves along +y.
        let xi = TwistShift::new(1.0, 0.0, 0.0).apply(Twist::new(0.0, 0.0, 1.0));
        assert!(close(xi.vx, 0.0) && close(xi.vy, 1.0) && close(xi.omega, 1.0));
        // Rotated frame: B rotated by +90° against A sees A's x axis as −y.
        let xi = TwistShift::new(0.0, 0.0, PI / 2.0).apply(Twist::new(1.0, 0.0, 0.0));
        assert!(close(xi.vx, 0.0) && close(xi.vy, -1.0));
    }

    #[test]
    fn formation_shifts_are_inverse() {
        let pose = Pose2::new(0.4, -0.3, 0.7);
        let xi = Twist::new(0.2, -0.5, 0.9);
        let there = TwistShift::formation_to_robot(pose).apply(xi);
        let back = TwistShift::robot_to_formation(pose).apply(there);
        assert!(close(back.vx, xi.vx) && close(back.vy, xi.vy) && close(back.omega, xi.omega));
    }

    #[test]
    fn integrate_and_twist_to_are_inverse() {
        let start = Pose2::new(1.0, 2.0, 0.5);
        for xi in [Twist::new(1.0, 0.2, 0.0), Twist::new(0.3, -0.4, 2.0), Twist::new(0.0, 0.0, -1.0)] {
            let end = start.integrate(xi, 0.1);
            let back = start.twist_to(end, 0.1);
            assert!(close(back.vx, xi.vx) && close(back.vy, xi.vy) && close(back.omega, xi.omega));
        }
    }

    #[test]
    fn integrate_full_circle_returns_home() {
        let mut pose = Pose2::IDENTITY;
        for _ in 0..100 {
            pose = pose.integrate(Twist::new(1.0, 0.0, 2.0 * PI), 0.01);
        }
        assert!(pose.x.abs() < 1e-9 && pose.y.abs() < 1e-9 && close(pose.theta, 2.0 * PI));
    }

    #[test]
    fn translating_while_rotating_does_not_drift() {
        // Regression: 1 m/s along x_I while turning at π rad/s for 2 s. Commands from the SE(2)
        // logarithm of the planned increments, integrated exactly, stay on the planned line.
        let dt = 0.01;
        let planned = |t: f64| Pose2::new(t, 0.0, PI * t);
        let mut pose = planned(0.0);
        for k in 0..200 {
            let t = k as f64 * dt;
            let xi = planned(t).twist_to(planned(t + dt), dt);
            pose = pose.integrate(xi, dt);
            let want = planned(t + dt);
            assert!((pose.x - want.x).abs() < 1e-9 && (pose.y - want.y).abs() < 1e-9);
        }
        assert!((pose.x - 2.0).abs() < 1e-9 && pose.y.abs() < 1e-9);
        assert!((pose.theta - 2.0 * PI).abs() < 1e-9);
    }
}
