//! Rolling and sliding conditions of wheels (SPEC §3): the rows each wheel contributes to the
//! qualitative matrices J_q (rolling) and C_q (sliding), by kind and operating mode.
//!
//! A wheel at polar position (l, α) with steering angle β rolls along u = (sin(α+β), −cos(α+β))
//! and must not slide along its axle n = (cos(α+β), sin(α+β)). For a chassis twist ξ at p0 in Σ_R:
//! rolling r·ω = [sin(α+β), −cos(α+β), −l·cos β]·ξ, sliding 0 = [cos(α+β), sin(α+β), l·sin β]·ξ.

use crate::model::{RobotModel, Wheel, WheelKind, WheelMode};
use nalgebra::RowVector3;

/// The rolling row [sin(α+β), −cos(α+β), −l·cos β] of a wheel at (l, α) m/rad steered to β rad.
pub fn rolling_row(l: f64, alpha: f64, beta: f64) -> RowVector3<f64> {
    let (s, c) = (alpha + beta).sin_cos();
    RowVector3::new(s, -c, -l * beta.cos())
}

/// The sliding row [cos(α+β), sin(α+β), l·sin β] of a wheel at (l, α) m/rad steered to β rad.
pub fn sliding_row(l: f64, alpha: f64, beta: f64) -> RowVector3<f64> {
    let (s, c) = (alpha + beta).sin_cos();
    RowVector3::new(c, s, l * beta.sin())
}

/// The rows one wheel contributes to J_q and C_q, independent of its current steering angle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WheelRows {
    rolling: [RowVector3<f64>; 2],
    n_rolling: usize,
    sliding: [RowVector3<f64>; 2],
    n_sliding: usize,
}

impl WheelRows {
    /// Rows of J_q (rolling conditions).
    pub fn rolling(&self) -> &[RowVector3<f64>] {
        &self.rolling[..self.n_rolling]
    }

    /// Rows of C_q (sliding conditions).
    pub fn sliding(&self) -> &[RowVector3<f64>] {
        &self.sliding[..self.n_sliding]
    }

    /// The qualitative rows of `wheel` per the table of SPEC §3.
    pub fn of(wheel: &Wheel) -> WheelRows {
        let (l, a, b) = (wheel.l(), wheel.alpha(), wheel.beta);
        let zero = RowVector3::zeros();
        let rows = |j: &[RowVector3<f64>], c: &[RowVector3<f64>]| {
            let mut out = WheelRows { rolling: [zero; 2], n_rolling: j.len(), sliding: [zero; 2], n_sliding: c.len() };
            out.rolling[..j.len()].copy_from_slice(j);
            out.sliding[..c.len()].copy_from_slice(c);
            out
        };
        match (wheel.kind, wheel.mode) {
            (WheelKind::Steered, WheelMode::Ok) => {
                rows(&[rolling_row(l, a, 0.0), rolling_row(l, a, std::f64::consts::FRAC_PI_2)], &[])
            }
            (WheelKind::Steered, WheelMode::SteerBlocked) | (WheelKind::Fixed, _) => {
                rows(&[rolling_row(l, a, b)], &[sliding_row(l, a, b)])
            }
            (WheelKind::Steered, WheelMode::FreeSteerBlocked) => rows(&[], &[sliding_row(l, a, b)]),
            (WheelKind::Steered, WheelMode::WheelBlocked) => {
                rows(&[], &[sliding_row(l, a, 0.0), -rolling_row(l, a, 0.0)])
            }
            (WheelKind::Steered, WheelMode::Free) | (WheelKind::Castor, _) => rows(&[], &[]),
            (WheelKind::Swedish, _) => rows(&[rolling_row(l, a, b + wheel.roller_angle)], &[]),
        }
    }
}

/// The stacked qualitative matrices of a robot: J_q (rolling) and C_q (sliding), one row each.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ConstraintMatrices {
    /// Rows of J_q.
    pub j_q: Vec<RowVector3<f64>>,
    /// Rows of C_q.
    pub c_q: Vec<RowVector3<f64>>,
}

impl ConstraintMatrices {
    /// Stacks the rows of every wheel of `model`, in wheel order.
    pub fn of(model: &RobotModel) -> ConstraintMatrices {
        let mut out = ConstraintMatrices::default();
        for w in &model.wheels {
            let rows = WheelRows::of(w);
            out.j_q.extend_from_slice(rows.rolling());
            out.c_q.extend_from_slice(rows.sliding());
        }
        out
    }

    /// J_q as plain rows, for reports.
    pub fn j_q_arrays(&self) -> Vec<[f64; 3]> {
        self.j_q.iter().map(|r| [r[0], r[1], r[2]]).collect()
    }

    /// C_q as plain rows, for reports.
    pub fn c_q_arrays(&self) -> Vec<[f64; 3]> {
        self.c_q.iter().map(|r| [r[0], r[1], r[2]]).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::twist::Twist;

    #[test]
    fn rows_agree_with_point_velocity() {
        // u·v and n·v computed from the contact point velocity equal the SPEC rows.
        let (l, alpha, beta): (f64, f64, f64) = (0.3, 0.7, -0.4);
        let (x, y) = (l * alpha.cos(), l * alpha.sin());
        let xi = Twist::new(0.4, -0.2, 1.3);
        let (vx, vy) = xi.point_velocity(x, y);
        let u = ((alpha + beta).sin(), -(alpha + beta).cos());
        let n = ((alpha + beta).cos(), (alpha + beta).sin());
        let rolling = rolling_row(l, alpha, beta) * xi.to_vector();
        let sliding = sliding_row(l, alpha, beta) * xi.to_vector();
        assert!((rolling[0] - (u.0 * vx + u.1 * vy)).abs() < 1e-12);
        assert!((sliding[0] - (n.0 * vx + n.1 * vy)).abs() < 1e-12);
    }
}
