//! Linear subspaces of the twist space R³, kept as orthonormal column bases (SPEC §3, §5).
//!
//! Storage is fixed-size (at most three basis vectors), so membership tests and projections
//! never allocate and can run every control cycle. Constructions (kernels, spans, intersections)
//! use the singular value decomposition; every rank decision is relative: a singular value counts
//! as zero when it is at most `tolerance × largest singular value`.

use nalgebra::{DMatrix, Matrix3, RowVector3, Vector3};

/// Default relative rank tolerance (SPEC §3).
pub const DEFAULT_TOLERANCE: f64 = 1e-6;

/// A subspace of R³ (twists (ẋ, ẏ, θ̇)) with an orthonormal basis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Subspace {
    basis: [Vector3<f64>; 3],
    dim: usize,
}

impl Subspace {
    /// The zero subspace {0}.
    pub fn zero() -> Self {
        Subspace { basis: [Vector3::zeros(); 3], dim: 0 }
    }

    /// All of R³.
    pub fn full() -> Self {
        Subspace { basis: [Vector3::x(), Vector3::y(), Vector3::z()], dim: 3 }
    }

    /// Dimension (0 to 3).
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// The orthonormal basis vectors.
    pub fn basis(&self) -> &[Vector3<f64>] {
        &self.basis[..self.dim]
    }

    /// The basis as plain arrays, for reports.
    pub fn basis_arrays(&self) -> Vec<[f64; 3]> {
        self.basis().iter().map(|b| [b.x, b.y, b.z]).collect()
    }

    /// The kernel {ξ : row·ξ = 0 for every row} of the matrix whose rows are `rows`.
    pub fn kernel(rows: &[RowVector3<f64>], tolerance: f64) -> Self {
        if rows.is_empty() {
            return Subspace::full();
        }
        // Pad to at least three rows so the SVD yields the full right singular basis.
        let n = rows.len().max(3);
        let mut m = DMatrix::<f64>::zeros(n, 3);
        for (i, row) in rows.iter().enumerate() {
            m.set_row(i, row);
        }
        let svd = m.svd(false, true);
        let Some(v_t) = svd.v_t else {
            return Subspace::zero();
        };
        let sigma_max = svd.singular_values.max();
        if sigma_max == 0.0 {
            return Subspace::full();
        }
        let mut out = Subspace::zero();
        for (i, &sigma) in svd.singular_values.iter().enumerate() {
            if sigma <= tolerance * sigma_max {
                out.push(Vector3::new(v_t[(i, 0)], v_t[(i, 1)], v_t[(i, 2)]));
            }
        }
        out
    }

    /// The span of `vectors` (any number).
    pub fn span(vectors: &[Vector3<f64>], tolerance: f64) -> Self {
        if vectors.is_empty() {
            return Subspace::zero();
        }
        let n = vectors.len().max(3);
        let mut m = DMatrix::<f64>::zeros(3, n);
        for (i, v) in vectors.iter().enumerate() {
            m.set_column(i, v);
        }
        let svd = m.svd(true, false);
        let Some(u) = svd.u else {
            return Subspace::zero();
        };
        let sigma_max = svd.singular_values.max();
        if sigma_max == 0.0 {
            return Subspace::zero();
        }
        let mut out = Subspace::zero();
        for (i, &sigma) in svd.singular_values.iter().enumerate() {
            if sigma > tolerance * sigma_max && i < u.ncols() {
                out.push(Vector3::new(u[(0, i)], u[(1, i)], u[(2, i)]));
            }
        }
        out
    }

    /// The orthogonal complement (S = ker(S̄ᵀ) is the complement of S̄, SPEC §3).
    pub fn complement(&self) -> Self {
        let rows: Vec<RowVector3<f64>> = self.basis().iter().map(|b| b.transpose()).collect();
        // The basis is orthonormal, so its singular values are all 1: any tolerance below 1 works.
        Subspace::kernel(&rows, 0.5)
    }

    /// The intersection with `other`: the kernel of the stacked complements (SVD null-space
    /// method, SPEC §5). Symmetric in its arguments.
    pub fn intersection(&self, other: &Subspace, tolerance: f64) -> Self {
        Subspace::intersection_of(&[*self, *other], tolerance)
    }

    /// The intersection of all `spaces` (R³ for none).
    pub fn intersection_of(spaces: &[Subspace], tolerance: f64) -> Self {
        let rows: Vec<RowVector3<f64>> = spaces
            .iter()
            .flat_map(|s| s.complement().basis().iter().map(|b| b.transpose()).collect::<Vec<_>>())
            .collect();
        Subspace::kernel(&rows, tolerance)
    }

