//! Property tests of the kinematics: invariants that must hold for any robot and any command.

mod support;

use mprd_common::formation::Formation;
use mprd_common::forward::{forward, WheelMeasurement};
use mprd_common::inverse::{IkConfig, InverseKinematics};
use mprd_common::motion::{CommandSpace, MotionSpaces};
use mprd_common::subspace::{Subspace, DEFAULT_TOLERANCE as TOL};
use mprd_common::{Pose2, RobotModel, Twist, WheelKind, WheelMode};
use nalgebra::Vector3;
use proptest::prelude::*;
use support::{robot, wheel, wheel_as};

/// Wheel positions on the hexagonal cell lattice (centres 0.26 m apart), distinct.
fn lattice_positions(max: usize) -> impl Strategy<Value = Vec<(f64, f64)>> {
    prop::collection::btree_set((-3i32..=3, -3i32..=3), 2..=max).prop_map(|cells| {
        cells
            .into_iter()
            .map(|(q, r)| {
                let (q, r) = (q as f64, r as f64);
                (0.26 * (q + r / 2.0), 0.26 * r * 3f64.sqrt() / 2.0)
            })
            .collect()
    })
}

fn steered_robot(positions: &[(f64, f64)]) -> RobotModel {
    robot("prop", positions.iter().enumerate().map(|(i, &(x, y))| wheel(i as u32 + 1, x, y)).collect())
}

fn twist() -> impl Strategy<Value = Twist> {
    (-1.0..1.0f64, -1.0..1.0f64, -2.0..2.0f64).prop_map(|(x, y, w)| Twist::new(x, y, w))
}

fn mode() -> impl Strategy<Value = WheelMode> {
    prop_oneof![
        4 => Just(WheelMode::Ok),
        1 => Just(WheelMode::SteerBlocked),
        1 => Just(WheelMode::FreeSteerBlocked),
        1 => Just(WheelMode::WheelBlocked),
        1 => Just(WheelMode::Free),
    ]
}

fn any_subspace() -> impl Strategy<Value = Subspace> {
    prop::collection::vec((-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64), 0..=3)
        .prop_map(|v| Subspace::span(&v.into_iter().map(|(a, b, c)| Vector3::new(a, b, c)).collect::<Vec<_>>(), TOL))
}

fn close(a: Twist, b: Twist, tol: f64) -> bool {
    (a.vx - b.vx).abs() <= tol && (a.vy - b.vy).abs() <= tol && (a.omega - b.omega).abs() <= tol
}

