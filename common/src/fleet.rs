//! Fleet definitions: the robots of a formation, each with its model and the pose of its frame
//! Σ_R,i in the multi-robot frame Σ_R,m (SPEC §5). A fleet of one robot at [0, 0, 0] is the
//! single-robot case.
//!
//! ```toml
//! name = "pair"
//! [[robot]]
//! name = "master"
//! model = "robot3.toml"        # relative to the fleet file, or inline [[robot.wheel]] tables
//! pose = [0.0, 0.39, 0.0]      # x (m), y (m), theta (rad) of Σ_R,i in Σ_R,m
//! ```
//!
//! This module does no I/O: the caller passes a loader that turns a `model` path into text.

use crate::model::{build_model, DefinitionError, RawDrive, RawLimits, RawWheel, RobotModel, Source};
use crate::twist::Pose2;
use serde::Deserialize;
use toml::Spanned;

/// One robot of a fleet: its model and its pose in Σ_R,m.
#[derive(Debug, Clone, PartialEq)]
pub struct FleetRobot {
    /// Robot name, unique in the fleet.
    pub name: String,
    /// The robot's model (wheels in its own frame Σ_R,i).
    pub model: RobotModel,
    /// Pose (x m, y m, θ rad) of Σ_R,i in Σ_R,m: the shift parameters.
    pub pose: Pose2,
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
        let mut robots: Vec<FleetRobot> = Vec::with_capacity(raw.robot.len());
        for (index, spanned) in raw.robot.iter().enumerate() {
            let at = spanned.span().start;
            let r = spanned.get_ref();
            let model = match (&r.model, &r.wheel) {
                (Some(path), None) => {
                    if r.drive.is_some() || r.limits.is_some() {
                        return Err(src.error(
                            Some(at),
                            format!("robot {}: [drive] and [limits] belong in the model file '{path}'", index + 1),
                        ));
                    }
                    let (model_text, model_origin) = load(path).map_err(|e| {
                        src.error(Some(at), format!("robot {}: cannot read model '{path}': {e}", index + 1))
                    })?;
                    RobotModel::from_toml_str(&model_text, &model_origin)?
                }
                (None, Some(wheels)) => {
                    let name = r.name.clone().unwrap_or_else(|| format!("robot{}", index + 1));
                    build_model(&src, name, r.drive.as_ref(), r.limits.as_ref(), wheels)?
                }
                (Some(_), Some(_)) => {
                    return Err(src.error(
                        Some(at),
                        format!("robot {}: give either model = \"…\" or [[robot.wheel]] tables, not both", index + 1),
                    ))
                }
                (None, None) => {
                    return Err(src.error(
                        Some(at),
                        format!("robot {}: needs model = \"…\" or [[robot.wheel]] tables", index + 1),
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
            robots.push(FleetRobot { name, model, pose: Pose2::new(x, y, theta) });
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
    fn inline_fleet_loads() {
        let f = Fleet::from_toml_str(INLINE, "f.toml", &mut no_files).expect("valid");
        assert_eq!(f.robots.len(), 2);
        assert_eq!(f.robots[1].name, "b");
        assert_eq!(f.robots[1].pose.theta, 3.0);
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
