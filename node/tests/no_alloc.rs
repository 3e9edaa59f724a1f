//! The node's own per-cycle path must not allocate: the master's planner (align sequence, path
//! tracking, segments, teleop limits, feasibility), the encoding of ξ_m and of the robot's state
//! into reused fixed buffers, and reading master time from the shared clock fit. A counting
//! global allocator proves it; each thread counts its own allocations while its flag is set.

use mprd_common::align::AlignLimits;
use mprd_common::clock::ClockFit;
use mprd_common::messages::{
    CommandSource, PlanSettings, Segment, Settings, TeleopCommand, TeleopSettings, WheelSample,
};
use mprd_common::motion::CommandSpace;
use mprd_common::path::{DriveMode, Piece};
use mprd_common::subspace::{Subspace, DEFAULT_TOLERANCE};
use mprd_common::tracking::TrackingMethod;
use mprd_common::Pose2;
use mprd_node::clock::{MasterTime, NodeClock, SharedClockFit};
use mprd_node::runtime::outbox::{Encoded, RobotStateView, XiWindowView};
use mprd_node::runtime::planner::Planner;
use nalgebra::Vector3;
use std::sync::Arc;
use std::time::Instant;

#[path = "../../common/tests/counting_alloc/mod.rs"]
mod counting_alloc;

use counting_alloc::{count, Counting};

#[global_allocator]
static GLOBAL: Counting = Counting;

fn settings(source: CommandSource) -> Settings {
    Settings { cycle_us: 10_000, lookahead: 5, align_cycles: 30, source, ..Settings::default() }
}

fn planners() -> Vec<Planner> {
    let path = PlanSettings {
        start: [0.0, 0.0, 0.0],
        pieces: vec![Piece::Line { length: 0.5 }, Piece::Arc { radius: 0.5, angle: 1.0 }],
        speed: 0.3,
        accel: 0.4,
        decel: 0.4,
        mode: DriveMode::Tangent,
        tracking: TrackingMethod::Planned { horizon: 0.3 },
        initial_heading: Some(0.5),
        steering: Vec::new(),
    };
    let sources = [
        CommandSource::Path(path),
        CommandSource::Segments(vec![Segment { xi: [0.2, 0.1, 0.0], cycles: 100 }]),
        CommandSource::Teleop(TeleopSettings { max: [0.5, 0.5, 1.0], accel: [1.0, 1.0, 2.0], timeout_ms: 500 }),
    ];
    // B_m without sideways motion: the segments' ẏ is reconfigured in every cycle.
    let b = Subspace::span(&[Vector3::new(1.0, 0.0, 0.0), Vector3::new(0.0, 0.0, 1.0)], DEFAULT_TOLERANCE);
    sources
        .into_iter()
        .map(|s| {
            let mut p = Planner::new(&settings(s), AlignLimits::default(), 4, None, None, None)
                .unwrap_or_else(|e| panic!("{e}"));
            p.set_command_space(CommandSpace::new(b, DEFAULT_TOLERANCE, 0.5));
            p
        })
        .collect()
}

#[test]
fn the_counter_sees_allocations() {
    let (v, n) = count(|| vec![1u8; 16]);
    assert_eq!(v.len(), 16);
    assert!(n >= 1);
}

