//! Several robots, one command (SPEC §5): the motion spaces of each robot moved to the formation
//! centre p0,m, their intersection B_m, and the distribution of a formation command ξ_m to every
//! robot's own frame.

use crate::fleet::Fleet;
use crate::motion::MotionSpaces;
use crate::subspace::Subspace;
use crate::twist::{formation_centre_in_robot, wrap_angle, Pose2, Twist, TwistShift};

/// The old host's shift parameters of a robot (SPEC §5): polar position (l m, α rad) of p0,m in
/// Σ_R,i, and γ = rotation of Σ_R,m against Σ_R,i = −θ_i (rad).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShiftParameters {
    /// Distance of p0,m from p0,i (m).
    pub l: f64,
    /// Polar angle of p0,m in Σ_R,i (rad).
    pub alpha: f64,
    /// Rotation of Σ_R,m against Σ_R,i (rad).
    pub gamma: f64,
}

impl ShiftParameters {
    /// The shift parameters of a robot whose frame has `pose` in Σ_R,m.
    pub fn of(pose: Pose2) -> Self {
        let (x, y) = formation_centre_in_robot(pose);
        ShiftParameters { l: x.hypot(y), alpha: wrap_angle(y.atan2(x)), gamma: wrap_angle(-pose.theta) + 0.0 }
    }
}

/// One robot of a formation, with its spaces in its own frame and moved to p0,m.
#[derive(Debug, Clone, PartialEq)]
pub struct Member {
    /// Robot name.
    pub name: String,
    /// Pose of Σ_R,i in Σ_R,m.
    pub pose: Pose2,
    /// Motion spaces in the robot's own frame at p0,i.
    pub local: MotionSpaces,
    /// Z_i*: admissible motions moved to p0,m in Σ_R,m.
    pub z_star: Subspace,
    /// S̄_i*: uncontrollable motions moved to p0,m in Σ_R,m.
    pub s_bar_star: Subspace,
    /// The map that takes ξ_m to this robot's frame.
    pub to_robot: TwistShift,
}

/// A formation: its members and the multi-robot motion spaces Z_m, S̄_m, B_m.
#[derive(Debug, Clone, PartialEq)]
pub struct Formation {
    /// Members in fleet order.
    pub members: Vec<Member>,
    /// Z_m, S̄_m, S_m and B_m at p0,m in Σ_R,m.
    pub spaces: MotionSpaces,
}

/// `distribute` was given an output slice of the wrong length.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("formation has {expected} robots but {given} output slots were given")]
pub struct MemberCountMismatch {
    /// Robots in the formation.
    pub expected: usize,
    /// Output slots given.
    pub given: usize,
}

impl Formation {
    /// Builds the formation from robots given as (name, pose in Σ_R,m, own motion spaces).
    pub fn new(robots: &[(String, Pose2, MotionSpaces)], tolerance: f64) -> Self {
        let members: Vec<Member> = robots
            .iter()
            .map(|(name, pose, local)| {
                let to_m = TwistShift::robot_to_formation(*pose);
                Member {
                    name: name.clone(),
                    pose: *pose,
                    local: *local,
                    z_star: local.z.mapped(to_m.matrix(), tolerance),
                    s_bar_star: local.s_bar.mapped(to_m.matrix(), tolerance),
                    to_robot: TwistShift::formation_to_robot(*pose),
                }
            })
            .collect();
        let z: Vec<Subspace> = members.iter().map(|m| m.z_star).collect();
        let s_bar: Vec<Subspace> = members.iter().map(|m| m.s_bar_star).collect();
        let spaces = MotionSpaces::from_z_s_bar(
            Subspace::intersection_of(&z, tolerance),
            Subspace::intersection_of(&s_bar, tolerance),
            tolerance,
        );
        Formation { members, spaces }
    }

    /// Builds the formation of a fleet, computing each robot's motion spaces.
    pub fn of_fleet(fleet: &Fleet, tolerance: f64) -> Self {
        let robots: Vec<(String, Pose2, MotionSpaces)> =
            fleet.robots.iter().map(|r| (r.name.clone(), r.pose, MotionSpaces::of(&r.model, tolerance))).collect();
        Formation::new(&robots, tolerance)
    }

    /// Writes ξ_m transformed into each robot's own frame (at p0,i in Σ_R,i) into `out`
    /// (one slot per member, in order). Does not allocate.
    pub fn distribute(&self, xi_m: Twist, out: &mut [Twist]) -> Result<(), MemberCountMismatch> {
        if out.len() != self.members.len() {
            return Err(MemberCountMismatch { expected: self.members.len(), given: out.len() });
        }
        for (slot, m) in out.iter_mut().zip(&self.members) {
            *slot = m.to_robot.apply(xi_m);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn shift_parameters_use_the_corrected_inverse() {
        // Robot frame at (1, 0) in Σ_R,m, rotated by 90°: p0,m lies at (0, 1) seen from Σ_R,i.
        let p = ShiftParameters::of(Pose2::new(1.0, 0.0, PI / 2.0));
        assert!((p.l - 1.0).abs() < 1e-12);
        assert!((p.alpha - PI / 2.0).abs() < 1e-12);
        assert!((p.gamma + PI / 2.0).abs() < 1e-12);
        // The erratum of SPEC §5: the old rule α# = α ± π fails for γ ≠ 0; the correct polar
        // angle of p0,i in Σ_R,m is α + π − γ.
        let alpha_hash = p.alpha + PI - p.gamma;
        let (x, y) = (p.l * alpha_hash.cos(), p.l * alpha_hash.sin());
        assert!((x - 1.0).abs() < 1e-12 && y.abs() < 1e-12);
    }

    #[test]
    fn a_rotation_of_the_formation_moves_an_offset_robot_sideways() {
        let spaces = MotionSpaces::from_z_s_bar(Subspace::full(), Subspace::zero(), 1e-6);
        let f = Formation::new(&[("a".into(), Pose2::new(1.0, 0.0, 0.0), spaces)], 1e-6);
        let mut out = [Twist::ZERO];
        f.distribute(Twist::new(0.0, 0.0, 1.0), &mut out).expect("one slot");
        assert!((out[0].vy - 1.0).abs() < 1e-12 && out[0].vx.abs() < 1e-12);
        assert!(f.distribute(Twist::ZERO, &mut []).is_err());
    }
}
