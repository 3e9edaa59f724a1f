//! Fleet definitions: the robots of a formation, each with its model and the pose of its frame
//! Σ_R,i in the multi-robot frame Σ_R,m (SPEC §5). A fleet of one robot at [0, 0, 0] is the
//! single-robot case.
//!
//! ```toml
//! name = "pair"
//! [[robot]]
//! name = "master"
//! model = "robot3.toml"        # relative to the fleet file, or inline [[robot.wheel]] tables,
//!                              # or cells = "robot3-cells.toml": its contact tables (SPEC §4),
//!                              # the model then found by the geometry protocol
//! pose = [0.0, 0.39, 0.0]      # x (m), y (m), theta (rad) of Σ_R,i in Σ_R,m
//! ```
//!
//! This module does no I/O: the caller passes a loader that turns a `model` path into text.

use crate::geometry::agent::model_of;
use crate::geometry::table::CellsFile;
use crate::model::{build_model, DefinitionError, RawDrive, RawLimits, RawWheel, RobotModel, Source};
use crate::twist::Pose2;
use serde::Deserialize;
use toml::Spanned;

/// The most robots a fleet may have: every command fans out to each, and the master joins every
/// robot's state every cycle (README, "Limits").
pub const MAX_ROBOTS: usize = 64;

/// One robot of a fleet: its model and its pose in Σ_R,m.
#[derive(Debug, Clone, PartialEq)]
pub struct FleetRobot {
    /// Robot name, unique in the fleet.
    pub name: String,
    /// The robot's model (wheels in its own frame Σ_R,i).
    pub model: RobotModel,
    /// Pose (x m, y m, θ rad) of Σ_R,i in Σ_R,m: the shift parameters.
    pub pose: Pose2,
    /// The contact tables the model was found from, for a robot given by `cells = "…"`.
    pub cells: Option<RobotCells>,
}

/// A robot's contact tables (SPEC §4) as its fleet names them.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotCells {
    /// The tables.
    pub file: CellsFile,
    /// Where they came from (the loader's name for the file, e.g. its path).
    pub origin: String,
}