#[test]
fn planning_encoding_and_master_time_do_not_allocate() {
    let mut planners = planners();
    let wheels = vec![WheelSample::default(); 12];
    let fit: SharedClockFit = Arc::default();
    fit.store(Some(Arc::new(ClockFit {
        t_mean_us: 0.0,
        offset_mean_us: 500.0,
        slope: 1e-6,
        base_uncertainty_us: 100.0,
        last_us: 0.0,
        samples: 8,
    })));
    let time = MasterTime::follower(NodeClock::new(0.0, 0.0), fit);
    let now = Instant::now();
    let name = mprd_node::runtime::lease::OperatorName::new("alice");
    let operator =
        mprd_node::runtime::lease::Holder { operator: name.unwrap_or_else(|| panic!("a valid name")), session: 1 };
    let (checksum, allocations) = count(|| {
        let mut checksum = 0.0;
        for (i, p) in planners.iter_mut().enumerate() {
            let c =
                TeleopCommand { session: 1, seq: 1, sent_us: 0.0, xi: [0.3, 0.0, 0.2], end: false, take_over: false };
            p.teleop_input(operator, c, now);
            for k in 0..400u64 {
                // Published lookahead cycles ahead, then asked again when executed.
                let ahead = p.command(k + 5, 1_000_000, Some(40), Some((k.saturating_sub(4), Pose2::IDENTITY)), now);
                let c = p.command(k, 1_000_000, Some(40), Some((k.saturating_sub(4), Pose2::IDENTITY)), now);
                let window = [c, ahead];
                let xi = Encoded::encode(&XiWindowView { commands: &window, robots: &[] })
                    .map(|e| e.bytes().len())
                    .unwrap_or(0);
                let view = RobotStateView {
                    robot: "rear",
                    k,
                    t_us: c.t_us,
                    xi: c.xi,
                    held: false,
                    wheels: &wheels,
                    odometry_twist: [0.0; 3],
                    rows_behind: 0,
                };
                let state = Encoded::encode(&view).map(|e| e.bytes().len()).unwrap_or(0);
                checksum += c.xi[0] + (xi + state + i) as f64 + time.master_now().unwrap_or(f64::NAN);
            }
        }
        checksum
    });
    assert!(checksum.is_finite());
    assert!(planners[1].reconfigured() > 0, "the segments' sideways motion was reconfigured");
    assert_eq!(allocations, 0, "the node's per-cycle path allocated {allocations} times");
}

#[test]
fn every_robot_s_window_on_its_own_path_does_not_allocate() {
    use mprd_common::messages::{IndependentSettings, RobotPath};
    use mprd_node::runtime::independent::plan;
    use mprd_node::runtime::phases::Lanes;
    let fleet_file = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/examples/swap4/fleet.toml");
    let fleet = mprd_node::files::load_fleet(&fleet_file).unwrap_or_else(|e| panic!("{e}"));
    // Every robot on a line of its own, two of them crossing.
    let line = |start: [f64; 3]| PlanSettings {
        start,
        pieces: vec![Piece::Line { length: 2.0 }],
        speed: 0.3,
        accel: 0.3,
        decel: 0.3,
        mode: DriveMode::FixedTheta(start[2]),
        tracking: TrackingMethod::Planned { horizon: 0.3 },
        initial_heading: None,
        steering: Vec::new(),
    };
    let starts = [[0.0, 0.0, 0.0], [1.0, -1.0, std::f64::consts::FRAC_PI_2], [0.0, 3.0, 0.0], [0.0, 6.0, 0.0]];
    let robots =
        fleet.robots.iter().zip(starts).map(|(r, s)| RobotPath { robot: r.name.clone(), plan: line(s), heading: None });
    let s = Settings {
        source: CommandSource::Independent(IndependentSettings { clearance: 0.1, robots: robots.collect(), cycles: 0 }),
        ..settings(CommandSource::Segments(Vec::new()))
    }
    .for_fleet(&fleet);
    let planned = plan(&s, &fleet).unwrap_or_else(|e| panic!("{e}"));
    let cycles = planned.cycles;
    let mut lanes = Lanes::single(planned.planners, 0, s.cycle_us);
    let now = Instant::now();
    let (checksum, allocations) = count(|| {
        let mut checksum = 0.0;
        for k in 0..cycles + 60 {
            for lane in 0..4 {
                lanes.odometry(lane, k.saturating_sub(4), Pose2::IDENTITY);
            }
            let own = [lanes.own_command(k, 1_000_000, Some(40), now)];
            let robots = lanes.window(k, k + 5, 1_000_000, Some(40), now);
            let bytes = Encoded::encode(&XiWindowView { commands: &own, robots }).map(|e| e.bytes().len()).unwrap_or(0);
            checksum += own[0].xi[0] + bytes as f64 + robots.len() as f64;
        }
        checksum
    });
    assert!(checksum.is_finite());
    assert_eq!(allocations, 0, "the windows of robots on their own paths allocated {allocations} times");
}
