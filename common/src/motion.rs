//! Motion spaces of a robot (SPEC §3) and the per-cycle feasibility check and reconfiguration
//! of commands.
//!
//! Z = ker(C_q) are the admissible motions (no wheel slides), S̄ = ker(J_q) the motions no driven
//! wheel can influence, S = S̄⊥ the controllable ones; B = Z if Z ∩ S̄ = {0}, else B = Z ∩ S.

use crate::constraints::{sliding_row, ConstraintMatrices};
use crate::model::{RobotModel, WheelMode};
use crate::subspace::Subspace;
use crate::twist::Twist;
use nalgebra::{Matrix3, RowVector3, Vector3};

/// The motion spaces Z, S̄, S and B of a robot or formation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionSpaces {
    /// Admissible motions Z.
    pub z: Subspace,
    /// Uncontrollable motions S̄.
    pub s_bar: Subspace,
    /// Controllable motions S = S̄⊥.
    pub s: Subspace,
    /// Admissible and controllable motions B.
    pub b: Subspace,
}

impl MotionSpaces {
    /// Motion spaces from Z and S̄ by the rule of SPEC §3.
    pub fn from_z_s_bar(z: Subspace, s_bar: Subspace, tolerance: f64) -> Self {
        let s = s_bar.complement();
        let b = if z.intersection(&s_bar, tolerance).dim() == 0 { z } else { z.intersection(&s, tolerance) };
        MotionSpaces { z, s_bar, s, b }
    }

    /// Motion spaces of the stacked constraint matrices.
    pub fn from_constraints(m: &ConstraintMatrices, tolerance: f64) -> Self {
        let z = Subspace::kernel(&m.c_q, tolerance);
        let s_bar = Subspace::kernel(&m.j_q, tolerance);
        MotionSpaces::from_z_s_bar(z, s_bar, tolerance)
    }

    /// Motion spaces of a robot model.
    pub fn of(model: &RobotModel, tolerance: f64) -> Self {
        MotionSpaces::from_constraints(&ConstraintMatrices::of(model), tolerance)
    }
}

/// Campion's degrees of mobility δ_m and steerability δ_s of a robot (SPEC §3).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Mobility {
    /// Degree of mobility δ_m: the motions left once the steerable wheels are set.
    pub mobility: usize,
    /// Degree of steerability δ_s: independently steerable wheels.
    pub steerability: usize,
}

impl Mobility {
    /// δ_m and δ_s of `model`. Z = ker(C_q) holds all motions reachable by steering, so
    /// dim Z = δ_m + δ_s; δ_m is the dimension left when every working steered wheel is set for
    /// a generic motion in Z (its sliding row at that angle added to C_q).
    pub fn of(model: &RobotModel, z: &Subspace, tolerance: f64) -> Mobility {
        if z.dim() == 0 {
            return Mobility { mobility: 0, steerability: 0 };
        }
        let mut steerability = 0;
        // Two different generic combinations guard against a wheel sitting on the ICR of one.
        for weights in [[1.0, 0.414_213_56, 0.141_592_65], [0.293_847_1, -1.0, 0.577_215_66]] {
            let generic: Vector3<f64> = z.basis().iter().zip(weights).fold(Vector3::zeros(), |acc, (b, w)| acc + b * w);
            let xi = Twist::from_vector(generic);
            let mut rows: Vec<RowVector3<f64>> = z.complement().basis().iter().map(|b| b.transpose()).collect();
            for w in model.wheels.iter().filter(|w| w.is_steerable() && w.mode == WheelMode::Ok) {
                let (vx, vy) = xi.point_velocity(w.x, w.y);
                if vx.hypot(vy) > 1e-9 {
                    let beta = vy.atan2(vx) - (w.alpha() - std::f64::consts::FRAC_PI_2);
                    rows.push(sliding_row(w.l(), w.alpha(), beta));
                }
            }
            let remaining = Subspace::kernel(&rows, tolerance).dim();
            steerability = steerability.max(z.dim() - remaining.min(z.dim()));
        }
        Mobility { mobility: z.dim() - steerability, steerability }
    }
}

/// How a command was changed to make it executable.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Reconfiguration {
    /// The command was executable as given.
    Unchanged,
    /// (ẋ, ẏ) kept, θ̇ changed from `from` to `to` (rad/s).
    RotationAdjusted {
        /// Requested θ̇ (rad/s).
        from: f64,
        /// Executed θ̇ (rad/s).
        to: f64,
    },
    /// Projected onto B in the metric diag(1, 1, L²) (L: characteristic length);
    /// `distance` is the weighted size of the change (m/s).
    Projected {
        /// |ξ_requested − ξ_executed| in the weighted metric (m/s).
        distance: f64,
    },
}

/// The result of checking one command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandCheck {
    /// The command as requested.
    pub requested: Twist,
    /// The command that will be executed (lies in B).
    pub executed: Twist,
    /// Whether the requested command lay in B (within the tolerance relative to its size).
    pub feasible: bool,
    /// How the command was changed.
    pub change: Reconfiguration,
    /// |ξ_requested − ξ_executed| in the metric diag(1, 1, L²) (m/s): the size of the change.
    pub distance: f64,
}

/// Commands smaller than this (m/s, in the weighted metric) count as standing still: any
/// deviation below it is numerical.
const FEASIBLE_FLOOR: f64 = 1e-9;

