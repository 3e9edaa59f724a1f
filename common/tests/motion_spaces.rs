//! Motion spaces of whole robots: the SPEC §4 example, the five Campion classes, and how every
//! fault mode of SPEC §3 changes B.

mod support;

use mprd_common::motion::{CommandSpace, Mobility, MotionSpaces, Reconfiguration};
use mprd_common::subspace::DEFAULT_TOLERANCE as TOL;
use mprd_common::{RobotModel, Twist, WheelKind, WheelMode};
use nalgebra::Vector3;
use support::{robot, spec_example, wheel, wheel_as};

fn dims(m: &RobotModel) -> (usize, usize, usize) {
    let s = MotionSpaces::of(m, TOL);
    (s.z.dim(), s.s_bar.dim(), s.b.dim())
}

fn classes(m: &RobotModel) -> (usize, usize) {
    let s = MotionSpaces::of(m, TOL);
    let c = Mobility::of(m, &s.z, TOL);
    (c.mobility, c.steerability)
}

#[test]
fn spec_example_is_omnidirectional() {
    let m = spec_example();
    assert!((m.wheels[1].alpha().to_degrees() - 120.0).abs() < 1e-9);
    assert!((m.wheels[2].alpha().to_degrees() + 120.0).abs() < 1e-9);
    assert_eq!(dims(&m), (3, 0, 3));
    assert_eq!(classes(&m), (1, 2));
}

#[test]
fn campion_classes() {
    // (3,0): three omni wheels.
    let omni = robot(
        "omni",
        (0..3)
            .map(|k| {
                let a = k as f64 * 120f64.to_radians();
                wheel_as(k + 1, 0.2 * a.cos(), 0.2 * a.sin(), WheelKind::Swedish, WheelMode::Ok, 0.0)
            })
            .collect(),
    );
    assert_eq!(classes(&omni), (3, 0));
    assert_eq!(dims(&omni).2, 3);

    // (2,0): differential drive, two fixed wheels on the y axis, one castor.
    let diff = robot(
        "diff",
        vec![
            wheel_as(1, 0.0, 0.2, WheelKind::Fixed, WheelMode::Ok, 0.0),
            wheel_as(2, 0.0, -0.2, WheelKind::Fixed, WheelMode::Ok, std::f64::consts::PI),
            wheel_as(3, -0.3, 0.0, WheelKind::Castor, WheelMode::Ok, 0.0),
        ],
    );
    assert_eq!(classes(&diff), (2, 0));
    let s = MotionSpaces::of(&diff, TOL);
    assert_eq!(s.b.dim(), 2);
    assert!(s.b.contains(&Vector3::new(1.0, 0.0, 0.0), TOL), "drives forward");
    assert!(s.b.contains(&Vector3::new(0.0, 0.0, 1.0), TOL), "turns on the spot");
    assert!(!s.b.contains(&Vector3::new(0.0, 1.0, 0.0), TOL), "cannot move sideways");

    // (2,1): one steered wheel and two castors.
    let tri = robot(
        "tricycle",
        vec![
            wheel(1, 0.3, 0.0),
            wheel_as(2, -0.2, 0.2, WheelKind::Castor, WheelMode::Ok, 0.0),
            wheel_as(3, -0.2, -0.2, WheelKind::Castor, WheelMode::Ok, 0.0),
        ],
    );
    assert_eq!(classes(&tri), (2, 1));
    // The rotation about the steered wheel is uncontrollable: B = Z ∩ S has dimension 2.
    assert_eq!(dims(&tri), (3, 1, 2));

    // (1,1): car-like, fixed rear axle (both rolling along x_R: β = π/2 − α) and one steered
    // front wheel.
    let rear = |id, x: f64, y: f64| {
        let beta = std::f64::consts::FRAC_PI_2 - y.atan2(x);
        wheel_as(id, x, y, WheelKind::Fixed, WheelMode::Ok, beta)
    };
    let car = robot("car", vec![rear(1, -0.3, 0.2), rear(2, -0.3, -0.2), wheel(3, 0.3, 0.0)]);
    assert_eq!(classes(&car), (1, 1));
    assert_eq!(dims(&car).2, 2);

    // (1,2): two steered wheels and a castor.
    let two = robot(
        "two-steer",
        vec![wheel(1, 0.3, 0.0), wheel(2, -0.3, 0.0), wheel_as(3, 0.0, 0.3, WheelKind::Castor, WheelMode::Ok, 0.0)],
    );
    assert_eq!(classes(&two), (1, 2));
    assert_eq!(dims(&two).2, 3);
}

fn with_mode(mode: WheelMode, beta: f64) -> RobotModel {
    let mut m = spec_example();
    m.wheels[0].mode = mode;
    m.wheels[0].beta = beta;
    m
}

