//! A bus with simulated wheel cells and a driver for them.
#![allow(dead_code)]

use mprd_common::RobotModel;
use mprd_drive::driver::{DriverConfig, WheelCellDriver, WheelCommand};
use mprd_drive::sim::{spawn_axis, LightBarrier, SimAxisConfig, SimAxisHandle};
use mprd_drive::virtual_bus::{VirtualBus, VirtualEndpoint};
use std::time::Duration;

/// A robot with `n` steered wheels on a circle, node ids 2k−1 (wheel) and 2k (steering).
pub fn model(n: usize) -> RobotModel {
    let mut text = String::from("name = \"sim\"\n");
    for k in 0..n {
        let a = k as f64 * std::f64::consts::TAU / n as f64;
        text += &format!(
            "[[wheel]]\nid = {}\nkind = \"steered\"\nx = {}\ny = {}\noffset = {}\nradius = 0.05\ndrive_node = {}\nsteer_node = {}\n",
            k + 1,
            0.3 * a.cos(),
            0.3 * a.sin(),
            -1.2 + 0.4 * k as f64,
            2 * k + 1,
            2 * k + 2
        );
    }
    RobotModel::from_toml_str(&text, "sim").expect("valid model")
}

/// Simulated axes for `model`: per wheel (drive, steer). Steering barriers at assorted angles.
pub struct Rig {
    pub bus: VirtualBus,
    pub driver: WheelCellDriver<VirtualEndpoint>,
    pub axes: Vec<(SimAxisHandle, SimAxisHandle)>,
    pub model: RobotModel,
}

pub fn steer_counts_per_rad(model: &RobotModel) -> f64 {
    model.drive.steer_counts_per_rev / std::f64::consts::TAU
}

pub fn rig(n: usize, cycle: Duration, clock: impl Fn(usize) -> (f64, f64)) -> Rig {
    rig_of(model(n), DriverConfig::new(cycle), clock)
}

/// [`model`] of `n` wheels with `drive` as its `[drive]` table's lines and `wheel` added to
/// every wheel's (e.g. `steer_profile = "cia402_csp"`).
pub fn model_with(n: usize, drive: &str, wheel: &str) -> RobotModel {
    let text = model(n).to_toml();
    let text = text.replacen("[drive]\n", &format!("[drive]\n{drive}\n"), 1);
    let text = text.replace("\n[[wheel]]\n", &format!("\n[[wheel]]\n{wheel}\n"));
    // A key twice is an error in TOML: the profile given replaces the one `to_toml` wrote.
    let text = if drive.contains("profile") { text.replace("profile = \"elmo_pt\"\n", "") } else { text };
    RobotModel::from_toml_str(&text, "sim").expect("valid model")
}

/// Simulated axes (each of its model's profile) for `model` on a new bus, and a driver.
pub fn rig_of(model: RobotModel, cfg: DriverConfig, clock: impl Fn(usize) -> (f64, f64)) -> Rig {
    let bus = VirtualBus::new(1_000_000);
    let k = steer_counts_per_rad(&model);
    let mut axes = Vec::new();
    for (i, w) in model.wheels.iter().enumerate() {
        let (offset, drift) = clock(2 * i);
        let mut drive = SimAxisConfig::new(w.drive_node.expect("node"));
        drive.profile = w.drive_axis_profile(&model.drive);
        drive.clock_offset_us = offset;
        drive.clock_drift_ppm = drift;
        let (offset, drift) = clock(2 * i + 1);
        let mut steer = SimAxisConfig::new(w.steer_node.expect("node"));
        steer.profile = w.steer_axis_profile(&model.drive);
        steer.clock_offset_us = offset;
        steer.clock_drift_ppm = drift;
        steer.light_barrier =
            Some(LightBarrier { at: barrier_edge(i) * k, width: 0.02 * k, period: std::f64::consts::TAU * k });
        axes.push((spawn_axis(&bus, drive), spawn_axis(&bus, steer)));
    }
    let driver = WheelCellDriver::new(bus.endpoint(), &model, cfg).expect("driver");
    Rig { bus, driver, axes, model }
}

/// Where wheel `i`'s light barrier edge is, from the steering's power-up position (rad).
pub fn barrier_edge(i: usize) -> f64 {
    0.3 + 0.7 * i as f64
}

/// After `reference`: every steering axis stands at its barrier edge plus β_os (β = 0); with
/// `counter_zeroed`, the drive's own counter also reads 0 at the edge (Elmo's PX, a CiA 402
/// drive's own homing), else it was never reset (the node keeps the edge as the axis's zero).
pub fn assert_steering_at_rest(r: &Rig, counter_zeroed: bool) {
    let k = steer_counts_per_rad(&r.model);
    for (i, ((_, steer), w)) in r.axes.iter().zip(&r.model.wheels).enumerate() {
        let o = steer.observe();
        let expected = (barrier_edge(i) + w.offset) * k;
        assert!((o.position - expected).abs() < 0.01 * k, "wheel {}: at {} want {expected}: {o:?}", w.id, o.position);
        if counter_zeroed {
            assert!((o.reported as f64 - w.offset * k).abs() < 0.01 * k, "wheel {}: reported {}", w.id, o.reported);
        }
    }
}

pub fn perfect_clock(_: usize) -> (f64, f64) {
    (0.0, 0.0)
}

/// Commands for wheel `i` at cycle `k`: a steering sine and a speed ramp.
pub fn profile(model: &RobotModel, k: u64) -> Vec<WheelCommand> {
    let t = k as f64 * 0.01;
    model
        .wheels
        .iter()
        .enumerate()
        .map(|(i, w)| WheelCommand {
            drive_angle: w.offset + 0.6 * (1.0 + 0.1 * i as f64) * (0.8 * t).sin(),
            omega: 8.0 * (0.5 * t).sin(),
        })
        .collect()
}

/// Arms the start 50 ms ahead and runs the cycles before it, which keep the clocks locked and
/// write nothing, every `cycle`; returns the start (master µs).
pub async fn start(r: &mut Rig, cycle: Duration) -> u64 {
    let start_us = r.driver.bus().micros() + 50_000;
    r.driver.arm_start(start_us).await.expect("armed");
    while r.driver.bus().micros() + 10_000 < start_us {
        let report = r.driver.read_actuals().await.expect("cycle");
        assert!(!report.wrote);
        tokio::time::sleep(cycle).await;
    }
    start_us
}
