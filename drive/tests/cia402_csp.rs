//! CiA 402 CSP drives (`profile = "cia402_csp"`) against the simulated CSP drive on the virtual
//! bus, with tokio's paused clock: the state machine, the PDO mapping, homing on the light
//! barrier and by the drive's own method, one target per SYNC, the drive delay measured against
//! Elmo PT in one run, axes of both profiles in one robot, fault reset, and the quick stop when
//! the node's heartbeat stops.

mod support;

use mprd_common::RobotModel;
use mprd_drive::cia402;
use mprd_drive::client::DriveFault;
use mprd_drive::driver::{DriverConfig, DriverError, WheelCommand};
use mprd_drive::sim::SimFault;
use std::time::Duration;
use support::{assert_steering_at_rest, model_with, perfect_clock, profile, rig_of, steer_counts_per_rad, Rig};

const TD: Duration = Duration::from_millis(10);
const CSP: &str = "profile = \"cia402_csp\"";

fn csp_rig(n: usize, drive: &str) -> Rig {
    rig_of(model_with(n, drive, ""), DriverConfig::new(TD), perfect_clock)
}

async fn start(r: &mut Rig) -> u64 {
    support::start(r, TD).await
}

/// Drives `cycles` cycles of [`profile`]; returns per cycle the setpoints and the actual drive
/// angles and wheel angles.
async fn drive_profile(r: &mut Rig, cycles: u64) -> (Vec<Vec<WheelCommand>>, Vec<Vec<f64>>, Vec<Vec<f64>>) {
    let model = r.model.clone();
    let (mut setpoints, mut angles, mut wheels) = (Vec::new(), Vec::new(), Vec::new());
    for k in 0..cycles {
        tokio::time::sleep_until(r.driver.cycle_instant(k).expect("armed")).await;
        let sp = profile(&model, k);
        let report = r.driver.cycle(Some(&sp)).await.expect("cycle");
        assert_eq!(report.underruns, 0, "cycle {k}");
        angles.push(r.driver.actuals().iter().map(|a| a.drive_angle).collect());
        wheels.push(r.driver.actuals().iter().map(|a| a.wheel_angle).collect());
        setpoints.push(sp);
    }
    (setpoints, angles, wheels)
}

/// The delay (cycles, to 0.05) by which the measured drive angles best follow the setpoints:
/// the shift d that minimises the rms of actual(k) − setpoint(k − d), the setpoints
/// interpolated linearly between cycles. Returns (delay, rms at it).
fn measured_delay(setpoints: &[Vec<WheelCommand>], actual: &[Vec<f64>]) -> (f64, f64) {
    let at = |k: f64, w: usize| {
        let i = (k.floor() as usize).min(setpoints.len() - 2);
        let u = k - i as f64;
        setpoints[i][w].drive_angle * (1.0 - u) + setpoints[i + 1][w].drive_angle * u
    };
    let rms = |d: f64| {
        let (mut sum, mut n) = (0.0, 0.0);
        for (k, a) in actual.iter().enumerate().skip(50) {
            for (w, v) in a.iter().enumerate() {
                let e = v - at(k as f64 - d, w);
                sum += e * e;
                n += 1.0;
            }
        }
        (sum / n).sqrt()
    };
    (0..=100)
        .map(|i| i as f64 * 0.05)
        .map(|d| (d, rms(d)))
        .fold((0.0, f64::INFINITY), |b, c| if c.1 < b.1 { c } else { b })
}