/// The per-cycle feasibility check and reconfiguration against one subspace B.
/// Everything is precomputed at construction; [`CommandSpace::check`] does not allocate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandSpace {
    b: Subspace,
    complement: Subspace,
    weighted_projector: Matrix3<f64>,
    tolerance: f64,
    characteristic_length: f64,
}

/// `xi` as a vector for the relative feasibility tests: `None` if it is not finite; scaled down
/// when it is so large that its squares would overflow (the tests are relative to its size, so
/// the answer is the same).
fn judged(xi: Twist) -> Option<Vector3<f64>> {
    let v = xi.to_vector();
    let m = v.amax();
    if !m.is_finite() {
        return None;
    }
    Some(if m > 1e6 { v / m } else { v })
}

impl CommandSpace {
    /// The command space for `b`: a command is feasible when its distance from B is at most
    /// `tolerance` times its size (both in the metric diag(1, 1, L²) with L =
    /// `characteristic_length`, m), which also weighs rotation when it must project.
    pub fn new(b: Subspace, tolerance: f64, characteristic_length: f64) -> Self {
        let w = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, characteristic_length * characteristic_length));
        // P_W = B (Bᵀ W B)⁻¹ Bᵀ W, built from the orthonormal basis columns.
        let mut weighted_projector = Matrix3::zeros();
        let d = b.dim();
        if d > 0 {
            let mut basis = Matrix3::zeros();
            for (i, v) in b.basis().iter().enumerate() {
                basis.set_column(i, v);
            }
            let mut gram = basis.transpose() * w * basis;
            for i in d..3 {
                gram[(i, i)] = 1.0; // unused columns: keep the Gram matrix invertible
            }
            if let Some(inv) = gram.try_inverse() {
                weighted_projector = basis * inv * basis.transpose() * w;
            }
        }
        CommandSpace { b, complement: b.complement(), weighted_projector, tolerance, characteristic_length }
    }

    /// The size of `v` in the metric diag(1, 1, L²) (m/s).
    fn weighted_norm(&self, v: Vector3<f64>) -> f64 {
        let l = self.characteristic_length;
        (v.x * v.x + v.y * v.y + l * l * v.z * v.z).sqrt()
    }

    /// The distance (m/s, weighted metric) of `v` from B, and its projection onto B. Only for
    /// vectors of [`judged`] size: larger ones would overflow the squares.
    fn off_b(&self, v: Vector3<f64>) -> (f64, Vector3<f64>) {
        let projected = self.weighted_projector * v;
        (self.weighted_norm(v - projected), projected)
    }

    /// The subspace B this checks against.
    pub fn subspace(&self) -> &Subspace {
        &self.b
    }

    /// The characteristic length (m) of the projection metric.
    pub fn characteristic_length(&self) -> f64 {
        self.characteristic_length
    }

    /// Whether `xi` is executable: its distance from B is within the tolerance relative to its
    /// size.
    pub fn is_feasible(&self, xi: Twist) -> bool {
        let Some(v) = judged(xi) else { return false };
        self.off_b(v).0 <= self.tolerance * self.weighted_norm(v) + FEASIBLE_FLOOR
    }

    /// How far `xi` lies outside B beyond the tolerance, relative to its size (0 when it is
    /// executable): a measure to find the worst of several infeasible commands.
    pub fn excess(&self, xi: Twist) -> f64 {
        let Some(v) = judged(xi) else { return f64::INFINITY };
        let size = self.weighted_norm(v);
        let allowed = self.tolerance * size + FEASIBLE_FLOOR;
        let distance = self.off_b(v).0;
        if distance <= allowed {
            0.0
        } else {
            distance / size.max(FEASIBLE_FLOOR)
        }
    }

    /// Checks `xi` and, if it is not executable, changes it as little as possible (SPEC §3):
    /// first keep (ẋ, ẏ) and solve for θ̇; failing that, project onto B in the weighted metric.
    /// A feasible command is executed as its projection onto B (a change below the tolerance,
    /// so that no wheel is asked to slide by numerical noise).
    pub fn check(&self, xi: Twist) -> CommandCheck {
        let v = xi.to_vector();
        let (distance, projected) = self.off_b(v);
        if distance <= self.tolerance * self.weighted_norm(v) + FEASIBLE_FLOOR {
            return CommandCheck {
                requested: xi,
                executed: Twist::from_vector(projected),
                feasible: true,
                change: Reconfiguration::Unchanged,
                distance,
            };
        }
        // Least-squares θ̇ that removes the component of ξ outside B.
        let (mut num, mut den) = (0.0, 0.0);
        let translation = Vector3::new(v.x, v.y, 0.0);
        for n in self.complement.basis() {
            num += n.dot(&translation) * n.z;
            den += n.z * n.z;
        }
        if den > 1e-12 {
            let candidate = Vector3::new(v.x, v.y, -num / den);
            if candidate.x.hypot(candidate.y) > 0.0 && self.b.contains(&candidate, self.tolerance) {
                return CommandCheck {
                    requested: xi,
                    executed: Twist::from_vector(candidate),
                    feasible: false,
                    change: Reconfiguration::RotationAdjusted { from: v.z, to: candidate.z },
                    distance: self.weighted_norm(v - candidate),
                };
            }
        }
        CommandCheck {
            requested: xi,
            executed: Twist::from_vector(projected),
            feasible: false,
            change: Reconfiguration::Projected { distance },
            distance,
        }
    }
}
