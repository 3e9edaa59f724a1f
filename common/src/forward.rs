//! Forward kinematics (odometry, SPEC §6): the chassis twist from measured steering angles and
//! wheel speeds, by least squares; integration of the pose is [`crate::Pose2::integrate`]
//! (exact SE(2) arc).
//!
//! Each working standard wheel k gives two rows [1, 0, −y_k; 0, 1, x_k]·ξ = r_k·ω_k·u_k(β_k); a
//! swedish wheel one (its rolling row); a blocked wheel says its contact point stands still; a
//! freely rolling wheel with blocked steering says it does not slide. The normal equations are
//! 3×3, solved by a symmetric eigendecomposition so that directions the wheels cannot observe
//! (θ̇ of a single wheel at p0) are reported instead of guessed. Does not allocate.

use crate::constraints::{rolling_row, sliding_row};
use crate::model::{Wheel, WheelKind, WheelMode};
use crate::twist::Twist;
use nalgebra::{Matrix3, RowVector3, SymmetricEigen, Vector3};

/// A measured wheel: steering angle β (rad, from the zero position) and wheel speed ω (rad/s).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WheelMeasurement {
    /// Measured steering angle β (rad).
    pub beta: f64,
    /// Measured wheel speed ω (rad/s).
    pub omega: f64,
}

/// The least-squares twist and how well the measurements agree.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForwardEstimate {
    /// Estimated chassis twist at p0 in Σ_R.
    pub twist: Twist,
    /// Root mean square of the row residuals (m/s): how much the wheels disagree.
    pub residual_rms: f64,
    /// Number of twist directions the measurements cannot observe (0 when ξ is fully known).
    pub unobservable: usize,
    /// Those directions (unit twists at p0 in Σ_R, the first `unobservable` entries): any
    /// multiple of them can be added to `twist` without changing what the wheels measure.
    pub hidden: [Twist; 3],
}

impl ForwardEstimate {
    /// The directions the measurements cannot observe (unit twists at p0 in Σ_R).
    pub fn unobservable_directions(&self) -> &[Twist] {
        &self.hidden[..self.unobservable.min(3)]
    }
}

/// Bad input to [`forward`].
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum FkError {
    /// Not one measurement per wheel.
    #[error("{given} wheel measurements for {expected} wheels")]
    Count {
        /// Wheels.
        expected: usize,
        /// Measurements.
        given: usize,
    },
    /// A measurement is NaN or infinite.
    #[error("measurement of wheel {0} is not finite")]
    NonFinite(u32),
}

/// Relative eigenvalue threshold below which a direction counts as unobservable.
const OBSERVABLE: f64 = 1e-10;

/// The chassis twist (at p0 in Σ_R) that best explains `measured` (one per wheel, in order).
pub fn forward(wheels: &[Wheel], measured: &[WheelMeasurement]) -> Result<ForwardEstimate, FkError> {
    if wheels.len() != measured.len() {
        return Err(FkError::Count { expected: wheels.len(), given: measured.len() });
    }
    let mut normal = Matrix3::<f64>::zeros();
    let mut rhs = Vector3::<f64>::zeros();
    let mut rows = 0usize;
    let mut sum_b2 = 0.0;
    let mut add = |row: RowVector3<f64>, b: f64| {
        normal += row.transpose() * row;
        rhs += row.transpose() * b;
        sum_b2 += b * b;
        rows += 1;
    };
    for (w, m) in wheels.iter().zip(measured) {
        if !(m.beta.is_finite() && m.omega.is_finite()) {
            return Err(FkError::NonFinite(w.id));
        }
        let point_x = RowVector3::new(1.0, 0.0, -w.y);
        let point_y = RowVector3::new(0.0, 1.0, w.x);
        let (l, a) = (w.l(), w.alpha());
        match (w.kind, w.mode) {
            (WheelKind::Steered, WheelMode::Ok | WheelMode::SteerBlocked) | (WheelKind::Fixed, _) => {
                let speed = w.radius * m.omega;
                let (s, c) = (a + m.beta).sin_cos();
                add(point_x, speed * s);
                add(point_y, -speed * c);
            }
            (WheelKind::Swedish, _) => {
                add(rolling_row(l, a, m.beta + w.roller_angle), w.radius * m.omega * w.roller_angle.cos());
            }
            (WheelKind::Steered, WheelMode::WheelBlocked) => {
                add(point_x, 0.0);
                add(point_y, 0.0);
            }
            (WheelKind::Steered, WheelMode::FreeSteerBlocked) => add(sliding_row(l, a, m.beta), 0.0),
            (WheelKind::Steered, WheelMode::Free) | (WheelKind::Castor, _) => {}
        }
    }
    let eigen = SymmetricEigen::new(normal);
    let largest = eigen.eigenvalues.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    let mut solution = Vector3::zeros();
    let mut unobservable = 0;
    let mut hidden = [Twist::ZERO; 3];
    for i in 0..3 {
        let lambda = eigen.eigenvalues[i];
        let q = eigen.eigenvectors.column(i);
        if largest > 0.0 && lambda > OBSERVABLE * largest {
            solution += q * (q.dot(&rhs) / lambda);
        } else {
            hidden[unobservable] = Twist::new(q[0], q[1], q[2]);
            unobservable += 1;
        }
    }
    // |Aξ − b|² = ξᵀ(AᵀA)ξ − 2ξᵀAᵀb + bᵀb
    let sq = (solution.transpose() * normal * solution)[0] - 2.0 * solution.dot(&rhs) + sum_b2;
    let residual_rms = if rows > 0 { (sq.max(0.0) / rows as f64).sqrt() } else { 0.0 };
    Ok(ForwardEstimate { twist: Twist::from_vector(solution), residual_rms, unobservable, hidden })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::RobotModel;

    #[test]
    fn single_wheel_cannot_see_rotation() {
        let m = RobotModel::from_toml_str(
            "name = \"w\"\n[[wheel]]\nid = 1\nkind = \"steered\"\nx = 0.0\ny = 0.0\nradius = 0.05\n",
            "t",
        )
        .expect("valid");
        let e = forward(&m.wheels, &[WheelMeasurement { beta: std::f64::consts::FRAC_PI_2, omega: 10.0 }]).expect("ok");
        assert_eq!(e.unobservable, 1);
        assert!((e.twist.vx - 0.5).abs() < 1e-12 && e.twist.vy.abs() < 1e-12 && e.twist.omega == 0.0);
        // The hidden direction is the rotation about p0 (the wheel's own position).
        let h = e.unobservable_directions();
        assert_eq!(h.len(), 1);
        assert!(h[0].vx.abs() < 1e-12 && h[0].vy.abs() < 1e-12 && (h[0].omega.abs() - 1.0).abs() < 1e-12, "{h:?}");
        assert!(forward(&m.wheels, &[]).is_err());
        assert!(forward(&m.wheels, &[WheelMeasurement { beta: f64::NAN, omega: 0.0 }]).is_err());
    }
}
