//! A robot's footprint for collision checks: a convex polygon in its robot frame Σ_R (m), and
//! the gap between two posed footprints.

use crate::twist::Pose2;
use crate::RobotModel;

/// Centre to corner of a cell's hexagon (m, SPEC §1).
pub const CELL_CIRCUMRADIUS: f64 = 0.150;

/// The most vertices a footprint keeps (a posed copy lives on the stack).
pub const MAX_VERTICES: usize = 64;

/// A convex footprint in Σ_R, counter-clockwise, with its circumradius about the frame origin.
#[derive(Debug, Clone, PartialEq)]
pub struct Footprint {
    vertices: Vec<[f64; 2]>,
    radius: f64,
    /// The largest circle about the frame origin inside it (m; 0 if the origin is outside).
    inner: f64,
}

/// A footprint placed at a pose: its vertices in the world frame.
#[derive(Debug, Clone, Copy)]
pub struct Posed {
    v: [[f64; 2]; MAX_VERTICES],
    n: usize,
    /// Centre (the pose's origin) and circumradius, for the broad phase.
    centre: [f64; 2],
    radius: f64,
    inner: f64,
}

impl Footprint {
    /// The convex hull of `points` (Σ_R, m). An error if fewer than three are not collinear, or
    /// the hull has more than [`MAX_VERTICES`] corners.
    pub fn hull(points: &[[f64; 2]]) -> Result<Footprint, String> {
        if !points.iter().all(|p| p[0].is_finite() && p[1].is_finite()) {
            return Err("footprint: every point must be finite".into());
        }
        // On a nanometre grid: corners that meet from different cells (cos and sin of their
        // angles differ in the last bits) are one point, and a straight edge stays straight.
        let mut p: Vec<[f64; 2]> =
            points.iter().map(|q| [(q[0] * 1e9).round() / 1e9, (q[1] * 1e9).round() / 1e9]).collect();
        p.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
        p.dedup();
        let cross =
            |o: [f64; 2], a: [f64; 2], b: [f64; 2]| (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]);
        let mut hull: Vec<[f64; 2]> = Vec::with_capacity(2 * p.len());
        for pass in 0..2 {
            let start = hull.len();
            let iter: Box<dyn Iterator<Item = &[f64; 2]>> =
                if pass == 0 { Box::new(p.iter()) } else { Box::new(p.iter().rev()) };
            for &q in iter {
                while hull.len() >= start + 2 && cross(hull[hull.len() - 2], hull[hull.len() - 1], q) <= 1e-12 {
                    hull.pop();
                }
                hull.push(q);
            }
            hull.pop();
        }
        if hull.len() < 3 {
            return Err("footprint: needs three points that are not on one line".into());
        }
        if hull.len() > MAX_VERTICES {
            return Err(format!("footprint: {} corners, at most {MAX_VERTICES}", hull.len()));
        }
        let radius = hull.iter().map(|v| v[0].hypot(v[1])).fold(0.0, f64::max);
        // Counter-clockwise: the origin is inside where it is left of every edge.
        let inner = (0..hull.len())
            .map(|i| {
                let (p, q) = (hull[i], hull[(i + 1) % hull.len()]);
                cross(p, q, [0.0, 0.0]) / (q[0] - p[0]).hypot(q[1] - p[1])
            })
            .fold(f64::INFINITY, f64::min)
            .max(0.0);
        Ok(Footprint { vertices: hull, radius, inner })
    }

    /// The hexagon of a cell centred at (`x`, `y`) in Σ_R, corners at 30° + k·60° (its flat
    /// sides face the six neighbours at k·60°, 0.26 m away).
    pub fn hexagon_corners(x: f64, y: f64) -> [[f64; 2]; 6] {
        std::array::from_fn(|k| {
            let a = (30.0 + 60.0 * k as f64).to_radians();
            [x + CELL_CIRCUMRADIUS * a.cos(), y + CELL_CIRCUMRADIUS * a.sin()]
        })
    }

    /// The footprint of cells centred at `centres` (Σ_R): the convex hull of their hexagons.
    pub fn of_cells(centres: &[[f64; 2]]) -> Result<Footprint, String> {
        let corners: Vec<[f64; 2]> = centres.iter().flat_map(|c| Footprint::hexagon_corners(c[0], c[1])).collect();
        Footprint::hull(&corners)
    }

    /// A model's footprint: the hull of its `footprint` where it has one (a model file's, or
    /// every cell's hexagon for a robot given by its contact tables), else of its wheel cells'
    /// hexagons (a wheel's steering axis is its cell's centre; corners at 30° + k·60° in Σ_R,
    /// the orientation of the example models' cells).
    pub fn of_model(model: &RobotModel) -> Result<Footprint, String> {
        let footprint = match &model.footprint {
            Some(points) => Footprint::hull(points),
            None => Footprint::of_cells(&model.wheels.iter().map(|w| [w.x, w.y]).collect::<Vec<_>>()),
        };
        footprint.map_err(|e| format!("robot '{}': {e}", model.name))
    }

    /// The corners, counter-clockwise (Σ_R, m).
    pub fn vertices(&self) -> &[[f64; 2]] {
        &self.vertices
    }

    /// The largest distance of a corner from the frame origin (m).
    pub fn radius(&self) -> f64 {
        self.radius
    }

    /// The largest circle about the frame origin inside the footprint (m; 0 if the origin is
    /// outside it).
    pub fn inner(&self) -> f64 {
        self.inner
    }

    /// The footprint at `pose` (Σ_I).
    pub fn at(&self, pose: Pose2) -> Posed {
        let (s, c) = pose.theta.sin_cos();
        let mut v = [[0.0; 2]; MAX_VERTICES];
        for (o, p) in v.iter_mut().zip(&self.vertices) {
            *o = [pose.x + c * p[0] - s * p[1], pose.y + s * p[0] + c * p[1]];
        }
        Posed { v, n: self.vertices.len(), centre: [pose.x, pose.y], radius: self.radius, inner: self.inner }
    }
}