#[tokio::test(start_paused = true)]
async fn csp_drives_are_enabled_by_the_state_machine_and_homed_on_the_light_barrier() {
    let mut r = csp_rig(3, CSP);
    let report = r.driver.init().await.expect("init");
    assert_eq!((report.pairs, report.clocks.len()), (0, 0), "CSP drives act on SYNC: no clock to lock");
    let t = Duration::from_millis(50);
    for (d, s) in &r.axes {
        for axis in [d, s] {
            let o = axis.observe();
            assert!(o.operational);
            assert_eq!(o.cia402_states, ["ready to switch on", "switched on", "operation enabled"], "{o:?}");
        }
    }
    let bus = r.driver.bus();
    assert_eq!(bus.sdo_read(2, cia402::MODES_DISPLAY, 0, t).await, Ok(8));
    assert_eq!(bus.sdo_read(2, cia402::COMM_CYCLE_PERIOD, 0, t).await, Ok(10_000), "0x1006 = T_d");
    assert_eq!(bus.sdo_read(2, cia402::RPDO1_MAPPING, 1, t).await, Ok(cia402::MAP_CONTROLWORD));
    assert_eq!(bus.sdo_read(2, cia402::RPDO1_MAPPING, 2, t).await, Ok(cia402::MAP_TARGET_POSITION));
    assert_eq!(bus.sdo_read(2, cia402::RPDO1_COMM, 1, t).await, Ok(0x202), "RPDO1 valid");
    assert_eq!(bus.sdo_read(2, 0x1A00, 1, t).await, Ok(cia402::MAP_STATUSWORD));
    assert_eq!(bus.sdo_read(2, 0x1A00, 2, t).await, Ok(0x6064_0020));
    assert_eq!(bus.sdo_read(2, 0x1800, 2, t).await, Ok(1), "TPDO1 on every SYNC");
    let sw = bus.sdo_read(2, cia402::STATUSWORD, 0, t).await.expect("statusword") as u16;
    assert_eq!(cia402::State::of(sw), cia402::State::OperationEnabled);

    r.driver.reference().await.expect("referenced");
    // The node homed on the barrier: the drive's own counter was never reset.
    assert_steering_at_rest(&r, false);
    for a in r.driver.actuals() {
        assert!(a.beta.abs() < 0.01, "β after reference: {a:?}");
    }
}

#[tokio::test(start_paused = true)]
async fn csp_follows_one_target_per_sync_two_cycles_behind_where_elmo_pt_is_three() {
    let mut table = String::from("profile      delay (cycles)  rms at it (rad)\n");
    let mut delays = Vec::new();
    for drive in ["", CSP] {
        let mut r = csp_rig(3, drive);
        r.driver.init().await.expect("init");
        r.driver.reference().await.expect("referenced");
        start(&mut r).await;
        // Where each steering axis's zero (its barrier edge) is on the drive's own counter: the
        // node keeps it, and adds it to every target.
        let ks = steer_counts_per_rad(&r.model);
        let origins: Vec<f64> = r
            .axes
            .iter()
            .zip(r.driver.actuals())
            .map(|((_, s), a)| s.observe().reported as f64 - a.drive_angle * ks)
            .collect();
        let syncs_before: Vec<(u64, u64)> =
            r.axes.iter().map(|(d, _)| (d.observe().csp_syncs, d.observe().csp_rpdos)).collect();
        let (setpoints, angles, wheels) = drive_profile(&mut r, 600).await;
        let f: Vec<DriveFault> = std::iter::from_fn(|| r.driver.take_fault()).collect();
        assert!(f.is_empty(), "{f:?}");
        let (delay, rms) = measured_delay(&setpoints, &angles);
        let name = if drive.is_empty() { "elmo_pt" } else { "cia402_csp" };
        table += &format!("{name:<12} {delay:>14.2} {rms:>16.5}\n");
        delays.push(delay);
        assert!(rms < 0.002, "{name}: rms {rms} rad at delay {delay}");
        if !drive.is_empty() {
            // A target on every SYNC of the drive: each cycle's RPDO1 is taken over at the next
            // SYNC, so every SYNC of the run but its first took one.
            for ((d, s), (syncs, rpdos)) in r.axes.iter().zip(syncs_before) {
                let o = d.observe();
                assert_eq!((o.csp_syncs - syncs, o.csp_rpdos - rpdos), (600, 599), "{o:?}");
                assert_eq!(s.observe().csp_syncs, o.csp_syncs, "one SYNC for all");
            }
            // The last target taken over (cycle 598's), in counts, is the IK's wheel speeds
            // integrated from where the wheel stood: ω·T_d per cycle, extrapolated by the SYNC's
            // phase after the cycle boundary (a tenth of its last step).
            let phase = r.driver.config().sync_phase.as_secs_f64() / TD.as_secs_f64();
            let kw = r.model.drive.wheel_counts_per_rev / std::f64::consts::TAU;
            for (i, (d, _)) in r.axes.iter().enumerate() {
                let stood = wheels[0][i] * kw;
                let step = |k: usize| setpoints[k][i].omega * TD.as_secs_f64() * kw;
                let ik = stood + (0..599).map(step).sum::<f64>() + phase * step(598);
                let last = d.observe().csp_last_target.expect("a target") as f64;
                assert!((last - ik).abs() < 2.0, "wheel {i}: target {last}, IK {ik}");
            }
            // And the steering's, the IK's angle of cycle 598 in counts from the axis's zero.
            for (i, (_, s)) in r.axes.iter().enumerate() {
                let last = s.observe().csp_last_target.expect("a target") as f64;
                let angle = |k: usize| setpoints[k][i].drive_angle * ks;
                let ik = angle(598) + phase * (angle(598) - angle(597)) + origins[i];
                assert!((last - ik).abs() < 2.0, "steering {i}: target {last}, IK {ik}");
            }
        }
    }
    eprintln!("measured drive delay, T_d = 10 ms, one run:\n{table}");
    assert!((delays[0] - 3.0).abs() < 0.5, "Elmo PT delay {} cycles\n{table}", delays[0]);
    assert!((delays[1] - 2.0).abs() < 0.5, "CSP delay {} cycles\n{table}", delays[1]);
}

