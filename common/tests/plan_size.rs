//! How the plan check grows with the plan's size: run with
//! `cargo test --release -p mprd-common --test plan_size -- --ignored --nocapture`; it prints a
//! table (waypoints, pieces, path length, check time). The README's limits were chosen from it.

use mprd_common::limits::FormationLimits;
use mprd_common::messages::{CommandSource, PlanSettings, Settings};
use mprd_common::path::{DriveMode, Path, SteeringLimit};
use mprd_common::tracking::TrackingMethod;
use std::time::Instant;

fn zigzag(n: usize) -> String {
    let mut points = String::new();
    for i in 1..=n {
        let y = if i == 1 || i % 2 == 1 { 0.0 } else { 0.05 };
        points.push_str(&format!("[{:.3}, {y}], ", 0.2 * i as f64));
    }
    format!("start = [0.0, 0.0, 0.0]\nspeed = 0.3\naccel = 0.4\ndecel = 0.4\n[[segment]]\nwaypoints = [{points}]\nblend = 0.1\n")
}

#[test]
#[ignore]
fn plan_check_time_by_size() {
    println!("| waypoints | pieces | length (m) | validate + limits (ms) |");
    println!("|---|---|---|---|");
    // Seven steered wheels, as the trio has.
    let steering: Vec<SteeringLimit> = (0..7)
        .map(|i| SteeringLimit { x: -0.9 + 0.25 * i as f64, y: 0.2, rate: 4.0, accel: 40.0, speed: 1.0 })
        .collect();
    let file = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/examples/robot3.toml");
    let text = std::fs::read_to_string(file).unwrap_or_else(|e| panic!("{file}: {e}"));
    let model = mprd_common::RobotModel::from_toml_str(&text, file).unwrap_or_else(|e| panic!("{e}"));
    for n in [250usize, 1000, 4000, 7000] {
        let path = Path::from_toml_str(&zigzag(n), "zigzag").unwrap_or_else(|e| panic!("{e}"));
        let settings = Settings {
            source: CommandSource::Path(PlanSettings {
                start: [0.0; 3],
                pieces: path.pieces.clone(),
                speed: 0.3,
                accel: 0.4,
                decel: 0.4,
                mode: DriveMode::Tangent,
                tracking: TrackingMethod::Planned { horizon: 0.3 },
                initial_heading: None,
                steering: steering.clone(),
            }),
            ..Settings::default()
        };
        let limits = FormationLimits::of_robot("robot3", &model, mprd_common::Pose2::IDENTITY, 1.0);
        let t = Instant::now();
        let valid = settings.validate().and_then(|()| settings.check_limits(&limits, None));
        let ms = t.elapsed().as_secs_f64() * 1e3;
        println!(
            "| {n} | {} | {:.0} | {ms:.0} ({}) |",
            path.pieces.len(),
            path.length(),
            if valid.is_ok() { "ok" } else { "refused" }
        );
    }
}
