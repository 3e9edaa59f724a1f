//! The wheel-cell driver against simulated Elmo drives on the virtual bus, with tokio's paused
//! clock: init, referencing, cyclic setpoints, starvation, clock lock, time-triggered start and
//! every injected fault.

mod support;

use mprd_common::RobotModel;
use mprd_drive::client::{CanOpenError, DriveFault};
use mprd_drive::driver::{DriverError, WheelCommand};
use mprd_drive::elmo::{self, Request, Value};
use mprd_drive::sim::SimFault;
use mprd_drive::virtual_bus::{FaultAction, FaultRule};
use mprd_drive::CanBus;
use std::time::Duration;
use support::{assert_steering_at_rest, perfect_clock, profile, rig, steer_counts_per_rad, Rig};
use tokio::time::Instant;

const TD: Duration = Duration::from_millis(10);

async fn start(r: &mut Rig) -> u64 {
    support::start(r, TD).await
}

async fn run(
    r: &mut Rig,
    cycles: std::ops::Range<u64>,
    mut commands: impl FnMut(u64) -> Option<Vec<WheelCommand>>,
) -> u64 {
    let mut underruns = 0;
    for k in cycles {
        let at = r.driver.cycle_instant(k).expect("armed");
        tokio::time::sleep_until(at).await;
        let c = commands(k);
        let report = r.driver.cycle(c.as_deref()).await.expect("cycle");
        underruns += report.underruns;
    }
    underruns
}

/// Two wheel cells with perfect clocks, initialised and armed to start.
async fn started() -> Rig {
    let mut r = rig(2, TD, perfect_clock);
    r.driver.init().await.expect("init");
    start(&mut r).await;
    r
}

/// Every wheel of `model` straight ahead at 10 rad/s, in every cycle.
fn straight(model: &RobotModel) -> impl Fn(u64) -> Option<Vec<WheelCommand>> + Copy + '_ {
    move |_| Some(model.wheels.iter().map(|w| WheelCommand { drive_angle: w.offset, omega: 10.0 }).collect())
}

fn faults(r: &mut Rig) -> Vec<DriveFault> {
    std::iter::from_fn(|| r.driver.take_fault()).collect()
}

#[tokio::test(start_paused = true)]
async fn six_wheel_cells_initialise_and_reference() {
    let mut r = rig(6, TD, perfect_clock);
    let report = r.driver.init().await.expect("init");
    assert_eq!(report.clocks.len(), 12);
    assert!(report.pairs <= 200);
    for c in &report.clocks {
        assert!(c.residual_us <= 5.0, "{c:?}");
    }
    for (d, s) in &r.axes {
        assert!(d.observe().operational && s.observe().operational);
    }
    r.driver.reference().await.expect("referenced");
    assert_steering_at_rest(&r, true);
}

#[tokio::test(start_paused = true)]
async fn a_thousand_cycles_follow_with_three_cycles_lag() {
    let mut r = rig(4, TD, perfect_clock);
    r.driver.init().await.expect("init");
    r.driver.reference().await.expect("referenced");
    start(&mut r).await;
    let model = r.model.clone();
    let mut setpoints: Vec<Vec<WheelCommand>> = Vec::new();
    let mut actual_angles: Vec<Vec<f64>> = Vec::new();
    let mut actual_speeds: Vec<Vec<f64>> = Vec::new();
    let mut underruns = 0;
    for k in 0..1000u64 {
        let at = r.driver.cycle_instant(k).expect("armed");
        tokio::time::sleep_until(at).await;
        let sp = profile(&model, k);
        let report = r.driver.cycle(Some(&sp)).await.expect("cycle");
        underruns += report.underruns;
        actual_angles.push(r.driver.actuals().iter().map(|a| a.drive_angle).collect());
        actual_speeds.push(r.driver.actuals().iter().map(|a| a.omega).collect());
        setpoints.push(sp);
    }
    assert_eq!(underruns, 0);
    let f = faults(&mut r);
    assert!(f.is_empty(), "{f:?}");
    for (d, s) in &r.axes {
        assert_eq!(d.observe().stale_rows, 0);
        assert_eq!(s.observe().stale_rows, 0);
    }
    // The actual drive angle at cycle k follows the setpoint of cycle k − 3 best.
    let rms = |lag: usize| {
        let mut sum = 0.0;
        let mut n = 0.0;
        for k in 50..1000 {
            for w in 0..model.wheels.len() {
                let e = actual_angles[k][w] - setpoints[k - lag][w].drive_angle;
                sum += e * e;
                n += 1.0;
            }
        }
        (sum / n).sqrt()
    };
    let (e2, e3, e4) = (rms(2), rms(3), rms(4));
    eprintln!("steering rms error by lag: 2: {e2:.5} rad, 3: {e3:.5} rad, 4: {e4:.5} rad; worst speed error follows");
    assert!(e3 < e2 && e3 < e4, "lag 2: {e2}, 3: {e3}, 4: {e4}");
    assert!(e3 < 0.002, "rms steering error at three cycles lag: {e3} rad");
    // Speeds: the measured speed over cycle k is the commanded speed of about three cycles back.
    let mut worst: f64 = 0.0;
    for k in 50..1000 {
        for w in 0..model.wheels.len() {
            worst = worst.max((actual_speeds[k][w] - setpoints[k - 3][w].omega).abs());
        }
    }
    eprintln!("worst speed error at three cycles lag: {worst:.4} rad/s");
    assert!(worst < 0.1, "worst speed error {worst} rad/s");
}

