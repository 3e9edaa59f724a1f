//! Robots that join (issue 21, SPEC §4): where the cells of robots placed as a fleet puts them
//! come into contact, the joined robot is one set of contact tables, and the geometry protocol
//! run on them must find the robot the fleet file describes. [`joined`] places every robot's
//! cells (each robot's own protocol gives their positions and orientations in its Σ_R), finds
//! the new contacts (cells of two robots one pitch apart, a side of each facing the other), and
//! [`check`] runs the protocol on the merged tables and compares the joined model's wheels with
//! the fleet's, after the best rigid fit of one frame onto the other.

use super::agent::model_of;
use super::table::CellsFile;
use super::wave::solve;
use super::{Side, CELL_PITCH};
use crate::model::RobotModel;
use crate::twist::{wrap_angle, Pose2};
use std::collections::BTreeMap;

/// How far from one pitch apart two cells of different robots may be to count as docked (m).
pub const CONTACT_TOLERANCE: f64 = 0.002;
/// How far a side may be turned from facing its neighbour (rad).
const FACING_TOLERANCE: f64 = 0.02;
/// The largest distance of a joined wheel from where the fleet puts it for the two to agree (m).
pub const AGREEMENT_TOLERANCE: f64 = 0.001;

/// The cells of robots placed as a fleet, merged into one robot.
#[derive(Debug, Clone)]
pub struct Joined {
    /// The merged contact tables (the first robot's master and cockpit cells lead).
    pub file: CellsFile,
    /// The new contacts: (cell, side, cell, side), each once.
    pub contacts: Vec<(u32, Side, u32, Side)>,
}

/// What the protocol finds for the joined robot against the fleet.
#[derive(Debug, Clone, PartialEq)]
pub struct Agreement {
    /// New cell contacts at the join.
    pub contacts: usize,
    /// The largest distance of a wheel of the joined model from where the fleet puts it, after
    /// the best rigid fit (m).
    pub wheel_error_max_m: f64,
}

/// Merges the cells of `robots` (their tables and their poses in Σ_R,m; the first is the
/// master robot) into one robot: every cell placed by its robot's protocol, every pair of cells
/// of two robots one pitch apart docked on the sides that face each other. Errors name the
/// cells: ids used twice, cells that overlap, sides that do not face, a side docked twice.
pub fn joined(robots: &[(&CellsFile, Pose2)]) -> Result<Joined, String> {
    // Every cell: robot index, position and frame orientation in Σ_R,m.
    let mut placed: BTreeMap<u32, (usize, f64, f64, f64)> = BTreeMap::new();
    for (r, (file, pose)) in robots.iter().enumerate() {
        let outcome = solve(file).map_err(|e| format!("robot '{}': {e}", file.name))?;
        for v in &outcome.cells {
            let at = pose.compose(Pose2::new(v.robot_xy.0, v.robot_xy.1, v.robot_orientation));
            if let Some((other, ..)) = placed.insert(v.id, (r, at.x, at.y, at.theta)) {
                return Err(format!(
                    "cell {} is in robot '{}' and robot '{}': cell ids must be unique in a fleet that joins",
                    v.id, robots[other].0.name, file.name
                ));
            }
        }
    }
    let mut cells: Vec<_> = robots.iter().flat_map(|(f, _)| f.cells.iter().cloned()).collect();
    // The first robot's master cell leads. Its cockpit gives x_R, unless it lies at the joined
    // robot's centre: then the first of its cells that does not (the frame is fitted anyway).
    let n = placed.len().max(1) as f64;
    let centre = placed.values().fold((0.0, 0.0), |c, p| (c.0 + p.1 / n, c.1 + p.2 / n));
    let off_centre = |id: u32| placed.get(&id).is_some_and(|p| (p.1 - centre.0).hypot(p.2 - centre.1) > 1e-3);
    let first = robots.first().ok_or("no robots")?.0;
    let cockpit = first
        .cells
        .iter()
        .find(|c| c.cockpit && off_centre(c.id))
        .or_else(|| first.cells.iter().find(|c| off_centre(c.id)))
        .map(|c| c.id);
    for (i, c) in cells.iter_mut().enumerate() {
        c.master &= i < first.cells.len();
        c.cockpit = Some(c.id) == cockpit;
    }
    let side_facing = |psi: f64, towards: f64| {
        Side::ALL.into_iter().find(|s| wrap_angle(psi + s.angle() - towards).abs() < FACING_TOLERANCE)
    };
    let ids: Vec<u32> = placed.keys().copied().collect();
    let mut contacts = Vec::new();
    for (n, &a) in ids.iter().enumerate() {
        for &b in &ids[n + 1..] {
            let (ra, xa, ya, pa) = placed[&a];
            let (rb, xb, yb, pb) = placed[&b];
            if ra == rb {
                continue;
            }
            let d = (xb - xa).hypot(yb - ya);
            if d < CELL_PITCH - CONTACT_TOLERANCE {
                return Err(format!("cells {a} and {b} overlap at the join: their centres are {:.3} m apart", d));
            }
            if d > CELL_PITCH + CONTACT_TOLERANCE {
                continue;
            }
            let towards = (yb - ya).atan2(xb - xa);
            let (Some(s), Some(t)) = (side_facing(pa, towards), side_facing(pb, towards + std::f64::consts::PI)) else {
                return Err(format!("cells {a} and {b} touch at the join, but no sides of theirs face each other"));
            };
            contacts.push((a, s, b, t));
        }
    }
    for &(a, s, b, t) in &contacts {
        for (id, side, other, other_side) in [(a, s, b, t), (b, t, a, s)] {
            let Some(cell) = cells.iter_mut().find(|c| c.id == id) else { continue };
            if let Some((was, _)) = cell.contacts.insert(side, (other, other_side)) {
                return Err(format!("cell {id}'s side {} touches cell {was} and cell {other}", side.name()));
            }
        }
    }
    let file = CellsFile { name: format!("{} joined", first.name), cells, drive: first.drive, limits: first.limits };
    file.validate()?;
    Ok(Joined { file, contacts })
}

