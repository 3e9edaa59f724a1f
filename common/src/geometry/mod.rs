//! Geometry from contact tables (SPEC §4): hexagonal cells, their sides and the rotation between
//! docked neighbours, contact tables from TOML with validation, and (in [`agent`]) the per-cell
//! algorithm that lets every cell find every other cell's position.
//!
//! Cell centres lie on a triangular lattice with neighbour distance 0.26 m, and docked frames
//! differ by multiples of 60°, so positions are exact integer lattice coordinates
//! `a·u + b·v` with u = 0.26·(cos 30°, sin 30°) (side a) and v = 0.26·(0, 1) (side b): no
//! rounding, and "two cells at one place" or "a cycle that disagrees" are exact decisions.

pub mod agent;
pub mod join;
pub mod protocol;
pub mod shapes;
pub mod table;
pub mod wave;

use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Distance between the centres of docked cells (m).
pub const CELL_PITCH: f64 = 0.26;

/// A side of a hexagonal cell, a–f counter-clockwise, facing 30°, 90°, 150°, −150°, −90°, −30°.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub enum Side {
    /// Facing 30°.
    A,
    /// Facing 90°.
    B,
    /// Facing 150°.
    C,
    /// Facing −150°.
    D,
    /// Facing −90°.
    E,
    /// Facing −30°.
    F,
}

impl Side {
    /// All sides in order.
    pub const ALL: [Side; 6] = [Side::A, Side::B, Side::C, Side::D, Side::E, Side::F];

    /// The side named by one letter `a`–`f`.
    pub fn from_name(name: &str) -> Option<Side> {
        Some(match name {
            "a" => Side::A,
            "b" => Side::B,
            "c" => Side::C,
            "d" => Side::D,
            "e" => Side::E,
            "f" => Side::F,
            _ => return None,
        })
    }

    /// The side's letter.
    pub fn name(self) -> &'static str {
        ["a", "b", "c", "d", "e", "f"][self.index()]
    }

    /// 0 for a … 5 for f.
    pub fn index(self) -> usize {
        self as usize
    }

    /// Direction φ(s) the side faces (rad).
    pub fn angle(self) -> f64 {
        (30.0 + 60.0 * self.index() as f64).to_radians()
    }

    /// The lattice offset d_s of a neighbour docked on this side.
    pub fn offset(self) -> Lattice {
        [
            Lattice::new(1, 0),
            Lattice::new(0, 1),
            Lattice::new(-1, 1),
            Lattice::new(-1, 0),
            Lattice::new(0, -1),
            Lattice::new(1, -1),
        ][self.index()]
    }
}

/// Cartesian coordinates (m) of a·u + b·v with real coefficients (a point between lattice
/// points, such as p0).
pub fn lattice_xy(a: f64, b: f64) -> (f64, f64) {
    let (ux, uy) = (CELL_PITCH * (PI / 6.0).cos(), CELL_PITCH * 0.5);
    (a * ux, a * uy + b * CELL_PITCH)
}

/// The rotation Θ(s, t) = π + φ(s) − φ(t) of the frame of a neighbour whose side `t` touches
/// side `s` of this cell, in sixths of a turn (0 to 5).
pub fn relative_rotation(s: Side, t: Side) -> u8 {
    // π + (30 + 60 s) − (30 + 60 t) degrees = 60·(3 + s − t).
    ((3 + s.index() as i32 - t.index() as i32).rem_euclid(6)) as u8
}

/// A lattice point a·u + b·v (u: side a direction, v: side b direction, both 0.26 m long).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct Lattice {
    /// Coefficient of u.
    pub a: i32,
    /// Coefficient of v.
    pub b: i32,
}

impl Lattice {
    /// The origin.
    pub const ORIGIN: Lattice = Lattice { a: 0, b: 0 };

    /// The point a·u + b·v.
    pub const fn new(a: i32, b: i32) -> Self {
        Lattice { a, b }
    }

    /// Rotated by `sixths` × 60° about the origin.
    pub fn rotated(self, sixths: u8) -> Lattice {
        let mut p = self;
        for _ in 0..sixths % 6 {
            // u → v, v → v − u
            p = Lattice::new(-p.b, p.a + p.b);
        }
        p
    }

    /// Sum.
    pub fn plus(self, o: Lattice) -> Lattice {
        Lattice::new(self.a + o.a, self.b + o.b)
    }

    /// Cartesian coordinates (m).
    pub fn to_xy(self) -> (f64, f64) {
        lattice_xy(self.a as f64, self.b as f64)
    }

    /// Converts a point known in the frame of the neighbour on side `s` (touching with its side
    /// `t`) into this cell's frame: p_i = d_s + R(Θ(s, t))·p_j.
    pub fn from_neighbour(self, s: Side, t: Side) -> Lattice {
        s.offset().plus(self.rotated(relative_rotation(s, t)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn theta_matches_the_old_table() {
        // a–d gives 0, a–c gives 60° (SPEC §4).
        assert_eq!(relative_rotation(Side::A, Side::D), 0);
        assert_eq!(relative_rotation(Side::A, Side::C), 1);
        // The worked example: cell 2 on side b touching with a is rotated by 240°.
        assert_eq!(relative_rotation(Side::B, Side::A), 4);
        for s in Side::ALL {
            for t in Side::ALL {
                let theta = PI + s.angle() - t.angle();
                let sixths = (theta / (PI / 3.0)).round().rem_euclid(6.0) as u8;
                assert_eq!(relative_rotation(s, t), sixths);
            }
        }
    }

    #[test]
    fn offsets_and_rotations_are_exact() {
        for s in Side::ALL {
            let (x, y) = s.offset().to_xy();
            assert!((x - CELL_PITCH * s.angle().cos()).abs() < 1e-12);
            assert!((y - CELL_PITCH * s.angle().sin()).abs() < 1e-12);
            // Rotating a side's offset by 60° gives the next side's.
            let next = Side::ALL[(s.index() + 1) % 6];
            assert_eq!(s.offset().rotated(1), next.offset());
        }
        assert_eq!(Lattice::new(2, -1).rotated(6), Lattice::new(2, -1));
    }

    #[test]
    fn neighbour_conversion_of_the_worked_example() {
        // p0 (cell 1's centre) seen from cell 2: cell 1 lies on cell 2's side a, touching with b.
        let (x, y) = Lattice::ORIGIN.from_neighbour(Side::A, Side::B).to_xy();
        assert!((x - 0.2252).abs() < 1e-4 && (y - 0.13).abs() < 1e-12);
    }
}