#[tokio::test(start_paused = true)]
async fn a_starved_table_is_detected_and_held() {
    let mut r = started().await;
    let model = r.model.clone();
    let fast = straight(&model);
    assert_eq!(run(&mut r, 0..50, fast).await, 0);

    // The source misses cycles: the driver holds, nothing is replayed.
    assert_eq!(run(&mut r, 50..60, |_| None).await, 0);
    let held = r.axes[0].0.observe().position;
    assert_eq!(run(&mut r, 60..65, |_| None).await, 0);
    let now = r.axes[0].0.observe().position;
    assert!((now - held).abs() < 1.0, "the wheel stands still: {held} then {now}");
    for (d, _) in &r.axes {
        assert_eq!(d.observe().stale_rows, 0);
    }

    // The writer stalls for five cycles: the guard row covers one, then the drive replays rows
    // of the previous lap — the simulator shows it — and the driver detects it on resuming.
    assert_eq!(run(&mut r, 65..80, fast).await, 0);
    for k in 80..85 {
        tokio::time::sleep_until(r.driver.cycle_instant(k).expect("armed")).await;
        r.driver.read_actuals().await.expect("cycle");
    }
    let replayed = r.axes[0].0.observe().stale_rows;
    assert!(replayed >= 3, "the simulator replays stale rows: {replayed}");
    let underruns = run(&mut r, 85..86, fast).await;
    assert!(underruns > 0);
    assert!(faults(&mut r).iter().any(|f| matches!(f, DriveFault::Underrun { .. })));
    // After resynchronising no row is stale any more.
    let before = r.axes[0].0.observe().stale_rows;
    assert_eq!(run(&mut r, 86..120, fast).await, 0);
    assert_eq!(r.axes[0].0.observe().stale_rows, before);
}

#[tokio::test(start_paused = true)]
async fn clocks_lock_from_one_second_and_two_hundred_ppm() {
    let clock = |i: usize| {
        let sign = if i.is_multiple_of(2) { 1.0 } else { -1.0 };
        (sign * 1_000_000.0 * (1.0 - 0.1 * (i / 2) as f64), -sign * 200.0)
    };
    let mut r = rig(3, TD, clock);
    let report = r.driver.init().await.expect("locks");
    assert!(report.pairs <= 200, "pairs {}", report.pairs);
    start(&mut r).await;
    let model = r.model.clone();
    assert_eq!(run(&mut r, 0..200, |k| Some(profile(&model, k))).await, 0);
    // Residual clock error after 2 s of cycles (one pair per cycle).
    let now = Instant::now();
    let master = r.driver.bus().micros_at(now) as f64;
    for (d, s) in &r.axes {
        for a in [d, s] {
            let error = a.drive_time_at(now) - master;
            assert!(error.abs() < 20.0, "clock error {error} µs");
        }
    }
    // The time-triggered begin happened at the same true instant everywhere.
    let begins: Vec<Instant> = r.axes.iter().flat_map(|(d, s)| [d, s]).filter_map(|a| a.observe().began_at).collect();
    assert_eq!(begins.len(), 6);
    let first = begins.iter().min().copied().expect("begins");
    let last = begins.iter().max().copied().expect("begins");
    assert!(last - first <= Duration::from_micros(400), "start skew {:?}", last - first);
}

