//! Benchmarks of the per-cycle kinematics and the formation setup (not run in CI):
//! feasibility + IK for 4, 12 and 64 wheels; B_m for 4, 16 and 64 robots; FK for 12 wheels.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use mprd_common::formation::Formation;
use mprd_common::forward::{forward, WheelMeasurement};
use mprd_common::inverse::{IkConfig, InverseKinematics};
use mprd_common::model::{DriveConstants, MotionLimits};
use mprd_common::motion::{CommandSpace, MotionSpaces};
use mprd_common::subspace::DEFAULT_TOLERANCE as TOL;
use mprd_common::{Pose2, RobotModel, Twist, Wheel, WheelKind, WheelMode};
use std::hint::black_box;

fn ring(n: usize) -> RobotModel {
    let wheels = (0..n)
        .map(|k| {
            let a = k as f64 * std::f64::consts::TAU / n as f64;
            let r = 0.26 * (1.0 + (k / 6) as f64);
            Wheel {
                id: k as u32 + 1,
                kind: WheelKind::Steered,
                mode: WheelMode::Ok,
                x: r * a.cos(),
                y: r * a.sin(),
                beta: 0.0,
                offset: -std::f64::consts::FRAC_PI_2,
                radius: 0.05,
                roller_angle: 0.0,
                drive_node: None,
                drive_profile: None,
                steer_profile: None,
                steer_node: None,
            }
        })
        .collect();
    RobotModel {
        name: format!("ring{n}"),
        wheels,
        drive: DriveConstants::default(),
        limits: MotionLimits::default(),
        footprint: None,
    }
}

fn feasibility_and_ik(c: &mut Criterion) {
    let mut group = c.benchmark_group("feasibility+IK");
    for n in [4usize, 12, 64] {
        let model = ring(n);
        let space = CommandSpace::new(MotionSpaces::of(&model, TOL).b, TOL, 0.5);
        let ik = InverseKinematics::new(&model, IkConfig::default());
        let mut state = ik.initial_state();
        let mut next = state.clone();
        let mut k = 0u64;
        group.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| {
                k += 1;
                let t = k as f64 * 1e-3;
                let checked = space.check(black_box(Twist::new(0.4 * t.cos(), 0.3 * t.sin(), 0.5)));
                let r = ik.solve(&state, checked.executed, 0.001, &mut next);
                std::mem::swap(&mut state, &mut next);
                black_box(r.is_ok())
            })
        });
    }
    group.finish();
}

fn formation_spaces(c: &mut Criterion) {
    let mut group = c.benchmark_group("B_m");
    let spaces = MotionSpaces::of(&ring(3), TOL);
    for n in [4usize, 16, 64] {
        let robots: Vec<_> = (0..n)
            .map(|i| {
                let a = i as f64 * 0.7;
                (format!("r{i}"), Pose2::new(a.cos() * i as f64, a.sin() * i as f64, a), spaces)
            })
            .collect();
        group.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| black_box(Formation::new(black_box(&robots), TOL).spaces.b.dim()))
        });
    }
    group.finish();
}

fn forward_kinematics(c: &mut Criterion) {
    let model = ring(12);
    let ik = InverseKinematics::new(&model, IkConfig::targets_only());
    let rest = ik.initial_state();
    let mut next = rest.clone();
    let _ = ik.solve(&rest, Twist::new(0.3, -0.2, 0.4), 0.01, &mut next);
    let measured: Vec<WheelMeasurement> =
        next.wheels.iter().map(|s| WheelMeasurement { beta: s.beta, omega: s.omega }).collect();
    c.bench_function("FK/12", |b| b.iter(|| black_box(forward(&model.wheels, black_box(&measured)).is_ok())));
}

criterion_group! {
    name = benches;
    config = Criterion::default().warm_up_time(std::time::Duration::from_millis(500)).measurement_time(std::time::Duration::from_secs(2));
    targets = feasibility_and_ik, formation_spaces, forward_kinematics
}
criterion_main!(benches);