proptest! {
    #![proptest_config(support::proptest_cases(256))]

    /// Every axle of an IK result points at the ICR.
    #[test]
    fn axles_point_at_the_icr(positions in lattice_positions(8), xi in twist()) {
        let model = steered_robot(&positions);
        let ik = InverseKinematics::new(&model, IkConfig::targets_only());
        let prev = ik.initial_state();
        let mut next = prev.clone();
        let report = ik.solve(&prev, xi, 0.01, &mut next).expect("solves");
        let xi = report.executed(xi);
        for (w, s) in model.wheels.iter().zip(&next.wheels) {
            let (vx, vy) = xi.point_velocity(w.x, w.y);
            if vx.hypot(vy) < 1e-3 { continue; }
            let axle = ((w.alpha() + s.beta).cos(), (w.alpha() + s.beta).sin());
            if xi.omega.abs() > 1e-3 {
                let (cx, cy) = (-xi.vy / xi.omega, xi.vx / xi.omega);
                let (dx, dy) = (cx - w.x, cy - w.y);
                let cross = dx * axle.1 - dy * axle.0;
                prop_assert!(cross.abs() <= 1e-9 * dx.hypot(dy).max(1.0), "wheel {} axle misses the ICR by {cross}", w.id);
            } else {
                // ICR at infinity: the axle is perpendicular to the motion.
                prop_assert!((axle.0 * vx + axle.1 * vy).abs() <= 1e-9);
            }
        }
    }

    /// Forward kinematics of the inverse kinematics returns the command.
    #[test]
    fn forward_of_inverse_is_identity(positions in lattice_positions(8), xi in twist()) {
        let model = steered_robot(&positions);
        let ik = InverseKinematics::new(&model, IkConfig::targets_only());
        let prev = ik.initial_state();
        let mut next = prev.clone();
        let report = ik.solve(&prev, xi, 0.01, &mut next).expect("solves");
        let measured: Vec<WheelMeasurement> = next.wheels.iter().map(|s| WheelMeasurement { beta: s.beta, omega: s.omega }).collect();
        let est = forward(&model.wheels, &measured).expect("consistent");
        prop_assert_eq!(est.unobservable, 0);
        prop_assert!(close(est.twist, report.executed(xi), 1e-6), "{:?} vs {:?}", est.twist, xi);
        prop_assert!(est.residual_rms < 1e-6);
    }

    /// The same for robots with fixed and blocked wheels, for commands in their B.
    #[test]
    fn forward_of_inverse_for_feasible_commands(
        positions in lattice_positions(6),
        modes in prop::collection::vec(mode(), 6),
        betas in prop::collection::vec(-3.0..3.0f64, 6),
        xi in twist(),
    ) {
        let mut model = steered_robot(&positions);
        for (i, w) in model.wheels.iter_mut().enumerate() {
            w.mode = modes[i];
            w.beta = betas[i];
        }
        let spaces = MotionSpaces::of(&model, TOL);
        let xi = Twist::from_vector(spaces.b.project(&xi.to_vector()));
        let ik = InverseKinematics::new(&model, IkConfig::targets_only());
        let prev = ik.initial_state();
        let mut next = prev.clone();
        let report = ik.solve(&prev, xi, 0.01, &mut next).expect("solves");
        prop_assert!(report.max_sliding < 1e-6, "a command in B makes no wheel slide");
        let measured: Vec<WheelMeasurement> = next.wheels.iter().map(|s| WheelMeasurement { beta: s.beta, omega: s.omega }).collect();
        let est = forward(&model.wheels, &measured).expect("consistent");
        if est.unobservable == 0 {
            prop_assert!(close(est.twist, report.executed(xi), 1e-6), "{:?} vs {:?}", est.twist, xi);
        }
    }

    /// Subspace intersection is symmetric and idempotent.
    #[test]
    fn intersection_is_symmetric_and_idempotent(a in any_subspace(), b in any_subspace()) {
        let ab = a.intersection(&b, TOL);
        let ba = b.intersection(&a, TOL);
        prop_assert!(ab.same_as(&ba, 1e-9));
        prop_assert!(a.intersection(&a, TOL).same_as(&a, 1e-9));
        prop_assert!(ab.intersection(&a, TOL).same_as(&ab, 1e-9));
        for v in ab.basis() {
            prop_assert!(a.contains(v, 1e-9) && b.contains(v, 1e-9));
        }
    }

    /// Reconfigured commands lie in B, and feasible ones change by no more than the tolerance.
    #[test]
    fn reconfigured_commands_lie_in_b(
        positions in lattice_positions(5),
        modes in prop::collection::vec(mode(), 5),
        betas in prop::collection::vec(-3.0..3.0f64, 5),
        xi in twist(),
        length in 0.05..2.0f64,
    ) {
        let mut model = steered_robot(&positions);
        for (i, w) in model.wheels.iter_mut().enumerate() {
            w.mode = modes[i];
            w.beta = betas[i];
        }
        let b = MotionSpaces::of(&model, TOL).b;
        let check = CommandSpace::new(b, TOL, length).check(xi);
        prop_assert!(b.contains(&check.executed.to_vector(), 1e-6), "{:?} not in B", check.executed);
        if check.feasible {
            let change = (check.executed.to_vector() - xi.to_vector()).norm();
            prop_assert!(change <= 1e-6 * (1.0 + length) * xi.to_vector().norm() + 1e-9, "changed by {change}");
        }
        // What is counted as changed was changed beyond the tolerance.
        if !check.feasible {
            prop_assert!(check.distance > 0.0);
        }
    }

    /// Flips never disagree within a robot: every moving wheel drives with the robot's sign.
    #[test]
    fn flips_agree_within_a_robot(positions in lattice_positions(8), path in prop::collection::vec(twist(), 1..30)) {
        let model = steered_robot(&positions);
        let ik = InverseKinematics::new(&model, IkConfig::default());
        let mut state = ik.initial_state();
        for xi in path {
            let mut next = state.clone();
            let report = ik.solve(&state, xi, 0.01, &mut next).expect("solves");
            let xi = report.executed(xi);
            for (w, s) in model.wheels.iter().zip(&next.wheels) {
                let (vx, vy) = xi.point_velocity(w.x, w.y);
                if vx.hypot(vy) < 1e-3 { continue; }
                // Rolling direction of the target angle, times the wheel's sign, is along v.
                let t = w.alpha() + s.beta_target;
                let along = t.sin() * vx - t.cos() * vy;
                let sign = if next.flipped { -1.0 } else { 1.0 };
                prop_assert!(sign * along > 0.0, "wheel {} disagrees with the robot's flip", w.id);
            }
            state = next;
        }
    }

    /// The formation command reaches each robot in its own frame, and back.
    #[test]
    fn formation_distribution_round_trips(
        poses in prop::collection::vec((-2.0..2.0f64, -2.0..2.0f64, -3.1..3.1f64), 1..6),
        xi in twist(),
    ) {
        let spaces = MotionSpaces::of(&robot("one", vec![wheel(1, 0.26, 0.0), wheel(2, -0.26, 0.0)]), TOL);
        let robots: Vec<_> = poses.iter().enumerate().map(|(i, &(x, y, t))| (format!("r{i}"), Pose2::new(x, y, t), spaces)).collect();
        let f = Formation::new(&robots, TOL);
        let mut out = vec![Twist::ZERO; robots.len()];
        f.distribute(xi, &mut out).expect("sized");
        for (m, local) in f.members.iter().zip(&out) {
            let back = mprd_common::TwistShift::robot_to_formation(m.pose).apply(*local);
            prop_assert!(close(back, xi, 1e-9));
            // A robot at the formation's ICR stands still.
            if xi.omega.abs() > 1e-3 {
                let icr = (-xi.vy / xi.omega, xi.vx / xi.omega);
                if (icr.0 - m.pose.x).hypot(icr.1 - m.pose.y) < 1e-12 {
                    prop_assert!(local.vx.hypot(local.vy) < 1e-9);
                }
            }
        }
        for m in &f.members {
            for v in f.spaces.z.basis() {
                prop_assert!(m.z_star.contains(v, 1e-9), "Z_m ⊆ Z_i*");
            }
        }
    }
}