#[tokio::test(start_paused = true)]
async fn injected_faults_surface() {
    let mut r = rig(3, TD, perfect_clock);
    r.driver.init().await.expect("init");
    r.driver.reference().await.expect("referenced");
    start(&mut r).await;
    let model = r.model.clone();
    let moving = |k: u64| Some(profile(&model, k));
    assert_eq!(run(&mut r, 0..30, moving).await, 0);
    let f = faults(&mut r);
    assert!(f.is_empty(), "{f:?}");

    // Steering blocked, wheel blocked, wheel free-rolling: following errors on those nodes.
    r.axes[0].1.set_fault(SimFault::Blocked);
    r.axes[1].0.set_fault(SimFault::Blocked);
    r.axes[2].0.set_fault(SimFault::FreeRolling);
    run(&mut r, 30..130, moving).await;
    let reported = faults(&mut r);
    for node in [2u8, 3, 5] {
        assert!(
            reported.iter().any(|f| matches!(f, DriveFault::FollowingError { node: n, .. } if *n == node)),
            "node {node} not reported: {reported:?}"
        );
    }

    // A drive fault: EMCY, and the motor cannot be switched on again.
    r.axes[0].0.set_fault(SimFault::DriveFault(0x2310));
    run(&mut r, 130..132, moving).await;
    let reported = faults(&mut r);
    assert!(reported
        .iter()
        .any(|f| matches!(f, DriveFault::Emergency { node: 1, emergency } if emergency.code == 0x2310)));
    let refused = r.driver.bus().elmo(1, Request::set(elmo::MO, 0, Value::Int(1)), Duration::from_millis(20)).await;
    assert!(matches!(refused, Err(CanOpenError::Refused { node: 1, code, .. }) if code == elmo::EC_MOTOR_OFF));

    // No answer: the cycle fails naming the node.
    r.axes[2].1.set_fault(SimFault::NoAnswer);
    tokio::time::sleep_until(r.driver.cycle_instant(133).expect("armed")).await;
    match r.driver.cycle(moving(133).as_deref()).await {
        Err(DriverError::CanOpen(CanOpenError::Timeout { node: 6, .. })) => {}
        other => panic!("expected a timeout of node 6, got {other:?}"),
    }
}

#[tokio::test(start_paused = true)]
async fn protocol_errors_are_typed() {
    let mut r = rig(1, TD, perfect_clock);
    r.driver.init().await.expect("init");
    let t = Duration::from_millis(50);
    let bus = r.driver.bus();
    assert!(matches!(
        bus.sdo_write(1, 0x2345, 0, 1, 4, t).await,
        Err(CanOpenError::SdoAbort { node: 1, index: 0x2345, code: mprd_drive::canopen::ABORT_NO_OBJECT, .. })
    ));
    assert!(matches!(bus.sdo_read(1, 0x1A00, 9, t).await, Err(CanOpenError::SdoAbort { .. })));
    assert_eq!(bus.sdo_read(1, 0x1A00, 0, t).await, Ok(3));
    assert!(matches!(
        bus.elmo(1, Request::set(elmo::MP, 4, Value::Int(300)), t).await,
        Err(CanOpenError::Refused { code: elmo::EC_RANGE, .. })
    ));
    assert!(matches!(bus.elmo(1, Request::query(*b"XX", 0), t).await, Err(CanOpenError::Refused { .. })));
    assert!(matches!(bus.elmo(99, Request::query(elmo::SR, 0), t).await, Err(CanOpenError::Timeout { node: 99, .. })));
}

#[tokio::test(start_paused = true)]
async fn missing_light_barrier_is_reported() {
    let mut r = rig(1, TD, perfect_clock);
    r.driver.init().await.expect("init");
    r.axes[0].1.set_fault(SimFault::Blocked);
    match r.driver.reference().await {
        Err(DriverError::ReferenceNotFound { wheel: 1, node: 2 }) => {}
        other => panic!("expected ReferenceNotFound, got {other:?}"),
    }
}

#[tokio::test(start_paused = true)]
async fn bad_cycle_times_are_refused() {
    let model = support::model(1);
    let bus = mprd_drive::virtual_bus::VirtualBus::new(1_000_000);
    for td in [Duration::from_micros(1000), Duration::from_millis(110), Duration::ZERO] {
        let cfg = mprd_drive::driver::DriverConfig::new(td);
        let r = mprd_drive::driver::WheelCellDriver::new(bus.endpoint(), &model, cfg);
        assert!(matches!(r, Err(DriverError::Config(_))), "{td:?} accepted");
    }
}