impl Posed {
    fn corners(&self) -> &[[f64; 2]] {
        &self.v[..self.n]
    }

    /// Where the footprint's frame origin is (Σ_I, m).
    pub fn centre(&self) -> [f64; 2] {
        self.centre
    }

    /// A lower bound of the gap to `other` (m, from the circumcircles; negative when they
    /// overlap), cheap.
    pub fn gap_lower_bound(&self, other: &Posed) -> f64 {
        let d = (self.centre[0] - other.centre[0]).hypot(self.centre[1] - other.centre[1]);
        d - self.radius - other.radius
    }

    /// Whether the two circumcircles come within `within` (m) of each other: if not, the
    /// footprints do not either. Cheap.
    pub fn may_be_within(&self, other: &Posed, within: f64) -> bool {
        let (dx, dy) = (self.centre[0] - other.centre[0], self.centre[1] - other.centre[1]);
        let reach = within + self.radius + other.radius;
        dx * dx + dy * dy < reach * reach
    }

    /// Whether the largest circles about the two origins inside the footprints come within
    /// `within` (m) of each other: if so, the footprints do too. Cheap.
    pub fn surely_within(&self, other: &Posed, within: f64) -> bool {
        let (dx, dy) = (self.centre[0] - other.centre[0], self.centre[1] - other.centre[1]);
        let reach = within + self.inner + other.inner;
        self.inner + other.inner > 0.0 && dx * dx + dy * dy < reach * reach
    }

    /// Whether the gap to `other` is less than `within` (m, positive): as [`Posed::gap`] `<
    /// within`, faster (an edge normal that separates them by `within` answers no at once, a
    /// corner within `within` of an edge yes).
    pub fn within(&self, other: &Posed, within: f64) -> bool {
        for (a, b) in [(self, other), (other, self)] {
            let pa = a.corners();
            for i in 0..pa.len() {
                let (p, q) = (pa[i], pa[(i + 1) % pa.len()]);
                let (nx, ny) = (q[1] - p[1], p[0] - q[0]);
                let len = nx.hypot(ny);
                if len <= 0.0 {
                    continue;
                }
                let nearest =
                    b.corners().iter().map(|v| (v[0] - p[0]) * nx + (v[1] - p[1]) * ny).fold(f64::INFINITY, f64::min);
                if nearest >= within * len {
                    return false;
                }
            }
        }
        let w2 = within * within;
        for (a, b) in [(self, other), (other, self)] {
            let pa = a.corners();
            for i in 0..pa.len() {
                let (p, q) = (pa[i], pa[(i + 1) % pa.len()]);
                if b.corners().iter().any(|&x| point_segment_squared(x, p, q) < w2) {
                    return true;
                }
            }
        }
        separated(self.corners(), other.corners()).is_none()
    }