/// Runs the protocol on the joined cells of `robots` (as in [`joined`]) and compares its
/// model's wheels with `formation`'s: the fleet's wheels, each robot's model placed at its pose
/// (`robots[i].1` with `models[i]`). Matched by wheel id; compared after the best rigid fit of
/// the joined frame onto Σ_R,m.
pub fn check(robots: &[(&CellsFile, Pose2)], models: &[&RobotModel]) -> Result<Agreement, String> {
    let joined = joined(robots)?;
    let model = model_of(&joined.file).map_err(|e| format!("the joined cells: {e}"))?;
    let mut fleet: BTreeMap<u32, (f64, f64)> = BTreeMap::new();
    for ((_, pose), m) in robots.iter().zip(models) {
        for w in &m.wheels {
            let at = pose.compose(Pose2::new(w.x, w.y, 0.0));
            fleet.insert(w.id, (at.x, at.y));
        }
    }
    if model.wheels.len() != fleet.len() {
        return Err(format!("the joined cells have {} wheels, the fleet's robots {}", model.wheels.len(), fleet.len()));
    }
    let mut pairs = Vec::with_capacity(fleet.len());
    for w in &model.wheels {
        let Some(&to) = fleet.get(&w.id) else {
            return Err(format!("the joined cells have wheel {}, which no robot of the fleet has", w.id));
        };
        pairs.push(((w.x, w.y), to));
    }
    let fit = rigid_fit(&pairs);
    let wheel_error_max_m = pairs
        .iter()
        .map(|&((x, y), (u, v))| {
            let p = fit.compose(Pose2::new(x, y, 0.0));
            (p.x - u).hypot(p.y - v)
        })
        .fold(0.0, f64::max);
    Ok(Agreement { contacts: joined.contacts.len(), wheel_error_max_m })
}

/// A point (m) and the point it should map to.
type PointPair = ((f64, f64), (f64, f64));