#[tokio::test(start_paused = true)]
async fn heartbeats_report_state_changes() {
    let mut r = rig(1, TD, perfect_clock);
    r.driver.init().await.expect("init");
    let t = Duration::from_millis(50);
    let bus = r.driver.bus();
    bus.sdo_write(1, mprd_drive::canopen::HEARTBEAT_TIME, 0, 20, 2, t).await.expect("heartbeat on");
    bus.watch_states = true;
    bus.pump_for(Instant::now() + Duration::from_millis(100)).await.expect("pump");
    assert_eq!(bus.node(1).state, Some(mprd_drive::canopen::NmtState::Operational));
    bus.nmt(mprd_drive::canopen::NmtCommand::Stop, 1).await.expect("nmt");
    bus.pump_for(Instant::now() + Duration::from_millis(100)).await.expect("pump");
    let f = faults(&mut r);
    assert!(
        f.iter().any(|f| matches!(f, DriveFault::State { node: 1, state: mprd_drive::canopen::NmtState::Stopped })),
        "{f:?}"
    );
}

#[tokio::test(start_paused = true)]
async fn a_start_after_a_silent_bus_begins_on_time_and_late_wakeups_stay_on_the_grid() {
    // Drive clocks that drift: their phase is corrected at every SYNC pair.
    let clock = |i: usize| (50_000.0 * (i as f64 + 1.0), if i.is_multiple_of(2) { 80.0 } else { -60.0 });
    let mut r = rig(2, TD, clock);
    r.driver.init().await.expect("init");
    r.driver.reference().await.expect("referenced");
    // Armed 300 ms ahead, then nothing on the bus until the first cycle.
    let start_us = r.driver.bus().micros() + 300_000;
    r.driver.arm_start(start_us).await.expect("armed");
    let start_at = r.driver.bus().instant_of(start_us);
    let model = r.model.clone();
    let mut worst: f64 = 0.0;
    let mut sent: Vec<Vec<WheelCommand>> = Vec::new();
    for k in 0..300u64 {
        // The node wakes up to 5 ms late (a busy machine), sometimes right at the next boundary.
        let late = Duration::from_micros(k * 7919 % 5000);
        tokio::time::sleep_until(r.driver.cycle_instant(k).expect("armed") + late).await;
        let sp = profile(&model, k);
        let report = r.driver.cycle(Some(&sp)).await.expect("cycle");
        assert_eq!(report.underruns, 0, "cycle {k}");
        sent.push(sp);
        if k >= 50 {
            for (w, a) in r.driver.actuals().iter().enumerate() {
                worst = worst.max((a.omega - sent[k as usize - 3][w].omega).abs());
            }
        }
    }
    for (d, s) in &r.axes {
        for a in [d, s] {
            let o = a.observe();
            assert_eq!(o.stale_rows, 0);
            let began = o.began_at.expect("began");
            let error = if began > start_at { began - start_at } else { start_at - began };
            assert!(error <= Duration::from_micros(500), "began {error:?} off the armed start");
        }
    }
    // Speeds are measured over the true SYNC interval, so a late wakeup only shifts the window
    // (by up to 5 ms along the accelerating profile); over the nominal T_d the same jitter would
    // read as up to 50 % of the speed.
    assert!(worst < 0.3, "worst speed error {worst} rad/s");
}

#[tokio::test(start_paused = true)]
async fn a_cycle_that_misses_its_write_is_counted_when_the_guard_row_holds() {
    let mut r = started().await;
    let model = r.model.clone();
    let fast = straight(&model);
    assert_eq!(run(&mut r, 0..40, fast).await, 0);
    // Cycle 40 reads but writes nothing (its process stalled): the drive meets the guard copy and
    // stands for one row. No old row is replayed, but the hold is reported.
    tokio::time::sleep_until(r.driver.cycle_instant(40).expect("armed")).await;
    r.driver.read_actuals().await.expect("cycle");
    let underruns = run(&mut r, 41..45, fast).await;
    assert!(underruns >= 1, "the held row is counted");
    assert!(faults(&mut r).iter().any(|f| matches!(f, DriveFault::Underrun { .. })));
    for (d, s) in &r.axes {
        assert_eq!(d.observe().stale_rows + s.observe().stale_rows, 0);
    }
    // Back in step, nothing more is counted.
    assert_eq!(run(&mut r, 45..80, fast).await, 0);
}

