//! A robot's model as URDF, for `robot_description` and `mprd-host model ROBOT.toml --urdf`,
//! and a fleet's [`FleetDescription`] (its robots' URDFs, poses and wheels) for viewers.
//!
//! Links and joints (names without a prefix; a consumer prefixes them, as robot_state_publisher's
//! `frame_prefix` does, and mprd's own transforms use `<robot>/…`):
//! - `base_link`: Σ_R on the ground, x forward, z up. Each cell is a hexagonal prism (centre to
//!   edge 0.130 m, 0.26 m across flats, SPEC §1), the union of three boxes 0.26 × 0.15 m turned
//!   by 0°, 60° and 120°, with its flats facing the lattice's neighbour directions (0°, 60°, …).
//! - per wheel `<id>`: the joint `wheel<id>_steer` (about z at the steering axis (x, y); revolute
//!   within the model's steering range, continuous for endless steering) to `wheel<id>_steer_link`
//!   (the steering cage), and the continuous joint `wheel<id>_drive` (about the cage's y axis, so
//!   that a positive ω rolls the wheel along the cage's x) to `wheel<id>_link`, a cylinder of the
//!   wheel's radius. The joint names are the ones `joint_states` carries.

use crate::fleet::{Fleet, FleetRobot};
use crate::messages::{FleetDescription, RobotDescription, WheelDescription};
use crate::model::{RobotModel, WheelKind};
use std::fmt::Write;

/// Centre to edge of a cell (m), SPEC §1.
const CELL_APOTHEM_M: f64 = 0.130;
/// Edge length of a cell (m), which is also its centre-to-corner distance: 0.150 m.
pub const CELL_EDGE_M: f64 = 0.150;
/// Thickness of a cell plate (m).
const CELL_THICKNESS_M: f64 = 0.04;
/// Width of a wheel (m).
const WHEEL_WIDTH_M: f64 = 0.04;

/// Characters XML attribute values cannot hold as they are.
fn escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;").replace('\'', "&apos;")
}

/// The URDF of `model` whose cells stand at `cells` (centres in Σ_R, m): the robot's cells if
/// known (a robot given by its contact tables), else its wheel cells (a wheel sits at its cell's
/// centre).
pub fn urdf(model: &RobotModel, cells: &[(f64, f64)]) -> String {
    let wheel_cells: Vec<(f64, f64)> = model.wheels.iter().map(|w| (w.x, w.y)).collect();
    let cells = if cells.is_empty() { &wheel_cells[..] } else { cells };
    let radius = model.wheels.iter().map(|w| w.radius).fold(0.0, f64::max).max(0.01);
    // The cells' plates rest on the steering cages, above the wheels.
    let plate_z = 2.0 * radius + 0.03 + CELL_THICKNESS_M / 2.0;
    let mut u = String::new();
    let _ = writeln!(u, "<?xml version=\"1.0\"?>");
    let _ = writeln!(u, "<robot name=\"{}\">", escape(&model.name));
    let _ = writeln!(u, "  <material name=\"cell\"><color rgba=\"0.75 0.75 0.72 1\"/></material>");
    let _ = writeln!(u, "  <material name=\"cage\"><color rgba=\"0.9 0.45 0.1 1\"/></material>");
    let _ = writeln!(u, "  <material name=\"tyre\"><color rgba=\"0.1 0.1 0.1 1\"/></material>");
    let _ = writeln!(u, "  <link name=\"base_link\">");
    for (x, y) in cells {
        for k in 0..3 {
            let yaw = k as f64 * std::f64::consts::FRAC_PI_3;
            let _ = writeln!(
                u,
                "    <visual><origin xyz=\"{x} {y} {plate_z}\" rpy=\"0 0 {yaw}\"/><geometry><box size=\"{} {} {}\"/></geometry><material name=\"cell\"/></visual>",
                2.0 * CELL_APOTHEM_M,
                CELL_EDGE_M,
                CELL_THICKNESS_M
            );
        }
    }
    let _ = writeln!(u, "  </link>");
    for w in &model.wheels {
        let id = w.id;
        let (lower, upper) = model.limits.steer_range.unwrap_or((0.0, 0.0));
        let steer_kind = if model.limits.steer_range.is_some() { "revolute" } else { "continuous" };
        let cage_h = 0.03;
        let _ = writeln!(u, "  <link name=\"wheel{id}_steer_link\">");
        let _ = writeln!(
            u,
            "    <visual><origin xyz=\"0 0 {}\"/><geometry><box size=\"{} {} {cage_h}\"/></geometry><material name=\"cage\"/></visual>",
            2.0 * radius + cage_h / 2.0,
            1.6 * radius,
            WHEEL_WIDTH_M + 0.03
        );
        let _ = writeln!(u, "  </link>");
        let _ = writeln!(u, "  <link name=\"wheel{id}_link\">");
        if w.kind != WheelKind::Castor || w.radius > 0.0 {
            let _ = writeln!(
                u,
                "    <visual><origin rpy=\"1.5707963267948966 0 0\"/><geometry><cylinder radius=\"{}\" length=\"{WHEEL_WIDTH_M}\"/></geometry><material name=\"tyre\"/></visual>",
                w.radius.max(0.005)
            );
        }
        let _ = writeln!(u, "  </link>");
        let _ = writeln!(u, "  <joint name=\"wheel{id}_steer\" type=\"{steer_kind}\">");
        let _ = writeln!(u, "    <parent link=\"base_link\"/><child link=\"wheel{id}_steer_link\"/>");
        let _ = writeln!(u, "    <origin xyz=\"{} {} 0\"/><axis xyz=\"0 0 1\"/>", w.x, w.y);
        if steer_kind == "revolute" {
            let _ = writeln!(
                u,
                "    <limit lower=\"{lower}\" upper=\"{upper}\" velocity=\"{}\" effort=\"0\"/>",
                model.limits.steer_rate
            );
        }
        let _ = writeln!(u, "  </joint>");
        let _ = writeln!(u, "  <joint name=\"wheel{id}_drive\" type=\"continuous\">");
        let _ = writeln!(u, "    <parent link=\"wheel{id}_steer_link\"/><child link=\"wheel{id}_link\"/>");
        let _ = writeln!(u, "    <origin xyz=\"0 0 {}\"/><axis xyz=\"0 1 0\"/>", w.radius);
        let _ = writeln!(u, "  </joint>");
    }
    let _ = writeln!(u, "</robot>");
    u
}

