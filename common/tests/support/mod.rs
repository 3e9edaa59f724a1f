//! Helpers shared by the integration tests of mprd-common.
#![allow(dead_code)]

use mprd_common::model::{DriveConstants, MotionLimits};
use mprd_common::{RobotModel, Wheel, WheelKind, WheelMode};

/// A wheel with defaults: steered, ok, radius 0.05 m.
pub fn wheel(id: u32, x: f64, y: f64) -> Wheel {
    Wheel {
        id,
        kind: WheelKind::Steered,
        mode: WheelMode::Ok,
        x,
        y,
        beta: 0.0,
        offset: 0.0,
        radius: 0.05,
        roller_angle: 0.0,
        drive_node: None,
        drive_profile: None,
        steer_profile: None,
        steer_node: None,
    }
}

/// A wheel of another kind or mode with a fixed/blocked angle `beta`.
pub fn wheel_as(id: u32, x: f64, y: f64, kind: WheelKind, mode: WheelMode, beta: f64) -> Wheel {
    Wheel { kind, mode, beta, ..wheel(id, x, y) }
}

/// A model from wheels with default constants and limits.
pub fn robot(name: &str, wheels: Vec<Wheel>) -> RobotModel {
    RobotModel {
        name: name.into(),
        wheels,
        drive: DriveConstants::default(),
        limits: MotionLimits::default(),
        footprint: None,
    }
}

/// The three-wheel robot of the public worked example (SPEC §4), in Σ_R.
pub fn spec_example() -> RobotModel {
    let s = 0.26 * (60f64.to_radians()).sin();
    robot("spec4", vec![wheel(2, 0.26, 0.0), wheel(3, -0.13, s), wheel(4, -0.13, -s)])
}

/// The proptest config with `default` cases, or as many as `PROPTEST_CASES` says (a long
/// search for counterexamples: `PROPTEST_CASES=100000 cargo test -p mprd-common`). Proptest reads
/// that variable only for its default config, not for an explicit `with_cases`.
pub fn proptest_cases(default: u32) -> proptest::test_runner::Config {
    let cases = std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(default);
    proptest::test_runner::Config::with_cases(cases)
}
