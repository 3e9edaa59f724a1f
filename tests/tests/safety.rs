//! Safe under any command, with real processes (the trio on loopback): plans that ask more than
//! the wheels can do are refused naming the segment, the wheel and the limit; a large plan is
//! checked while `stop` and `status` keep being answered; a stop in mid-reference halts it and
//! says so.

use mprd_tests::{example, host, Trio, TrioOptions};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

fn dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mprd-safety-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

/// A settings file of segments: `drive-short.toml`'s header with one segment of `xi`.
fn segment_settings(dir: &Path, name: &str, xi: &str) -> PathBuf {
    let text = format!("cycle_ms = 10.0\nlookahead = 5\nlead_rows = 2\n\n[[segment]]\nxi = {xi}\nduration_s = 1.0\n");
    let path = dir.join(name);
    std::fs::write(&path, text).expect("write settings");
    path
}

/// A path of `n` waypoints zig-zagging ahead (corners blended), and settings that drive it.
fn waypoint_settings(dir: &Path, n: usize) -> PathBuf {
    let mut points = String::new();
    for i in 1..=n {
        let y = if i == 1 || i % 2 == 1 { 0.0 } else { 0.05 };
        points.push_str(&format!("[{:.3}, {y}], ", 0.2 * i as f64));
    }
    let path = format!(
        "start = [0.0, 0.0, 0.0]\nspeed = 0.3\naccel = 0.4\ndecel = 0.4\ntransition = 0.0\n\n[[segment]]\nwaypoints = [{points}]\nblend = 0.1\n"
    );
    std::fs::write(dir.join("zigzag.toml"), path).expect("write path");
    let settings = dir.join("zigzag-settings.toml");
    std::fs::write(
        &settings,
        "cycle_ms = 10.0\nlookahead = 5\nlead_rows = 2\npath = \"zigzag.toml\"\nmode = \"tangent\"\n",
    )
    .expect("write settings");
    settings
}

fn settings(f: &Trio, file: &Path) -> (bool, String) {
    host(&["settings", &file.display().to_string(), "--fleet", "trio", "--connect", &f.endpoint])
}

fn command(f: &Trio, name: &str) -> (bool, String) {
    host(&[name, "--fleet", "trio", "--connect", &f.endpoint])
}

#[test]
fn plans_beyond_the_wheels_are_refused_and_stop_wins_over_planning_and_reference() {
    let f = Trio::start(&TrioOptions { salt: 70, ..TrioOptions::default() });
    let d = dir("plans");

    // 1e300 m/s and 5 m/s: refused at settings, naming the segment, the wheel and the limit.
    let (ok, text) = settings(&f, &segment_settings(&d, "huge.toml", "[1e300, 0.0, 0.0]"));
    assert!(!ok && text.contains("segment 1") && text.contains("limit"), "{text}");
    let fast = segment_settings(&d, "fast.toml", "[5.0, 0.0, 0.0]");
    let (ok, text) = settings(&f, &fast);
    assert!(!ok && text.contains("segment 1"), "{text}");
    let text_fast = std::fs::read_to_string(&fast).unwrap_or_default().replace("cycle_ms", "max_speed = 8.0\ncycle_ms");
    std::fs::write(&fast, text_fast).expect("write");
    let (ok, text) = settings(&f, &fast);
    assert!(!ok && text.contains("wheel") && text.contains("wheel_speed limit of 20 rad/s"), "{text}");
    // A turn on the spot too fast for the outer wheels.
    let (ok, text) = settings(&f, &segment_settings(&d, "spin.toml", "[0.0, 0.0, 3.0]"));
    assert!(!ok && text.contains("robot 'rear' wheel"), "{text}");
    // Nothing was installed: the fleet is still idle.
    let (_, text) = command(&f, "status");
    assert!(!text.contains("configured"), "{text}");

    // A path of 1000 waypoints is checked while stop and status are answered.
    let zigzag = waypoint_settings(&d, 1000);
    let endpoint = f.endpoint.clone();
    let planning = std::thread::spawn(move || {
        host(&["settings", &zigzag.display().to_string(), "--fleet", "trio", "--connect", &endpoint])
    });
    let asked = Instant::now();
    let (ok, text) = command(&f, "stop");
    assert!(ok, "stop was not answered while the plan was checked: {text}");
    let (ok, text) = command(&f, "status");
    assert!(ok, "status was not answered while the plan was checked: {text}");
    let (ok, text) = planning.join().unwrap_or((false, "the settings thread panicked".into()));
    // Either the stop came while it was checked (then it is not installed), or after.
    assert!(ok || text.contains("ended by a stop"), "{text}");
    assert!(asked.elapsed() < Duration::from_secs(60));

    // A stop in mid-reference halts it, and the reply says so.
    let (ok, text) = settings(&f, &example("drive-short.toml"));
    assert!(ok, "{text}");
    let (ok, text) = command(&f, "init");
    assert!(ok, "{text}");
    let endpoint = f.endpoint.clone();
    let reference = std::thread::spawn(move || host(&["reference", "--fleet", "trio", "--connect", &endpoint]));
    std::thread::sleep(Duration::from_millis(300));
    let (ok, text) = command(&f, "stop");
    assert!(ok, "{text}");
    let (ok, text) = reference.join().unwrap_or((false, "the reference thread panicked".into()));
    assert!(!ok && text.contains("reference ended by a stop") && text.contains("every axis halted"), "{text}");
    // The fleet can be set up again afterwards: the stop left no flag behind.
    let (ok, text) = settings(&f, &example("drive-short.toml"));
    assert!(ok, "{text}");
    let (ok, text) = command(&f, "init");
    assert!(ok, "{text}");
    let (ok, text) = command(&f, "reference");
    assert!(ok, "{text}");
}