/// The centres (m, in Σ_R) of a fleet robot's cells: every cell of a robot given by its
/// contact tables (where the geometry protocol puts them), else its wheel cells.
pub fn cell_centres(robot: &FleetRobot) -> Vec<(f64, f64)> {
    match robot.cells.as_ref().map(|c| crate::geometry::wave::solve(&c.file)) {
        Some(Ok(outcome)) => outcome.cells.iter().map(|c| c.robot_xy).collect(),
        _ => robot.model.wheels.iter().map(|w| (w.x, w.y)).collect(),
    }
}

/// The description of every robot of `fleet`.
pub fn describe(fleet: &Fleet) -> FleetDescription {
    FleetDescription {
        robots: fleet
            .robots
            .iter()
            .map(|r| {
                let cells = cell_centres(r);
                RobotDescription {
                    name: r.name.clone(),
                    pose: [r.pose.x, r.pose.y, r.pose.theta],
                    wheels: r
                        .model
                        .wheels
                        .iter()
                        .map(|w| WheelDescription { id: w.id, x: w.x, y: w.y, radius: w.radius })
                        .collect(),
                    urdf: urdf(&r.model, &cells),
                    cells: cells.iter().map(|&(x, y)| [x, y]).collect(),
                }
            })
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_wheel_has_its_two_joints_named_as_in_joint_states() {
        let text = "name = \"r&d\"\n[[wheel]]\nid = 2\nkind = \"steered\"\nx = 0.26\ny = 0.0\nradius = 0.05\n[[wheel]]\nid = 3\nkind = \"steered\"\nx = -0.13\ny = 0.2252\nradius = 0.05\n";
        let model = match crate::model::RobotModel::from_toml_str(text, "m.toml") {
            Ok(m) => m,
            Err(e) => panic!("{e}"),
        };
        let u = urdf(&model, &[]);
        assert!(u.contains("<robot name=\"r&amp;d\">"), "{u}");
        for id in [2, 3] {
            assert!(u.contains(&format!("<joint name=\"wheel{id}_steer\"")), "{u}");
            assert!(u.contains(&format!("<joint name=\"wheel{id}_drive\" type=\"continuous\">")), "{u}");
            assert!(u.contains(&format!("<child link=\"wheel{id}_link\"/>")), "{u}");
        }
        // Two wheel cells, three boxes each.
        assert_eq!(u.matches("<box size=\"0.26 0.15").count(), 6, "{u}");
        assert!(u.contains("<origin xyz=\"-0.13 0.2252 0\"/>"), "{u}");
    }
}