#[tokio::test(start_paused = true)]
async fn a_writer_held_for_laps_of_the_table_catches_up_without_a_jump() {
    let mut r = started().await;
    let model = r.model.clone();
    let fast = straight(&model);
    let wheel = |r: &Rig| r.axes[0].0.observe().position;
    assert_eq!(run(&mut r, 0..40, fast).await, 0);
    let a = wheel(&r);
    assert_eq!(run(&mut r, 40..80, fast).await, 0);
    let normal = wheel(&r) - a;
    // The process is held for 35 cycles (three and a half laps of the 10-row table), then runs
    // the cycles it missed back to back, as the node's loop does after a stall.
    tokio::time::sleep_until(r.driver.cycle_instant(115).expect("armed")).await;
    let mut underruns = 0;
    for _ in 80..115 {
        underruns += r.driver.cycle(fast(0).as_deref()).await.expect("cycle").underruns;
    }
    assert!(underruns > 0, "the stall is counted");
    assert!(faults(&mut r).iter().any(|f| matches!(f, DriveFault::Underrun { .. })));
    // Back in step: the driver knows which lap the drives are in (nothing more is counted or
    // replayed), and the repeated cycles did not add their steps to the wheel at once.
    let stale = r.axes[0].0.observe().stale_rows;
    let b = wheel(&r);
    let since = r.driver.bus().micros();
    assert_eq!(run(&mut r, 115..155, fast).await, 0);
    assert_eq!(run(&mut r, 155..195, fast).await, 0);
    assert_eq!(r.axes[0].0.observe().stale_rows, stale, "no row replayed after the catch-up");
    let after = wheel(&r) - b;
    assert!(faults(&mut r).is_empty(), "no fault after the catch-up");
    // The catch-up itself took a few cycles of bus time: compare at equal times.
    let cycles = (r.driver.bus().micros() - since) as f64 / TD.as_micros() as f64;
    let expected = normal / 40.0 * cycles;
    assert!(
        (after - expected).abs() < 0.05 * expected,
        "{cycles:.1} cycles turned the wheel {after} counts, not {expected}"
    );
}

#[tokio::test(start_paused = true)]
async fn late_actual_values_do_not_stop_the_rows_and_a_silent_drive_fails() {
    let mut r = started().await;
    let model = r.model.clone();
    let fast = straight(&model);
    assert_eq!(run(&mut r, 0..40, fast).await, 0);
    // (The steering axes swing to the wheels' offsets first, past the following limit.)
    faults(&mut r);
    assert_eq!(run(&mut r, 40..60, fast).await, 0);
    assert!(faults(&mut r).is_empty());
    let tpdo1 = |n: u16| mprd_drive::canopen::TPDO1_BASE + n;
    let lose = |count: u32| FaultRule {
        ids: tpdo1(2)..=tpdo1(2),
        action: FaultAction::Drop,
        probability: 1.0,
        remaining: Some(count),
    };
    // Two cycles without node 2's actual values: the rows go on from the schedule, nothing is
    // held, counted or replayed.
    r.bus.add_fault(lose(2));
    assert_eq!(run(&mut r, 60..100, fast).await, 0);
    let f = faults(&mut r);
    assert!(f.is_empty(), "{f:?}");
    for (d, s) in &r.axes {
        assert_eq!(d.observe().stale_rows + s.observe().stale_rows, 0);
    }
    // A drive silent for three cycles fails the cycle, naming it.
    r.bus.clear_faults();
    r.bus.add_fault(lose(3));
    let mut result = Ok(0);
    for k in 100..103 {
        tokio::time::sleep_until(r.driver.cycle_instant(k).expect("armed")).await;
        result = r.driver.cycle(fast(k).as_deref()).await.map(|c| c.underruns);
    }
    assert!(matches!(result, Err(DriverError::CanOpen(CanOpenError::Timeout { node: 2, .. }))), "{result:?}");
}

