//! The per-cycle path (feasibility + reconfiguration, distribution, IK, FK, pose integration)
//! must not allocate. A counting global allocator proves it: it counts allocations made by the
//! measuring thread while the flag is set.

mod support;

use mprd_common::formation::Formation;
use mprd_common::forward::{forward, WheelMeasurement};
use mprd_common::inverse::{IkConfig, InverseKinematics};
use mprd_common::motion::{CommandSpace, MotionSpaces};
use mprd_common::subspace::DEFAULT_TOLERANCE as TOL;
use mprd_common::{Pose2, Twist, WheelKind, WheelMode};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};
use support::{robot, wheel, wheel_as};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);
thread_local! {
    static MEASURING: Cell<bool> = const { Cell::new(false) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if MEASURING.with(|m| m.get()) {
            ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if MEASURING.with(|m| m.get()) {
            ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn count<R>(f: impl FnOnce() -> R) -> (R, usize) {
    let before = ALLOCATIONS.load(Ordering::SeqCst);
    MEASURING.with(|m| m.set(true));
    let r = f();
    MEASURING.with(|m| m.set(false));
    (r, ALLOCATIONS.load(Ordering::SeqCst) - before)
}

#[test]
fn the_counter_sees_allocations() {
    let (v, n) = count(|| vec![1u8; 16]);
    assert_eq!(v.len(), 16);
    assert!(n >= 1, "the counting allocator must notice a Vec");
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
