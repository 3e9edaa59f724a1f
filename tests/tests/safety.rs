//! Safe under any command, with real processes (the trio on loopback): plans that ask more than
//! the wheels can do are refused naming the segment, the wheel and the limit; a large plan is
//! checked while `stop` and `status` keep being answered; a stop in mid-reference halts it and
//! says so; the recording on disk survives a SIGTERM whole and a crash up to its last second.

use mprd_tests::{example, host, run, Trio, TrioOptions};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// The fleets of these tests share two cores: run them one at a time.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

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
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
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

    // A 3 MB file of 200 000 waypoints (under the 4 MiB file limit) is refused at once, naming the
    // limit; nothing reaches the fleet.
    let huge = dir("huge");
    let settings_file = waypoint_settings(&huge, 200_000);
    let size = std::fs::metadata(huge.join("zigzag.toml")).map(|m| m.len()).unwrap_or(0);
    assert!(size > 3_000_000 && size < 4 << 20, "{size} bytes");
    let asked = Instant::now();
    let (ok, text) = settings(&f, &settings_file);
    assert!(!ok && text.contains("zigzag.toml") && text.contains("pieces: at most 30000"), "{text}");
    assert!(asked.elapsed() < Duration::from_secs(60));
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

/// The master's status (the first of the fleet's statuses), once every robot drives.
fn master_cycles_while_driving(f: &Trio) -> u64 {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let (ok, text) = host(&["status", "--fleet", "trio", "--connect", &f.endpoint, "--json"]);
        let statuses: Vec<Value> = serde_json::from_str(&text).unwrap_or_default();
        if ok && statuses.len() == 3 && statuses.iter().all(|s| s["state"] == "driving") {
            return statuses[0]["cycles"].as_u64().unwrap_or(0);
        }
        assert!(Instant::now() < deadline, "the formation never drove: {text}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The recording of the fleet's first drive, read from disk as `mprd-host recording` reads it.
fn recorded(f: &Trio) -> Value {
    let file = f.data_dir.join("drive-001.mprd");
    let json = f.data_dir.join("drive-001.json");
    let out = run("mprd-host", &["recording", &file.display().to_string(), "--out", &json.display().to_string()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_str(&std::fs::read_to_string(&json).unwrap_or_default()).unwrap_or(Value::Null)
}

/// The cycle numbers of a recording, checked to follow one another.
fn recorded_cycles(data: &Value) -> u64 {
    let ks: Vec<u64> =
        data["cycles"].as_array().map(|c| c.iter().filter_map(|c| c["k"].as_u64()).collect()).unwrap_or_default();
    assert!(ks.windows(2).all(|w| w[1] == w[0] + 1), "cycles missing in the recording: {ks:?}");
    assert!(data["cycles"]
        .as_array()
        .is_some_and(|c| c.iter().all(|c| c["robots"].as_array().is_some_and(|r| !r.is_empty()))));
    ks.len() as u64
}

#[test]
fn the_recording_on_disk_survives_sigterm_whole_and_a_crash_up_to_its_last_second() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let d = dir("recording");
    let long = segment_settings(&d, "long.toml", "[0.1, 0.0, 0.0]").display().to_string();
    let text = std::fs::read_to_string(&long).unwrap_or_default().replace("duration_s = 1.0", "duration_s = 30.0");
    std::fs::write(&long, text).expect("write");
    let steps = ["settings", "init", "reference", "align", "start"];

    // SIGTERM in mid-drive: every cycle the master ran is on disk.
    let mut f = Trio::start(&TrioOptions { salt: 72, ..TrioOptions::default() });
    f.sequence(Path::new(&long), &steps);
    master_cycles_while_driving(&f);
    std::thread::sleep(Duration::from_millis(1500));
    let (_, text) = host(&["status", "--fleet", "trio", "--connect", &f.endpoint, "--json"]);
    let ran = serde_json::from_str::<Vec<Value>>(&text).unwrap_or_default().first().and_then(|s| s["cycles"].as_u64());
    let ran = ran.unwrap_or_else(|| panic!("no master status: {text}"));
    assert!(f.nodes[0].terminate(Duration::from_secs(8)).is_some(), "the master did not end on SIGTERM");
    let data = recorded(&f);
    let cycles = recorded_cycles(&data);
    assert!(cycles >= ran, "{cycles} cycles on disk, the master had run {ran} before SIGTERM");
    assert_eq!(data["robots"].as_array().map(Vec::len), Some(3));
    drop(f);

    // A crash (SIGKILL): everything up to a second before it is on disk.
    let mut f = Trio::start(&TrioOptions { salt: 74, ..TrioOptions::default() });
    f.sequence(Path::new(&long), &steps);
    master_cycles_while_driving(&f);
    let (_, text) = host(&["status", "--fleet", "trio", "--connect", &f.endpoint, "--json"]);
    let ran = serde_json::from_str::<Vec<Value>>(&text).unwrap_or_default().first().and_then(|s| s["cycles"].as_u64());
    let ran = ran.unwrap_or_else(|| panic!("no master status: {text}"));
    // Two seconds later: those cycles have been closed and handed to disk at least once since.
    std::thread::sleep(Duration::from_secs(2));
    f.nodes[0].kill();
    let cycles = recorded_cycles(&recorded(&f));
    assert!(cycles >= ran, "{cycles} cycles on disk after a crash; {ran} had run two seconds before it");
}