/// A validated fleet.
#[derive(Debug, Clone, PartialEq)]
pub struct Fleet {
    /// Fleet name.
    pub name: String,
    /// Robots, in file order; the first is the master.
    pub robots: Vec<FleetRobot>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRobot {
    name: Option<String>,
    model: Option<String>,
    cells: Option<String>,
    pose: Spanned<[f64; 3]>,
    drive: Option<Spanned<RawDrive>>,
    limits: Option<Spanned<RawLimits>>,
    wheel: Option<Vec<Spanned<RawWheel>>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFleet {
    name: String,
    #[serde(default)]
    robot: Vec<Spanned<RawRobot>>,
}

/// A model file's text, as handed back by the loader: (text, origin to name in errors).
pub type LoadedText = (String, String);

impl Fleet {
    /// `member` as a formation of its own: the one robot at the origin of Σ_R,m, so that
    /// ξ_m is that robot's own twist (how a robot on its own path is planned and checked).
    pub fn alone(member: &FleetRobot) -> Fleet {
        Fleet {
            name: format!("{} alone", member.name),
            robots: vec![FleetRobot { pose: Pose2::IDENTITY, ..member.clone() }],
        }
    }

    /// Every wheel whose steering is commanded, in Σ_R,m, with its robot's steering limits: what
    /// a path's speed profile must respect ([`crate::path::SteeringLimit`]).
    pub fn steering_limits(&self) -> Vec<crate::path::SteeringLimit> {
        self.robots
            .iter()
            .flat_map(|r| {
                r.model.wheels.iter().filter(|w| w.is_steerable()).map(move |w| {
                    let at = r.pose.compose(Pose2::new(w.x, w.y, 0.0));
                    crate::path::SteeringLimit {
                        x: at.x,
                        y: at.y,
                        rate: r.model.limits.steer_rate,
                        accel: r.model.limits.steer_accel,
                        speed: r.model.limits.wheel_speed * w.radius,
                    }
                })
            })
            .collect()
    }

    /// Parses and validates a fleet from TOML text. `origin` names the fleet in errors;
    /// `load` turns a robot's `model = "…"` path into that file's text and origin.
    pub fn from_toml_str(
        text: &str,
        origin: &str,
        load: &mut dyn FnMut(&str) -> Result<LoadedText, String>,
    ) -> Result<Fleet, DefinitionError> {
        let src = Source { origin, text };
        let raw: RawFleet = toml::from_str(text).map_err(|e| src.toml_error(&e))?;
        if raw.robot.is_empty() {
            return Err(src.error(None, format!("fleet '{}' has no [[robot]] tables", raw.name)));
        }
        if raw.robot.len() > MAX_ROBOTS {
            return Err(
                src.error(None, format!("fleet '{}' has {} robots: at most {MAX_ROBOTS}", raw.name, raw.robot.len()))
            );
        }
        let mut robots: Vec<FleetRobot> = Vec::with_capacity(raw.robot.len());
        for (index, spanned) in raw.robot.iter().enumerate() {
            let at = spanned.span().start;
            let r = spanned.get_ref();
            let mut cells = None;
            // A model file or the contact tables: read through the loader, with no [drive] or
            // [limits] beside them (those belong in the file).
            let mut read = |kind: &str, path: &str| -> Result<LoadedText, DefinitionError> {
                if r.drive.is_some() || r.limits.is_some() {
                    return Err(src.error(
                        Some(at),
                        format!("robot {}: [drive] and [limits] belong in the {kind} file '{path}'", index + 1),
                    ));
                }
                load(path)
                    .map_err(|e| src.error(Some(at), format!("robot {}: cannot read {kind} '{path}': {e}", index + 1)))
            };
            let model = match (&r.model, &r.cells, &r.wheel) {
                (None, None, Some(wheels)) => {
                    let name = r.name.clone().unwrap_or_else(|| format!("robot{}", index + 1));
                    build_model(&src, name, r.drive.as_ref(), r.limits.as_ref(), wheels)?
                }
                (Some(path), None, None) => {
                    let (text, origin) = read("model", path)?;
                    RobotModel::from_toml_str(&text, &origin)?
                }
                (None, Some(path), None) => {
                    // The robot describes itself by its contact tables: its model is what the
                    // geometry protocol of its cells finds (SPEC §4).
                    let (text, origin) = read("cells", path)?;
                    let file = CellsFile::from_toml_str(&text, &origin)?;
                    let model = model_of(&file).map_err(|e| {
                        src.error(Some(at), format!("robot {}: the cells of '{origin}' give no model: {e}", index + 1))
                    })?;
                    cells = Some(RobotCells { file, origin });
                    model
                }
                (None, None, None) => {
                    return Err(src.error(
                        Some(at),
                        format!(
                        "robot {}: needs model = \"…\", cells = \"…\" (its contact tables) or [[robot.wheel]] tables",
                        index + 1
                    ),
                    ))
                }
                _ => {
                    return Err(src.error(
                        Some(at),
                        format!(
                            "robot {}: give only one of model = \"…\", cells = \"…\" and [[robot.wheel]] tables",
                            index + 1
                        ),
                    ))
                }
            };
            let name = r.name.clone().unwrap_or_else(|| model.name.clone());
            let [x, y, theta] = *r.pose.get_ref();
            if !(x.is_finite() && y.is_finite() && theta.is_finite()) {
                return Err(
                    src.error(Some(r.pose.span().start), format!("robot '{name}': pose must be three finite numbers"))
                );
            }
            if robots.iter().any(|o| o.name == name) {
                return Err(src.error(Some(at), format!("robot name '{name}' is used twice")));
            }
            robots.push(FleetRobot { name, model, pose: Pose2::new(x, y, theta), cells });
        }
        Ok(Fleet { name: raw.name, robots })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn no_files(path: &str) -> Result<LoadedText, String> {
        Err(format!("no such file: {path}"))
    }

    const INLINE: &str = r#"
name = "duo"
[[robot]]
name = "a"
pose = [0.13, 0.0, 0.0]
[[robot.wheel]]
id = 1
kind = "steered"
x = 0.0
y = 0.0
radius = 0.05
[[robot]]
name = "b"
pose = [-0.13, 0.0, 3.0]
[[robot.wheel]]
id = 2
kind = "steered"
x = 0.0
y = 0.0
radius = 0.05
"#;

    #[test]
    fn the_formation_s_drive_lag_is_its_slowest_robot_s() {
        use crate::messages::{Settings, MAX_DRIVE_LAG_CYCLES};
        let csp = INLINE.replace(
            "pose = [-0.13, 0.0, 3.0]\n",
            "pose = [-0.13, 0.0, 3.0]\n[robot.drive]\nprofile = \"cia402_csp\"\n",
        );
        let all_csp = csp
            .replace("pose = [0.13, 0.0, 0.0]\n", "pose = [0.13, 0.0, 0.0]\n[robot.drive]\nprofile = \"cia402_csp\"\n");
        let lead = Settings { lead_rows: 2, ..Settings::default() };
        let lag = |text: &str| {
            let fleet = Fleet::from_toml_str(text, "f.toml", &mut no_files).expect("valid");
            let s = lead.clone().for_fleet(&fleet);
            assert!(s.validate().is_ok());
            (s.drive_lag_cycles, s.drive_lag_for(&fleet.robots[1].model))
        };
        assert_eq!(lag(INLINE), (5, 5), "Elmo PT: 3 + 2 lead rows");
        assert_eq!(lag(&csp), (5, 5), "a CSP robot among PT robots drives with their lag");
        assert_eq!(lag(&all_csp), (2, 2), "a CSP formation: two cycles, lead rows or not");
        // Unset (a node given settings by no master): the robot's own.
        let csp_fleet = Fleet::from_toml_str(&csp, "f.toml", &mut no_files).expect("valid");
        assert_eq!(lead.drive_lag_for(&csp_fleet.robots[1].model), 2);
        let bad = Settings { drive_lag_cycles: MAX_DRIVE_LAG_CYCLES + 1, ..Settings::default() };
        let e = bad.validate().err().map(|e| e.to_string()).unwrap_or_default();
        assert!(e.contains("drive_lag_cycles"), "{e}");
    }

    #[test]
    fn inline_fleet_loads() {
        let f = Fleet::from_toml_str(INLINE, "f.toml", &mut no_files).expect("valid");
        assert_eq!(f.robots.len(), 2);
        assert_eq!(f.robots[1].name, "b");
        assert_eq!(f.robots[1].pose.theta, 3.0);
    }

    #[test]
    fn a_fleet_of_more_robots_than_the_limit_is_refused_naming_the_limit() {
        let robot = |i: usize| {
            format!("[[robot]]\nname = \"r{i}\"\npose = [{i}.0, 0.0, 0.0]\n[[robot.wheel]]\nid = 1\nkind = \"steered\"\nx = 0.0\ny = 0.0\nradius = 0.05\n")
        };
        let text = |n: usize| format!("name = \"f\"\n{}", (0..n).map(robot).collect::<String>());
        assert!(Fleet::from_toml_str(&text(MAX_ROBOTS), "f.toml", &mut no_files).is_ok());
        let e = Fleet::from_toml_str(&text(MAX_ROBOTS + 1), "f.toml", &mut no_files).err().map(|e| e.to_string());
        assert_eq!(e, Some(format!("f.toml: fleet 'f' has {} robots: at most {MAX_ROBOTS}", MAX_ROBOTS + 1)));
    }

    #[test]
    fn model_files_go_through_the_loader() {
        let text = "name = \"f\"\n[[robot]]\nmodel = \"m.toml\"\npose = [0.0, 0.0, 0.0]\n";
        let mut load = |p: &str| -> Result<LoadedText, String> {
            assert_eq!(p, "m.toml");
            Ok((
                "name = \"m\"\n[[wheel]]\nid = 1\nkind = \"steered\"\nx = 0.0\ny = 0.0\nradius = 0.0\n".into(),
                "dir/m.toml".into(),
            ))
        };
        let e = Fleet::from_toml_str(text, "f.toml", &mut load).expect_err("radius 0");
        assert!(e.to_string().starts_with("dir/m.toml:"), "{e}");
    }

    #[test]
    fn a_robot_given_by_its_contact_tables_gets_the_model_its_cells_find() {
        let text = "name = \"f\"\n[[robot]]\nname = \"r\"\ncells = \"c.toml\"\npose = [0.0, 0.0, 0.0]\n";
        let cells = "name = \"three\"\n[limits]\nsteer_rate = 2.5\n\
                     [[cell]]\nid = 1\nkind = \"cpu\"\nmaster = true\ncontacts = { b = [2, \"a\"], d = [3, \"a\"], f = [4, \"c\"] }\n\
                     [[cell]]\nid = 2\nkind = \"wheel\"\ncockpit = true\ncontacts = { a = [1, \"b\"] }\n\
                     [[cell]]\nid = 3\nkind = \"wheel\"\ncontacts = { a = [1, \"d\"] }\n\
                     [[cell]]\nid = 4\nkind = \"wheel\"\ncontacts = { c = [1, \"f\"] }\n";
        let mut load = |_: &str| -> Result<LoadedText, String> { Ok((cells.to_string(), "dir/c.toml".into())) };
        let f = Fleet::from_toml_str(text, "f.toml", &mut load).unwrap_or_else(|e| panic!("{e}"));
        let r = &f.robots[0];
        assert_eq!((r.name.as_str(), r.model.wheels.len(), r.model.limits.steer_rate), ("r", 3, 2.5));
        assert_eq!(r.cells.as_ref().map(|c| c.origin.as_str()), Some("dir/c.toml"));
        // SPEC §4's worked example: the cockpit wheel at (0.26, 0).
        let w2 = r.model.wheel(2).expect("wheel 2");
        assert!((w2.x - 0.26).abs() < 1e-9 && w2.y.abs() < 1e-9, "{w2:?}");
        // Tables that disagree, and two sources at once, are refused naming the robot.
        let bad = cells.replace("contacts = { a = [1, \"d\"] }", "contacts = { b = [1, \"d\"] }");
        let mut load_bad = |_: &str| -> Result<LoadedText, String> { Ok((bad.clone(), "dir/c.toml".into())) };
        let e = Fleet::from_toml_str(text, "f.toml", &mut load_bad).expect_err("disagreeing tables").to_string();
        assert!(e.contains("dir/c.toml") && e.contains("3"), "{e}");
        let both = text.replace("cells = \"c.toml\"", "cells = \"c.toml\"\nmodel = \"m.toml\"");
        let e = Fleet::from_toml_str(&both, "f.toml", &mut load).expect_err("two sources").to_string();
        assert!(e.contains("give only one of"), "{e}");
        let limits = format!("{text}[robot.limits]\nsteer_rate = 1.0\n");
        let e = Fleet::from_toml_str(&limits, "f.toml", &mut load).expect_err("limits beside cells").to_string();
        assert!(e.contains("belong in the cells file 'c.toml'"), "{e}");
    }

    #[test]
    fn errors_name_the_robot() {
        let e = Fleet::from_toml_str(
            "name = \"f\"\n[[robot]]\nmodel = \"x.toml\"\npose = [0.0, 0.0, 0.0]\n",
            "f.toml",
            &mut no_files,
        )
        .expect_err("missing file");
        assert!(e.to_string().contains("cannot read model 'x.toml'"), "{e}");
        let e = Fleet::from_toml_str("name = \"f\"\n", "f.toml", &mut no_files).expect_err("empty");
        assert!(e.to_string().contains("no [[robot]]"), "{e}");
        let dup = INLINE.replace("name = \"b\"", "name = \"a\"");
        let e = Fleet::from_toml_str(&dup, "f.toml", &mut no_files).expect_err("duplicate");
        assert!(e.to_string().contains("'a' is used twice"), "{e}");
        let e = Fleet::from_toml_str("name = \"f\"\n[[robot]]\npose = [0.0, 0.0]\n", "f.toml", &mut no_files)
            .expect_err("short pose");
        assert!(e.to_string().starts_with("f.toml:3:"), "{e}");
    }
}