#[tokio::test(start_paused = true)]
async fn a_robot_with_axes_of_both_profiles_moves_them_in_step() {
    // Elmo wheels, CSP steering: the CSP axes are held back one cycle, to the Elmo axes' lag.
    let model = model_with(3, "", "steer_profile = \"cia402_csp\"");
    assert_eq!(model.drive_lag_cycles(0), 3);
    let mut r = rig_of(model, DriverConfig::new(TD), perfect_clock);
    let report = r.driver.init().await.expect("init");
    assert_eq!(report.clocks.len(), 3, "only the Elmo axes have clocks to lock");
    r.driver.reference().await.expect("referenced");
    start(&mut r).await;
    let (setpoints, angles, _) = drive_profile(&mut r, 400).await;
    let (delay, rms) = measured_delay(&setpoints, &angles);
    assert!((delay - 3.0).abs() < 0.5 && rms < 0.002, "steering delay {delay} cycles, rms {rms}");

    // A formation lag shorter than the robot's own is refused.
    let mut cfg = DriverConfig::new(TD);
    cfg.lag_cycles = Some(2);
    let model = model_with(1, "", "steer_profile = \"cia402_csp\"");
    let bus = mprd_drive::virtual_bus::VirtualBus::new(1_000_000);
    let e = mprd_drive::driver::WheelCellDriver::new(bus.endpoint(), &model, cfg).err().expect("refused");
    assert!(e.to_string().contains("shorter than its own drives' 3"), "{e}");
}

#[tokio::test(start_paused = true)]
async fn the_drives_own_homing_method_homes_the_steering() {
    let mut r = csp_rig(2, &format!("{CSP}\nhoming_method = 19"));
    r.driver.init().await.expect("init");
    r.driver.reference().await.expect("referenced");
    // The drive's own counter is 0 at home.
    assert_steering_at_rest(&r, true);
    // A method the drive does not have: a homing error, named.
    let mut r = csp_rig(1, &format!("{CSP}\nhoming_method = 1"));
    r.driver.init().await.expect("init");
    let e = r.driver.reference().await.expect_err("no such method");
    assert!(e.to_string().contains("homing method 1 failed"), "{e}");
}