#[test]
fn each_fault_mode_changes_b_as_expected() {
    // Fault 1: steering blocked at 0.3 rad, drive works. One sliding row: dim Z = 2; the other
    // two wheels still control everything: S̄ = {0}, so B = Z.
    let m = with_mode(WheelMode::SteerBlocked, 0.3);
    assert_eq!(dims(&m), (2, 0, 2));
    let b = MotionSpaces::of(&m, TOL).b;
    // The blocked wheel at (0.26, 0) rolls along u = (sin 0.3, −cos 0.3): translation that way is in B.
    assert!(b.contains(&Vector3::new(0.3f64.sin(), -0.3f64.cos(), 0.0), TOL));
    assert!(!b.contains(&Vector3::new(0.3f64.cos(), 0.3f64.sin(), 0.0), TOL));

    // Fault 2: rolls freely, steering blocked: the same sliding row, one fewer rolling row.
    assert_eq!(dims(&with_mode(WheelMode::FreeSteerBlocked, 0.3)), (2, 0, 2));

    // Fault 3: wheel blocked, steering works: its contact point must stand still, so only
    // rotation about the wheel remains.
    let m = with_mode(WheelMode::WheelBlocked, 0.0);
    assert_eq!(dims(&m), (1, 0, 1));
    let b = MotionSpaces::of(&m, TOL).b;
    assert!(b.contains(&Vector3::new(0.0, -0.26, 1.0), TOL), "rotation about (0.26, 0)");

    // Fault 4: free wheel: constrains nothing, the others still control everything.
    assert_eq!(dims(&with_mode(WheelMode::Free, 0.0)), (3, 0, 3));

    // Two wheels blocked: nothing moves (the third wheel alone cannot influence the rotation
    // about itself, so S̄ has dimension 1, but B is empty).
    let mut m = with_mode(WheelMode::WheelBlocked, 0.0);
    m.wheels[1].mode = WheelMode::WheelBlocked;
    assert_eq!(dims(&m), (0, 1, 0));

    // Two free wheels: the remaining one cannot rotate the robot about itself.
    let mut m = with_mode(WheelMode::Free, 0.0);
    m.wheels[1].mode = WheelMode::Free;
    assert_eq!(dims(&m), (3, 1, 2));

    // All free: nothing is controllable.
    let mut m = with_mode(WheelMode::Free, 0.0);
    m.wheels[1].mode = WheelMode::Free;
    m.wheels[2].mode = WheelMode::Free;
    assert_eq!(dims(&m), (3, 3, 0));

    // Two steering blocked at unrelated angles: only the rotation about where their axles cross.
    let mut m = with_mode(WheelMode::SteerBlocked, 0.3);
    m.wheels[1].mode = WheelMode::SteerBlocked;
    m.wheels[1].beta = -0.5;
    assert_eq!(dims(&m), (1, 0, 1));
}

#[test]
fn infeasible_commands_are_reconfigured_into_b() {
    // Differential drive: sideways motion is impossible.
    let diff = robot(
        "diff",
        vec![
            wheel_as(1, 0.0, 0.2, WheelKind::Fixed, WheelMode::Ok, 0.0),
            wheel_as(2, 0.0, -0.2, WheelKind::Fixed, WheelMode::Ok, std::f64::consts::PI),
        ],
    );
    let space = CommandSpace::new(MotionSpaces::of(&diff, TOL).b, TOL, 0.5);
    let ok = space.check(Twist::new(0.5, 0.0, 0.2));
    assert!(ok.feasible && ok.change == Reconfiguration::Unchanged);
    let side = space.check(Twist::new(0.5, 0.3, 0.0));
    assert!(!side.feasible);
    assert!(matches!(side.change, Reconfiguration::Projected { .. }));
    assert!(space.is_feasible(side.executed));
    assert!((side.executed.vx - 0.5).abs() < 1e-12 && side.executed.vy.abs() < 1e-12);

    // A robot whose only motions rotate about (0, 1): keep (ẋ, ẏ) = (1, 0), solve θ̇ = 1.
    let pivot = robot(
        "pivot",
        vec![wheel_as(1, 0.0, 1.0, WheelKind::Steered, WheelMode::WheelBlocked, 0.0), wheel(2, 1.0, 0.0)],
    );
    let b = MotionSpaces::of(&pivot, TOL).b;
    assert_eq!(b.dim(), 1);
    let r = CommandSpace::new(b, TOL, 0.5).check(Twist::new(1.0, 0.0, 0.0));
    match r.change {
        Reconfiguration::RotationAdjusted { from, to } => assert!(from == 0.0 && (to - 1.0).abs() < 1e-12),
        other => panic!("expected a rotation adjustment, got {other:?}"),
    }
    assert!((r.executed.vx - 1.0).abs() < 1e-15 && r.executed.vy == 0.0);
}
