//! Motion spaces in words, for operators: "translate along x_R,m and rotate about p0,m".

use crate::subspace::Subspace;
use nalgebra::Vector3;

/// Names of the frame's axes and centre used in descriptions, e.g. ("x_R", "y_R", "p0").
#[derive(Debug, Clone, Copy)]
pub struct FrameNames {
    /// Name of the x axis.
    pub x: &'static str,
    /// Name of the y axis.
    pub y: &'static str,
    /// Name of the reference point.
    pub centre: &'static str,
}

/// Axis names of a single robot's frame Σ_R.
pub const ROBOT_FRAME: FrameNames = FrameNames { x: "x_R", y: "y_R", centre: "p0" };
/// Axis names of the multi-robot frame Σ_R,m.
pub const FORMATION_FRAME: FrameNames = FrameNames { x: "x_R,m", y: "y_R,m", centre: "p0,m" };

const SMALL: f64 = 1e-9;

fn direction(dx: f64, dy: f64, names: &FrameNames) -> String {
    let angle = dy.atan2(dx).to_degrees();
    let folded = if angle <= -90.0 + 1e-6 {
        angle + 180.0
    } else if angle > 90.0 + 1e-6 {
        angle - 180.0
    } else {
        angle
    };
    if folded.abs() < 1e-6 {
        names.x.to_string()
    } else if (folded.abs() - 90.0).abs() < 1e-6 {
        names.y.to_string()
    } else {
        format!("the direction {folded:.1}° from {}", names.x)
    }
}

fn point(x: f64, y: f64, names: &FrameNames) -> String {
    if x.hypot(y) < 1e-9 {
        names.centre.to_string()
    } else {
        format!("the point ({x:.4}, {y:.4}) m")
    }
}

/// Describes which motions a subspace B of twists (ẋ, ẏ, θ̇) at the frame's centre allows.
pub fn describe(b: &Subspace, names: &FrameNames) -> String {
    match b.dim() {
        0 => "no motion at all".to_string(),
        3 => "any planar motion: translate in any direction and rotate about any point (omnidirectional)".to_string(),
        1 => {
            let v = b.basis()[0];
            if v.z.abs() < SMALL {
                format!("only translate along {}", direction(v.x, v.y, names))
            } else {
                // ICR of the twist: (−ẏ/θ̇, ẋ/θ̇).
                format!("only rotate about {}", point(-v.y / v.z, v.x / v.z, names))
            }
        }
        _ => {
            let normal: Vector3<f64> = b.complement().basis()[0];
            let (a, bb, c) = (normal.x, normal.y, normal.z);
            if a.hypot(bb) < SMALL {
                "translate in any direction, but not rotate".to_string()
            } else {
                // Translations in B are perpendicular to (a, b); rotations about points q with
                // a·q_y − b·q_x + c = 0, the nearest of which is q = −c·(−b, a)/(a² + b²).
                let along = direction(-bb, a, names);
                let k = -c / (a * a + bb * bb);
                let (qx, qy) = (-bb * k, a * k);
                if c.abs() < SMALL {
                    format!("translate along {along} and rotate about {}", names.centre)
                } else {
                    format!(
                        "translate along {along} and rotate about {} (or any point on the line through it along {along})",
                        point(qx, qy, names)
                    )
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn differential_drive_in_words() {
        let b = Subspace::span(&[Vector3::x(), Vector3::z()], 1e-6);
        assert_eq!(describe(&b, &FORMATION_FRAME), "translate along x_R,m and rotate about p0,m");
    }

    #[test]
    fn other_cases_in_words() {
        assert_eq!(describe(&Subspace::zero(), &ROBOT_FRAME), "no motion at all");
        let t = Subspace::span(&[Vector3::x(), Vector3::y()], 1e-6);
        assert_eq!(describe(&t, &ROBOT_FRAME), "translate in any direction, but not rotate");
        let r = Subspace::span(&[Vector3::new(0.0, 0.5, 1.0)], 1e-6);
        assert_eq!(describe(&r, &ROBOT_FRAME), "only rotate about the point (-0.5000, 0.0000) m");
        let y = Subspace::span(&[Vector3::new(0.0, -2.0, 0.0)], 1e-6);
        assert_eq!(describe(&y, &ROBOT_FRAME), "only translate along y_R");
    }
}