#[tokio::test(start_paused = true)]
async fn a_faulted_drive_is_reset_where_the_fault_is_gone_and_named_where_it_is_not() {
    let mut r = csp_rig(1, CSP);
    r.axes[0].0.set_fault(SimFault::DriveFault(0x2310));
    tokio::time::sleep(Duration::from_millis(5)).await;
    let e = r.driver.init().await.expect_err("still in fault");
    assert!(matches!(&e, DriverError::State(m) if m.contains("node 1 is in fault")), "{e}");
    r.axes[0].0.set_fault(SimFault::None);
    tokio::time::sleep(Duration::from_millis(5)).await;
    r.driver.init().await.expect("reset and enabled");
    let o = r.axes[0].0.observe();
    assert_eq!(
        o.cia402_states,
        ["fault", "switch on disabled", "ready to switch on", "switched on", "operation enabled"],
        "{o:?}"
    );
}

#[tokio::test(start_paused = true)]
async fn csp_drives_whose_node_heartbeat_stops_quick_stop_on_their_own() {
    use mprd_drive::canopen::{CONTROLLER_NODE, EMCY_HEARTBEAT};
    use mprd_drive::heartbeat::{producer_period, HeartbeatProducer};
    let mut r = csp_rig(2, CSP);
    let consumer = r.driver.config().heartbeat_consumer;
    let producer = HeartbeatProducer::spawn(r.bus.endpoint(), CONTROLLER_NODE, producer_period(consumer));
    r.driver.init().await.expect("init");
    r.driver.reference().await.expect("referenced");
    start(&mut r).await;
    let model: RobotModel = r.model.clone();
    let straight =
        |_| Some(model.wheels.iter().map(|w| WheelCommand { drive_angle: w.offset, omega: 10.0 }).collect::<Vec<_>>());
    for k in 0..100 {
        tokio::time::sleep_until(r.driver.cycle_instant(k).expect("armed")).await;
        r.driver.cycle(straight(k).as_deref()).await.expect("cycle");
    }
    drop(producer);
    for k in 100..140 {
        tokio::time::sleep_until(r.driver.cycle_instant(k).expect("armed")).await;
        // The targets keep coming; the drives stop regardless.
        let _ = r.driver.cycle(straight(k).as_deref()).await;
    }
    let reported: Vec<DriveFault> = std::iter::from_fn(|| r.driver.take_fault()).collect();
    for (drive, steer) in &r.axes {
        for axis in [drive, steer] {
            let o = axis.observe();
            assert_eq!((o.heartbeat_losses, o.quick_stops), (1, 1), "{o:?}");
            assert!((0.030..=0.0305).contains(&o.heartbeat_silence_s), "{o:?}");
            let braking = o.quick_stop_from_counts_per_s.abs() / mprd_drive::sim::MotorParams::default().max_accel;
            let total = o.standstill_after_heartbeat_s.unwrap_or_else(|| panic!("not standing: {o:?}"));
            assert!(total <= 0.0305 + braking + 0.0004, "{total} s: {o:?}");
            // The profile's own sequence: quick stop active, then switch on disabled.
            assert!(o.cia402_states.ends_with(&["quick stop active", "switch on disabled"]), "{o:?}");
        }
        assert!(drive.observe().quick_stop_from_counts_per_s.abs() > 10_000.0, "the wheel was rolling");
    }
    for node in 1..=4u8 {
        assert!(
            reported.iter().any(|f| matches!(f, DriveFault::Emergency { node: n, emergency }
                if *n == node && emergency.code == EMCY_HEARTBEAT)),
            "no heartbeat EMCY from node {node}: {reported:?}"
        );
    }
}

#[tokio::test(start_paused = true)]
async fn a_csp_drive_that_never_answers_is_named_within_the_sdo_timeout() {
    let mut r = csp_rig(2, CSP);
    r.axes[1].1.set_fault(SimFault::NoAnswer);
    tokio::time::sleep(Duration::from_millis(5)).await;
    let began = tokio::time::Instant::now();
    let e = r.driver.init().await.expect_err("node 4 is silent");
    assert!(e.to_string().contains("node 4: no answer to SDO"), "{e}");
    assert!(began.elapsed() < Duration::from_secs(2), "{:?}", began.elapsed());
}