#[tokio::test(start_paused = true)]
async fn a_reference_search_held_past_the_barrier_searches_on() {
    let mut r = rig(1, TD, perfect_clock);
    r.driver.init().await.expect("init");
    let k = steer_counts_per_rad(&r.model);
    let offset = r.model.wheels[0].offset;
    let steer = r.axes[0].1.clone();
    {
        let mut search = Box::pin(r.driver.reference());
        // Searching at 0.5 rad/s, the axis meets its barrier (0.3 rad ahead, 0.02 rad wide)
        // after about 0.6 s. The process is not run from 0.5 s to 0.8 s: the barrier passes
        // unseen. The search covers one and a half turns of the cage and meets it again.
        tokio::select! {
            done = &mut search => panic!("the search ended before the barrier: {done:?}"),
            _ = tokio::time::sleep(Duration::from_millis(500)) => {}
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
        search.await.expect("referenced one turn later");
    }
    let o = steer.observe();
    // Referenced on the barrier one turn on, then turned to β = 0.
    assert!((o.reported as f64 - offset * k).abs() < 0.01 * k, "reported {} want {}", o.reported, offset * k);
    let barrier = (0.3 + std::f64::consts::TAU) * k;
    assert!((o.position - (barrier + offset * k)).abs() < 0.01 * k, "at {} want {}", o.position, barrier + offset * k);
}

#[tokio::test(start_paused = true)]
async fn drives_whose_node_heartbeat_stops_quick_stop_on_their_own() {
    use mprd_drive::canopen::{CONTROLLER_NODE, EMCY_HEARTBEAT};
    use mprd_drive::heartbeat::{producer_period, HeartbeatProducer};
    let mut r = rig(2, TD, perfect_clock);
    let consumer = r.driver.config().heartbeat_consumer;
    assert_eq!(consumer, Duration::from_millis(30), "three 10 ms cycles, at least 30 ms");
    let producer = HeartbeatProducer::spawn(r.bus.endpoint(), CONTROLLER_NODE, producer_period(consumer));
    r.driver.init().await.expect("init");
    let t = Duration::from_millis(50);
    let entry = r.driver.bus().sdo_read(1, mprd_drive::canopen::HEARTBEAT_CONSUMER, 1, t).await;
    assert_eq!(entry, Ok(0x007F_001E), "node 127, 30 ms");
    r.driver.reference().await.expect("referenced");
    start(&mut r).await;
    let model = r.model.clone();
    // While the heartbeat beats, nothing stops: a hundred cycles at 10 rad/s.
    assert_eq!(run(&mut r, 0..100, straight(&model)).await, 0);
    let f = faults(&mut r);
    assert!(f.is_empty(), "{f:?}");
    let moving: Vec<f64> = r.axes.iter().map(|(d, _)| d.observe().position).collect();

    // The node dies (its heartbeat stops) but its rows still come: the drives stop regardless.
    drop(producer);
    let dropped = Instant::now();
    run(&mut r, 100..140, straight(&model)).await;
    let reported = faults(&mut r);
    for (drive, steer) in &r.axes {
        for axis in [drive, steer] {
            let o = axis.observe();
            assert_eq!((o.heartbeat_losses, o.quick_stops), (1, 1), "{o:?}");
            assert_eq!(o.heartbeat_consumer_ms, 30);
            // Detected at the first 0.4 ms tick past the consumer time, never before it.
            assert!((0.030..=0.0305).contains(&o.heartbeat_silence_s), "{o:?}");
            let braking = o.quick_stop_from_counts_per_s.abs() / mprd_drive::sim::MotorParams::default().max_accel;
            let total = o.standstill_after_heartbeat_s.unwrap_or_else(|| panic!("not standing: {o:?}"));
            // The speed ramp ends on a 0.4 ms tick.
            assert!(total <= 0.0305 + braking + 0.0004, "{total} s after the last heartbeat: {o:?}");
            assert!(!o.pt_running);
        }
        let node = drive.observe();
        assert!(node.quick_stop_from_counts_per_s.abs() > 10_000.0, "the wheel was rolling: {node:?}");
    }
    for node in 1..=4u8 {
        assert!(
            reported.iter().any(|f| matches!(f, DriveFault::Emergency { node: n, emergency }
                if *n == node && emergency.code == EMCY_HEARTBEAT)),
            "no heartbeat EMCY from node {node}: {reported:?}"
        );
    }
    // The wheels stand, although rows kept coming.
    let stood: Vec<f64> = r.axes.iter().map(|(d, _)| d.observe().position).collect();
    run(&mut r, 140..160, straight(&model)).await;
    let still: Vec<f64> = r.axes.iter().map(|(d, _)| d.observe().position).collect();
    assert_eq!(stood, still, "moved after the quick stop (from {moving:?})");
    assert!(dropped.elapsed() >= Duration::from_millis(400));
}

#[tokio::test(start_paused = true)]
async fn the_simulated_drive_answers_as_a_cia_301_device() {
    use mprd_drive::canopen::{self, NmtCommand};
    let mut r = rig(1, TD, perfect_clock);
    let mut listener = r.bus.endpoint();
    r.driver.init().await.expect("init");
    let t = Duration::from_millis(50);
    let bus = r.driver.bus();
    assert_eq!(bus.sdo_read(1, 0x1000, 0, t).await, Ok(0x0002_0192));
    assert_eq!(bus.sdo_read(1, canopen::IDENTITY, 0, t).await, Ok(4));
    assert_eq!(bus.sdo_read(1, canopen::IDENTITY, 1, t).await, Ok(mprd_drive::sim::ELMO_VENDOR_ID));
    assert_eq!(bus.sdo_read(1, canopen::IDENTITY, 4, t).await, Ok(1), "serial number: the node id");
    assert!(matches!(
        bus.sdo_read(1, canopen::IDENTITY, 5, t).await,
        Err(CanOpenError::SdoAbort { code: canopen::ABORT_NO_SUBINDEX, .. })
    ));
    assert!(matches!(
        bus.sdo_write(1, canopen::IDENTITY, 1, 7, 4, t).await,
        Err(CanOpenError::SdoAbort { code: canopen::ABORT_READ_ONLY, .. })
    ));
    assert_eq!(bus.sdo_read(1, canopen::HEARTBEAT_CONSUMER, 0, t).await, Ok(1));
    assert_ne!(bus.sdo_read(1, canopen::HEARTBEAT_CONSUMER, 1, t).await, Ok(0));
    // A reset: a boot-up message, and the communication objects back to their defaults.
    bus.nmt(NmtCommand::ResetCommunication, 1).await.expect("nmt");
    let boot = loop {
        let tf = tokio::time::timeout(Duration::from_millis(100), listener.recv()).await;
        let f = tf.expect("a frame within 100 ms").expect("bus").frame;
        if f.id() == canopen::HEARTBEAT_BASE + 1 {
            break f;
        }
    };
    assert_eq!(boot.data(), &[0x00], "boot-up");
    assert_eq!(bus.sdo_read(1, canopen::HEARTBEAT_CONSUMER, 1, t).await, Ok(0));
    assert_eq!(bus.sdo_read(1, canopen::HEARTBEAT_TIME, 0, t).await, Ok(0));
}

#[tokio::test(start_paused = true)]
async fn init_forgets_the_heartbeat_misses_of_a_pause_between_two_drive_objects() {
    use mprd_drive::canopen::{CONTROLLER_NODE, EMCY_HEARTBEAT};
    use mprd_drive::heartbeat::{producer_period, HeartbeatProducer};
    let mut r = rig(1, TD, perfect_clock);
    let period = producer_period(r.driver.config().heartbeat_consumer);
    let first = HeartbeatProducer::spawn(r.bus.endpoint(), CONTROLLER_NODE, period);
    r.driver.init().await.expect("init");
    tokio::time::sleep(Duration::from_millis(50)).await;
    // The node's heartbeat pauses longer than the consumer time: both drives miss it.
    drop(first);
    tokio::time::sleep(Duration::from_millis(100)).await;
    let _second = HeartbeatProducer::spawn(r.bus.endpoint(), CONTROLLER_NODE, period);
    r.driver.init().await.expect("init again");
    assert!(r.axes.iter().all(|(d, s)| d.observe().heartbeat_losses == 1 && s.observe().heartbeat_losses == 1));
    let f = faults(&mut r);
    assert!(
        !f.iter().any(|f| matches!(f, DriveFault::Emergency { emergency, .. } if emergency.code == EMCY_HEARTBEAT)),
        "{f:?}"
    );
    assert!(!r.driver.bus().node(1).faulted && !r.driver.bus().node(2).faulted);
    // And the drives drive again.
    r.driver.reference().await.expect("referenced");
    start(&mut r).await;
    let model = r.model.clone();
    assert_eq!(run(&mut r, 0..50, straight(&model)).await, 0);
    let f = faults(&mut r);
    assert!(f.is_empty(), "{f:?}");
}