    /// The image of this subspace under the linear map `map`, re-orthonormalised.
    pub fn mapped(&self, map: &Matrix3<f64>, tolerance: f64) -> Self {
        let images: Vec<Vector3<f64>> = self.basis().iter().map(|b| map * b).collect();
        Subspace::span(&images, tolerance)
    }

    /// Orthogonal projection of `v` onto the subspace. Does not allocate.
    pub fn project(&self, v: &Vector3<f64>) -> Vector3<f64> {
        self.basis().iter().fold(Vector3::zeros(), |acc, b| acc + b * b.dot(v))
    }

    /// Whether `v` lies in the subspace: rank([B, v]) = rank(B), decided as
    /// |v − P·v| ≤ tolerance·|v| (SPEC §3). The zero vector lies in every subspace.
    /// Does not allocate.
    pub fn contains(&self, v: &Vector3<f64>, tolerance: f64) -> bool {
        let residual = v - self.project(v);
        residual.norm() <= tolerance * v.norm()
    }

    /// The orthogonal projector onto the subspace (3×3).
    pub fn projector(&self) -> Matrix3<f64> {
        self.basis().iter().fold(Matrix3::zeros(), |acc, b| acc + b * b.transpose())
    }

    /// Whether both subspaces are the same (projectors agree within `tolerance`).
    pub fn same_as(&self, other: &Subspace, tolerance: f64) -> bool {
        self.dim == other.dim && (self.projector() - other.projector()).norm() <= tolerance
    }

    fn push(&mut self, v: Vector3<f64>) {
        if self.dim < 3 {
            self.basis[self.dim] = v;
            self.dim += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TOL: f64 = DEFAULT_TOLERANCE;

    #[test]
    fn kernel_of_nothing_is_everything() {
        assert_eq!(Subspace::kernel(&[], TOL).dim(), 3);
        assert_eq!(Subspace::kernel(&[RowVector3::zeros()], TOL).dim(), 3);
    }

    #[test]
    fn kernel_of_one_row_is_a_plane() {
        let k = Subspace::kernel(&[RowVector3::new(0.0, 0.0, 1.0)], TOL);
        assert_eq!(k.dim(), 2);
        assert!(k.contains(&Vector3::new(1.0, 2.0, 0.0), TOL));
        assert!(!k.contains(&Vector3::new(0.0, 0.0, 1.0), TOL));
    }

    #[test]
    fn rank_decision_is_relative() {
        // A row that is almost, but not within tolerance, a multiple of the first.
        let rows = [RowVector3::new(1e3, 0.0, 0.0), RowVector3::new(1e3, 1e-5, 0.0)];
        assert_eq!(Subspace::kernel(&rows, TOL).dim(), 2);
        let rows = [RowVector3::new(1e3, 0.0, 0.0), RowVector3::new(1e3, 1e-1, 0.0)];
        assert_eq!(Subspace::kernel(&rows, TOL).dim(), 1);
    }

    #[test]
    fn complement_and_intersection() {
        let xy = Subspace::span(&[Vector3::x(), Vector3::y()], TOL);
        let yz = Subspace::span(&[Vector3::y(), Vector3::z()], TOL);
        assert_eq!(xy.complement().dim(), 1);
        assert!(xy.complement().contains(&Vector3::z(), TOL));
        let i = xy.intersection(&yz, TOL);
        assert_eq!(i.dim(), 1);
        assert!(i.contains(&Vector3::y(), TOL));
        assert_eq!(xy.intersection(&Subspace::zero(), TOL).dim(), 0);
        assert!(xy.intersection(&Subspace::full(), TOL).same_as(&xy, 1e-9));
        assert_eq!(Subspace::zero().complement().dim(), 3);
        assert_eq!(Subspace::full().complement().dim(), 0);
    }

    #[test]
    fn mapping_keeps_dimension_for_invertible_maps() {
        let xy = Subspace::span(&[Vector3::x(), Vector3::y()], TOL);
        let m = Matrix3::new(1.0, 0.0, 0.5, 0.0, 1.0, -0.2, 0.0, 0.0, 1.0);
        let image = xy.mapped(&m, TOL);
        assert!(image.same_as(&xy, 1e-9), "translations stay translations");
        let z = Subspace::span(&[Vector3::z()], TOL).mapped(&m, TOL);
        assert!(z.contains(&Vector3::new(0.5, -0.2, 1.0), TOL));
    }
}