#[test]
fn fixed_and_swedish_wheels_in_forward_kinematics() {
    // A mecanum-like robot: four swedish wheels with 45° rollers.
    let g = std::f64::consts::FRAC_PI_4;
    let model = robot(
        "mecanum",
        vec![
            wheel_as(1, 0.2, 0.15, WheelKind::Swedish, WheelMode::Ok, 0.0),
            wheel_as(2, -0.2, 0.15, WheelKind::Swedish, WheelMode::Ok, 0.0),
            wheel_as(3, -0.2, -0.15, WheelKind::Swedish, WheelMode::Ok, 0.0),
            wheel_as(4, 0.2, -0.15, WheelKind::Swedish, WheelMode::Ok, 0.0),
        ]
        .into_iter()
        .enumerate()
        .map(|(i, mut w)| {
            w.roller_angle = if i % 2 == 0 { g } else { -g };
            w
        })
        .collect(),
    );
    assert_eq!(MotionSpaces::of(&model, TOL).b.dim(), 3);
    let ik = InverseKinematics::new(&model, IkConfig::targets_only());
    let prev = ik.initial_state();
    let mut next = prev.clone();
    let xi = Twist::new(0.2, -0.3, 0.5);
    ik.solve(&prev, xi, 0.01, &mut next).expect("solves");
    let measured: Vec<WheelMeasurement> =
        next.wheels.iter().map(|s| WheelMeasurement { beta: s.beta, omega: s.omega }).collect();
    let est = forward(&model.wheels, &measured).expect("consistent");
    assert!(close(est.twist, xi, 1e-9), "{:?}", est.twist);
}

