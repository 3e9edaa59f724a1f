//! The per-cycle path (feasibility + reconfiguration, distribution, IK, FK, pose integration,
//! tracking, the align sequence, the virtual shift) must not allocate. A counting global
//! allocator proves it: each thread counts its own allocations while its flag is set, so a test
//! running on another thread at the same time cannot add to the count.

mod support;

use mprd_common::formation::Formation;
use mprd_common::forward::{forward, WheelMeasurement};
use mprd_common::inverse::{IkConfig, InverseKinematics};
use mprd_common::motion::{CommandSpace, MotionSpaces};
use mprd_common::subspace::DEFAULT_TOLERANCE as TOL;
use mprd_common::{Pose2, Twist, WheelKind, WheelMode};
use support::{robot, wheel, wheel_as};

mod counting_alloc;

use counting_alloc::{count, Counting};

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn the_counter_sees_allocations() {
    let (v, n) = count(|| vec![1u8; 16]);
    assert_eq!(v.len(), 16);
    assert!(n >= 1, "the counting allocator must notice a Vec");
}

#[test]
fn another_threads_allocations_are_not_counted() {
    let (n, mine) = count(|| {
        let other = std::thread::spawn(|| (0..100).map(|i| vec![i as u8; 64]).map(|v| v.len()).sum::<usize>());
        // Joining only reads the result; the other thread's Vecs are its own.
        std::thread::sleep(std::time::Duration::from_millis(5));
        other
    });
    let sum = n.join().unwrap_or(0);
    assert_eq!(sum, 6400);
    // Spawning a thread allocates on this one (its handle); the hundred Vecs do not count here.
    assert!(mine < 100, "counted {mine} allocations, the other thread's included");
}

#[test]
fn tracking_align_and_shift_do_not_allocate() {
    use mprd_common::align::{AlignLimits, AlignPlan};
    use mprd_common::tracking::{Tracker, TrackingMethod};
    use mprd_common::TwistShift;
    let plan: Vec<Pose2> = (0..400).map(|k| Pose2::new(0.01 * k as f64, 0.002 * k as f64, 0.001 * k as f64)).collect();
    let mut tracker = Tracker::new(plan.clone(), 0.01, 4, TrackingMethod::Planned { horizon: 0.3 });
    let mut predecessor = Tracker::new(plan, 0.01, 4, TrackingMethod::Predecessor);
    let align = AlignPlan::new(0.0, 1.0, Twist::new(0.2, 0.0, 0.0), 0.01, AlignLimits::default());
    let shift = TwistShift::formation_to_robot(Pose2::new(0.3, -0.2, 0.4));
    let (checksum, allocations) = count(|| {
        let mut checksum = 0.0;
        for k in 0..390usize {
            let odometry = Some((k.saturating_sub(4), Pose2::new(0.01 * k as f64, 0.0, 0.0)));
            let a = tracker.command(k, odometry);
            let b = predecessor.command(k, odometry);
            let step = align.step(k);
            let moved = shift.apply(a);
            checksum += a.vx + b.vy + step.xi.omega + moved.vy;
        }
        checksum
    });
    assert!(checksum.is_finite());
    assert_eq!(allocations, 0, "tracking, align or the shift allocated {allocations} times");
}

#[test]
fn per_cycle_path_does_not_allocate() {
    let mut wheels: Vec<_> = (0..12)
        .map(|k| {
            let a = k as f64 * std::f64::consts::TAU / 12.0;
            wheel(k + 1, 0.5 * a.cos(), 0.5 * a.sin())
        })
        .collect();
    wheels[3] = wheel_as(4, wheels[3].x, wheels[3].y, WheelKind::Fixed, WheelMode::Ok, 0.4);
    wheels[7].mode = WheelMode::Free;
    let model = robot("twelve", wheels);
    let spaces = MotionSpaces::of(&model, TOL);
    let space = CommandSpace::new(spaces.b, TOL, 0.5);
    let formation = Formation::new(
        &[("a".into(), Pose2::new(0.5, 0.0, 0.1), spaces), ("b".into(), Pose2::new(-0.5, 0.0, -0.1), spaces)],
        TOL,
    );
    let ik = InverseKinematics::new(&model, IkConfig::default());
    let mut state = ik.initial_state();
    let mut next = state.clone();
    let mut distributed = vec![Twist::ZERO; 2];
    let mut measured = vec![WheelMeasurement::default(); model.wheels.len()];
    let mut pose = Pose2::IDENTITY;

    let (checksum, allocations) = count(|| {
        let mut checksum = 0.0;
        for k in 0..500 {
            let t = k as f64 * 0.01;
            let xi_m = Twist::new(0.5 * t.cos(), 0.3 * t.sin(), 0.4 * (0.5 * t).sin());
            let checked = space.check(xi_m);
            if formation.distribute(checked.executed, &mut distributed).is_err() {
                return f64::NAN;
            }
            let Ok(report) = ik.solve(&state, distributed[0], 0.01, &mut next) else {
                return f64::NAN;
            };
            std::mem::swap(&mut state, &mut next);
            for (m, s) in measured.iter_mut().zip(&state.wheels) {
                *m = WheelMeasurement { beta: s.beta, omega: s.omega };
            }
            let Ok(est) = forward(&model.wheels, &measured) else {
                return f64::NAN;
            };
            pose = pose.integrate(est.twist, 0.01);
            checksum += report.scale + est.twist.vx + pose.x;
        }
        checksum
    });
    assert!(checksum.is_finite());
    assert_eq!(allocations, 0, "the per-cycle path allocated {allocations} times");
}