    /// The gap to `other` (m): 0 where they touch or overlap, else the least distance between
    /// their boundaries.
    pub fn gap(&self, other: &Posed) -> f64 {
        if separated(self.corners(), other.corners()).is_none() {
            return 0.0;
        }
        let mut best = f64::INFINITY;
        for (a, b) in [(self, other), (other, self)] {
            let pa = a.corners();
            for i in 0..pa.len() {
                let (p, q) = (pa[i], pa[(i + 1) % pa.len()]);
                for &x in b.corners() {
                    best = best.min(point_segment_squared(x, p, q));
                }
            }
        }
        best.sqrt()
    }
}

/// Some axis (an edge normal of either polygon) along which the two convex polygons do not
/// overlap, or `None` if they intersect.
fn separated(a: &[[f64; 2]], b: &[[f64; 2]]) -> Option<[f64; 2]> {
    for poly in [a, b] {
        for i in 0..poly.len() {
            let (p, q) = (poly[i], poly[(i + 1) % poly.len()]);
            let axis = [q[1] - p[1], p[0] - q[0]];
            let project = |pts: &[[f64; 2]]| {
                pts.iter()
                    .map(|v| v[0] * axis[0] + v[1] * axis[1])
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| (lo.min(x), hi.max(x)))
            };
            let (a0, a1) = project(a);
            let (b0, b1) = project(b);
            if a1 < b0 || b1 < a0 {
                return Some(axis);
            }
        }
    }
    None
}

fn point_segment_squared(x: [f64; 2], p: [f64; 2], q: [f64; 2]) -> f64 {
    let d = [q[0] - p[0], q[1] - p[1]];
    let len2 = d[0] * d[0] + d[1] * d[1];
    let u = if len2 > 0.0 { (((x[0] - p[0]) * d[0] + (x[1] - p[1]) * d[1]) / len2).clamp(0.0, 1.0) } else { 0.0 };
    let (ex, ey) = (x[0] - p[0] - u * d[0], x[1] - p[1] - u * d[1]);
    ex * ex + ey * ey
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_cell_is_its_hexagon() {
        let f = Footprint::of_cells(&[[0.0, 0.0]]).expect("hexagon");
        assert_eq!(f.vertices().len(), 6);
        assert!((f.radius() - CELL_CIRCUMRADIUS).abs() < 1e-9);
        assert!((f.inner - CELL_CIRCUMRADIUS * 3f64.sqrt() / 2.0).abs() < 1e-9, "{}", f.inner);
        // Two neighbours 0.26 m apart touch along a flat side (flat to flat: 0.15·√3 ≈ 0.2598 m).
        let a = f.at(Pose2::new(0.0, 0.0, 0.0));
        let b = f.at(Pose2::new(0.26, 0.0, 0.0));
        assert!(a.gap(&b) < 1e-3, "{}", a.gap(&b));
        let c = f.at(Pose2::new(1.26, 0.0, 0.0));
        assert!((a.gap(&c) - (1.26 - 2.0 * 0.15 * 3f64.sqrt() / 2.0)).abs() < 1e-9, "{}", a.gap(&c));
        assert!(a.gap_lower_bound(&c) <= a.gap(&c));
        assert!(a.may_be_within(&c, a.gap(&c) + 1e-9) && !a.may_be_within(&c, a.gap_lower_bound(&c) - 1e-9));
    }

    #[test]
    fn overlapping_and_turned_footprints() {
        let f = Footprint::of_cells(&[[0.0, 0.0], [0.26, 0.0], [0.13, 0.225]]).expect("three cells");
        let a = f.at(Pose2::new(0.0, 0.0, 0.0));
        assert_eq!(a.gap(&f.at(Pose2::new(0.1, 0.05, 1.0))), 0.0);
        let far = f.at(Pose2::new(3.0, 0.0, 2.0));
        assert!(a.gap(&far) > 2.0 && a.gap(&far) < 3.0);
        // `within` agrees with `gap` everywhere around.
        for k in 0..400 {
            let (r, phi, theta) = (0.3 + 0.002 * k as f64, 0.37 * k as f64, 0.11 * k as f64);
            let b = f.at(Pose2::new(r * phi.cos(), r * phi.sin(), theta));
            for w in [0.01, 0.05, 0.1, 0.2] {
                assert_eq!(a.within(&b, w), a.gap(&b) < w, "r {r} phi {phi} w {w}: gap {}", a.gap(&b));
            }
        }
        assert!(Footprint::hull(&[[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]).is_err());
    }
}