/// B_m of a car-like (or unicycle) formation: translation along `heading`, rotation about `c`.
fn car_like() -> impl Strategy<Value = Subspace> {
    (-1.0..1.0f64, -1.0..1.0f64, -3.2..3.2f64).prop_map(|(cx, cy, heading)| {
        let t = Vector3::new(heading.cos(), heading.sin(), 0.0);
        Subspace::span(&[t, Vector3::new(cy, -cx, 1.0)], TOL)
    })
}

/// A path of three to five pieces (lines, arcs, the clothoids between them) from a random pose.
fn any_path() -> impl Strategy<Value = mprd_common::path::Path> {
    use mprd_common::path::{insert_transitions, Path, Piece};
    let piece = prop_oneof![
        (0.1..1.0f64).prop_map(|length| Piece::Line { length }),
        (0.3..2.0f64, -2.0..2.0f64)
            .prop_filter("turns", |(_, a)| a.abs() > 0.05)
            .prop_map(|(radius, angle)| Piece::Arc { radius, angle }),
    ];
    (prop::collection::vec(piece, 3..=5), -1.0..1.0f64, -1.0..1.0f64, -3.0..3.0f64, 0.1..0.5f64).prop_filter_map(
        "valid path",
        |(pieces, x, y, theta, speed)| {
            Path::new(Pose2::new(x, y, theta), insert_transitions(&pieces, 0.2), speed, 0.5, 0.5).ok()
        },
    )
}

fn drive_mode() -> impl Strategy<Value = mprd_common::path::DriveMode> {
    use mprd_common::path::DriveMode;
    prop_oneof![
        (-3.0..3.0f64).prop_map(DriveMode::FixedTheta),
        Just(DriveMode::Tangent),
        (-3.0..3.0f64, -3.0..3.0f64).prop_map(|(x, y)| DriveMode::EyeCatcher(x, y)),
    ]
}

proptest! {
    #![proptest_config(support::proptest_cases(64))]

    /// Whatever B_m is (omnidirectional, car-like about any point in any direction, or any other
    /// subspace), every ξ_m the planned tracker issues lies in it, with or without odometry and
    /// however far the formation is off its plan.
    #[test]
    fn the_tracker_only_asks_for_motions_in_b(
        b in prop_oneof![Just(Subspace::full()), car_like(), any_subspace()],
        path in any_path(),
        mode in drive_mode(),
        offsets in prop::collection::vec((-0.05..0.05f64, -0.05..0.05f64, -0.2..0.2f64), 8),
        lag in 0usize..4,
    ) {
        use mprd_common::tracking::{Tracker, TrackingMethod};
        let dt = 0.02;
        let plan = path.sample(dt, mode);
        let mut tracker = Tracker::new(plan.clone(), dt, lag, TrackingMethod::Planned { horizon: 0.4 });
        tracker.set_space(&b, 0.5);
        for k in 0..tracker.cycles() {
            let (ox, oy, ot) = offsets[k % offsets.len()];
            let odometry = (k % 3 != 0).then(|| {
                let j = k.saturating_sub(1);
                let p = tracker.planned(j);
                (j, Pose2::new(p.x + ox, p.y + oy, p.theta + ot))
            });
            let xi = tracker.command(k, odometry);
            prop_assert!(xi.is_finite(), "cycle {k}: {xi:?}");
            let v = xi.to_vector();
            let off = (v - b.project(&v)).norm();
            prop_assert!(off <= 1e-9 * (1.0 + v.norm()), "cycle {k}: {xi:?} is {off} off B ({:?}, law {})", b.basis(), tracker.law().name());
        }
    }
}