/// The rigid motion that best maps the first points of `pairs` onto the second (least squares,
/// 2D Kabsch).
fn rigid_fit(pairs: &[PointPair]) -> Pose2 {
    let n = pairs.len().max(1) as f64;
    let (mut ax, mut ay, mut bx, mut by) = (0.0, 0.0, 0.0, 0.0);
    for &((x, y), (u, v)) in pairs {
        (ax, ay, bx, by) = (ax + x, ay + y, bx + u, by + v);
    }
    let (ax, ay, bx, by) = (ax / n, ay / n, bx / n, by / n);
    let (mut sin, mut cos) = (0.0, 0.0);
    for &((x, y), (u, v)) in pairs {
        let (p, q, r, s) = (x - ax, y - ay, u - bx, v - by);
        cos += p * r + q * s;
        sin += p * s - q * r;
    }
    let theta = if sin == 0.0 && cos == 0.0 { 0.0 } else { sin.atan2(cos) };
    let (s, c) = theta.sin_cos();
    Pose2::new(bx - (c * ax - s * ay), by - (s * ax + c * ay), theta)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::agent::model_of;

    fn cells(name: &str) -> CellsFile {
        let path = format!("{}/../deploy/cells/{name}", env!("CARGO_MANIFEST_DIR"));
        let text = std::fs::read_to_string(&path).unwrap_or_default();
        CellsFile::from_toml_str(&text, &path).unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn the_pair_of_cells_joins_into_the_robot_its_fleet_file_describes() {
        let (master, slave) = (cells("spec4.toml"), cells("robot2.toml"));
        let (mm, sm) =
            (model_of(&master).unwrap_or_else(|e| panic!("{e}")), model_of(&slave).unwrap_or_else(|e| panic!("{e}")));
        // pair-cells.toml's poses: the slave's cpu cell docks in front of the master's cockpit.
        let robots =
            [(&master, Pose2::new(-0.26, 0.0, 0.0)), (&slave, Pose2::new(0.346667, 0.0, std::f64::consts::PI))];
        let a = check(&robots, &[&mm, &sm]).unwrap_or_else(|e| panic!("{e}"));
        assert!(a.contacts >= 1, "{a:?}");
        assert!(a.wheel_error_max_m < AGREEMENT_TOLERANCE, "{a:?}");
        // Pushed 1 cm closer, the cells overlap; 5 cm farther, none touch; turned by 10°, no
        // sides face each other.
        let closer =
            [(&master, Pose2::new(-0.26, 0.0, 0.0)), (&slave, Pose2::new(0.336667, 0.0, std::f64::consts::PI))];
        assert!(check(&closer, &[&mm, &sm]).err().unwrap_or_default().contains("overlap"));
        let apart = [(&master, Pose2::new(-0.26, 0.0, 0.0)), (&slave, Pose2::new(0.396667, 0.0, std::f64::consts::PI))];
        let why = check(&apart, &[&mm, &sm]).err().unwrap_or_default();
        assert!(why.contains("not connected"), "two robots that do not touch are not one: {why}");
        let turned =
            [(&master, Pose2::new(-0.26, 0.0, 0.0)), (&slave, Pose2::new(0.346667, 0.0, std::f64::consts::PI + 0.17))];
        let why = check(&turned, &[&mm, &sm]).err().unwrap_or_default();
        assert!(why.contains("no sides") || why.contains("overlap"), "{why}");
    }

    #[test]
    fn a_rigid_fit_finds_the_motion_between_two_frames() {
        let motion = Pose2::new(0.3, -0.2, 0.7);
        let points = [(0.0, 0.0), (1.0, 0.0), (0.0, 2.0), (-1.0, 0.5)];
        let pairs: Vec<_> = points
            .iter()
            .map(|&(x, y)| {
                let p = motion.compose(Pose2::new(x, y, 0.0));
                ((x, y), (p.x, p.y))
            })
            .collect();
        let fit = rigid_fit(&pairs);
        assert!(
            (fit.x - 0.3).abs() < 1e-12 && (fit.y + 0.2).abs() < 1e-12 && (fit.theta - 0.7).abs() < 1e-12,
            "{fit:?}"
        );
    }
}
