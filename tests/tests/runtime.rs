//! The distributed runtime with real processes on loopback: a master and two slaves with
//! simulated drives and injected clock offsets (±500 ms) and drifts (±100 ppm) run the full
//! command sequence for a short path at T_d = 10 ms. Faults end the drive with the reason
//! recorded: a slave killed (its drives, in a process of their own, then stop on their own),
//! frozen (SIGSTOP), cut off by a proxy, or stopped by SIGTERM; a peer
//! that stops reading does not hold the master up; `stop` is answered while the nodes are busy.

use mprd_tests::statuses_at as status;
use mprd_tests::{
    example, host, port, python_with_zenoh, rerun_once_on_stall, run, stall_in_statuses, workspace_root, Node, Trio,
    TrioOptions,
};
use serde_json::Value;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// The fleets of these tests share two cores: run them one at a time.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

type Fleet = Trio;

fn start_fleet(salt: u16) -> Fleet {
    start_fleet_with(salt, &format!("tcp/127.0.0.1:{}", port(salt)))
}

/// A fleet whose master listens on port `salt` and whose rear slave connects to `rear_connect`
/// (the master's endpoint, or a proxy in front of it).
fn start_fleet_with(salt: u16, rear_connect: &str) -> Fleet {
    Trio::start(&TrioOptions { salt, rear_connect: Some(rear_connect.to_string()), ..TrioOptions::default() })
}

fn sequence(f: &Fleet, steps: &[&str]) {
    sequence_with(f, "drive-short.toml", steps)
}

fn sequence_with(f: &Fleet, settings: &str, steps: &[&str]) {
    sequence_with_file(f, &example(settings), steps)
}

fn sequence_with_file(f: &Fleet, settings: &std::path::Path, steps: &[&str]) {
    f.sequence(settings, steps)
}

/// The port salt of a test's second run: its own ports, never those the first run just left.
const RERUN_SALT: u16 = 100;

/// The statuses of the nodes that answer (stdout only: a robot that is gone is named on stderr),
/// empty if the master does not answer.
fn answering_statuses(f: &Fleet) -> Vec<Value> {
    let out = run("mprd-host", &["status", "--fleet", "trio", "--connect", &f.endpoint, "--json"]);
    serde_json::from_slice(&out.stdout).unwrap_or_default()
}

/// The machine stall of a fleet's drive as its nodes report it now ([`stall_in_statuses`]).
fn fleet_stall(f: &Fleet, held_on_purpose: &[&str]) -> Option<String> {
    stall_in_statuses(&answering_statuses(f), held_on_purpose)
}

/// Starts a fleet (port `salt`), runs the sequence with `settings`, and `drive` to the end of
/// the drive, which returns the final statuses; `judge` asserts what the drive must meet. A run
/// that fails while the machine held a node's process for [`mprd_tests::STALL_LIMIT_US`] or more runs once
/// more on a fresh fleet, and that run is judged as fully.
fn judged_drive(
    salt: u16,
    settings: &str,
    drive: impl Fn(&Fleet) -> Vec<Value>,
    judge: impl Fn(&Fleet, &[Value]),
) -> (Fleet, Vec<Value>) {
    rerun_once_on_stall(
        &format!("the drive of {settings}"),
        |attempt| {
            let f = start_fleet(salt + RERUN_SALT * (attempt as u16 - 1));
            sequence_with(&f, settings, &["settings", "init", "reference", "align", "start"]);
            let statuses = drive(&f);
            (f, statuses)
        },
        |(_, statuses)| stall_in_statuses(statuses, &[]),
        |(f, statuses)| judge(f, statuses),
    )
}

/// Runs `flow` (which starts its own fleet from the port salt it is given and returns it) and
/// judges it with `judge`; once more if it failed while the machine held the process of a robot
/// not in `held_on_purpose` for [`mprd_tests::STALL_LIMIT_US`] or more.
fn judged_flow(
    what: &str,
    salt: u16,
    held_on_purpose: &[&str],
    flow: impl Fn(u16) -> Fleet,
    judge: impl Fn(&Fleet),
) -> Fleet {
    rerun_once_on_stall(
        what,
        |attempt| flow(salt + RERUN_SALT * (attempt as u16 - 1)),
        |f| fleet_stall(f, held_on_purpose),
        judge,
    )
}

#[test]
fn master_and_two_slaves_drive_in_step() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    // The drive: 250 cycles after 30 align cycles, then the run-out.
    judged_drive(1, "drive-short.toml", |f| f.until_stopped(Duration::from_millis(3500)), judge_drive_in_step);
}

/// The figures `keys` of status `s`, as "key value" pairs for a test's log.
fn figures(s: &Value, keys: &[&str]) -> String {
    keys.iter().map(|k| format!("{k} {}", s[k])).collect::<Vec<_>>().join(", ")
}

fn judge_drive_in_step(f: &Fleet, statuses: &[Value]) {
    assert_eq!(statuses.len(), 3);
    for s in statuses {
        eprintln!("{}: {}", s["robot"], figures(s, &["late", "missing", "stall_max_us", "cycle_late_max_us"]));
    }
    for s in statuses {
        assert_eq!(s["late"], 0, "late commands at {}: {s}", s["robot"]);
        assert!(s["cycle_blocked_max_us"].as_u64().unwrap_or(u64::MAX) <= 2000, "{s}");
        assert!(s["cycles"].as_u64().unwrap_or(0) >= 280, "{s}");
        let u = s["clock_uncertainty_us"].as_f64().unwrap_or(f64::INFINITY);
        assert!(u < 2000.0, "{s}");
    }
    // Every robot began within 1 ms of the others in true time.
    let begins: Vec<f64> = statuses.iter().filter_map(|s| s["began_true_us"].as_f64()).collect();
    assert_eq!(begins.len(), 3);
    let skew =
        begins.iter().copied().fold(f64::NEG_INFINITY, f64::max) - begins.iter().copied().fold(f64::INFINITY, f64::min);
    // Beyond what the machine held a node's process as its drives began.
    let held = statuses.iter().filter_map(|s| s["start_held_us"].as_f64()).fold(0.0, f64::max);
    eprintln!("start skew in true time: {skew:.0} µs (processes held up to {held:.0} µs as they began)");
    for s in statuses {
        eprintln!(
            "  {} began {} offset {} ± {}",
            s["robot"], s["began_true_us"], s["clock_offset_us"], s["clock_uncertainty_us"]
        );
    }
    assert!(skew <= 1000.0 + held, "start skew {skew} µs, {held} µs of it explained by a hold");

    // The recorded data has every cycle, in order, with the robots' states.
    let data = f.drive_data("data");
    let cycles = data["cycles"].as_array().cloned().unwrap_or_default();
    let master_cycles = statuses[0]["cycles"].as_u64().unwrap_or(0) as usize;
    assert_eq!(cycles.len(), master_cycles, "one record per cycle");
    for (i, c) in cycles.iter().enumerate() {
        assert_eq!(c["k"].as_u64(), Some(i as u64));
    }
    let with_all = cycles.iter().filter(|c| c["robots"].as_array().map_or(0, Vec::len) == 3).count();
    assert!(with_all * 100 >= cycles.len() * 99, "{with_all} of {} cycles have all three robots", cycles.len());
    // The formation moved forward and turned left, as planned.
    let last = &cycles[cycles.len() - 1]["pose"];
    assert!(last[0].as_f64().unwrap_or(0.0) > 0.3, "pose {last}");
    assert!(last[2].as_f64().unwrap_or(0.0) > 0.2, "pose {last}");

    // The status queryables answer directly, as JSON (the host reaches those of the peers it
    // is linked to — here certainly the master's; through a zenohd router, all).
    let (ok, text) = host(&["status", "--direct", "--fleet", "trio", "--connect", &f.endpoint]);
    assert!(ok, "{text}");
    let direct: Vec<Value> = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{e}: {text}"));
    assert!(!direct.is_empty() && direct.iter().all(|s| s["state"] == "stopped" && s["late"] == 0), "{text}");

    // Commands out of order are refused with a reason.
    let (ok, text) = host(&["start", "--fleet", "trio", "--connect", &f.endpoint]);
    assert!(!ok && text.contains("start needs aligned"), "{text}");
}

#[test]
fn a_slave_that_dies_stops_the_formation() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let flow = |salt| {
        let mut f = start_fleet(salt);
        sequence(&f, &["settings", "init", "reference", "align", "start"]);
        // Kill the slave once the formation rolls (after the align sequence's pre-steering).
        until_driving(&f);
        f.nodes[2].kill();
        until_master_stopped(&f, Duration::from_secs(20));
        f
    };
    let mut f = judged_flow("a slave that dies", 3, &["rear"], flow, |f| {
        let (ok, text) = host(&["data", "--fleet", "trio", "--connect", &f.endpoint]);
        assert!(ok, "{text}");
        // Whichever the master noticed first: the token gone, or the states missing.
        assert!(text.contains("robot 'rear'") && text.contains("stopping the formation"), "{text}");
    });
    assert!(f.nodes[0].running(), "the master keeps running");
}

/// Drives fleet `f` with the settings file `settings`, kills the rear slave `into` the drive, and
/// waits until the master has stopped the formation. A formation that stopped before it drove
/// (a machine stall) is returned as it is, to be judged, and so rerun once if the stall explains it.
fn kill_the_rear_in_mid_drive(f: Fleet, settings: &std::path::Path, into: Duration) -> Fleet {
    let mut f = f;
    f.sequence(settings, &["settings", "init", "reference", "align", "start"]);
    if let Err(why) = wait_driving(&f) {
        eprintln!("{why}");
        return f;
    }
    std::thread::sleep(into);
    f.nodes[2].kill();
    until_master_stopped(&f, Duration::from_secs(20));
    f
}

/// The JSON lines of file `file` once `enough` holds of them (within 10 s); `what` names them
/// in the failure.
fn json_lines_once(file: &std::path::Path, what: &str, enough: impl Fn(&[Value]) -> bool) -> Vec<Value> {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let text = std::fs::read_to_string(file).unwrap_or_default();
        let lines: Vec<Value> = text.lines().filter_map(|l| serde_json::from_str(l).ok()).collect();
        if enough(&lines) {
            return lines;
        }
        assert!(Instant::now() < deadline, "not yet {what} in {}:\n{text}", file.display());
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The quick stops `mprd-drive-sim --events` reported, once `count` are in (within 10 s).
fn quick_stops(events: &std::path::Path, count: usize) -> Vec<Value> {
    json_lines_once(events, &format!("{count} quick stops"), |lines| lines.len() >= count)
}

#[test]
fn a_killed_slave_s_drives_in_a_process_of_their_own_stop_on_their_own() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let dir = std::env::temp_dir().join(format!("mprd-runtime-heartbeat-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    let events = |salt: u16| dir.join(format!("rear-drives-{salt}.jsonl"));
    let flow = |salt: u16| {
        // The rear slave's drives on a CAN hub, in a process of their own: they outlive it.
        let (hub, port) = mprd_tests::can_hub(&[]);
        let bus = format!("socketcand:127.0.0.1:{port}:can0");
        let model = example("robot2.toml").display().to_string();
        let file = events(salt).display().to_string();
        let mut drives = Node::start("mprd-drive-sim", &["--bus", &bus, "--model", &model, "--events", &file]);
        drives.wait_log("axes of robot", Duration::from_secs(20));
        let options = TrioOptions { salt, rear_extra: vec!["--drive".into(), bus.clone()], ..TrioOptions::default() };
        let mut f = Trio::start(&options);
        f.helpers.extend([drives, hub]);
        // Into the 2.5 s drive: the wheels have left the first segment's ramp.
        kill_the_rear_in_mid_drive(f, &example("drive-short.toml"), Duration::from_millis(300))
    };
    let salt = 29;
    let mut f = judged_flow("a killed slave's drives", salt, &["rear"], flow, |f| {
        let (ok, text) = host(&["data", "--fleet", "trio", "--connect", &f.endpoint]);
        assert!(ok, "{text}");
        assert!(text.contains("robot 'rear'") && text.contains("stopping the formation"), "{text}");
        // Which run this is: the one whose events file exists last.
        let file = [salt, salt + RERUN_SALT].into_iter().map(events).rfind(|p| p.exists());
        let file = file.unwrap_or_else(|| panic!("no events file in {}", dir.display()));
        // Robot 2's four axes (two wheels, each driven and steered) each stopped once.
        let stops = quick_stops(&file, 4);
        eprintln!("quick stops: {stops:?}");
        assert_eq!(stops.len(), 4, "one quick stop per axis: {stops:?}");
        let mut nodes: Vec<u64> = stops.iter().filter_map(|e| e["node"].as_u64()).collect();
        nodes.sort_unstable();
        assert_eq!(nodes, [1, 2, 3, 4]);
        let n = |e: &Value, key: &str| e[key].as_f64().unwrap_or_else(|| panic!("no '{key}' in {e}"));
        let mut fastest: f64 = 0.0;
        for e in &stops {
            // drive-short.toml: 60 ms. Detected at the first 0.4 ms loop tick past it.
            let consumer = n(e, "consumer_ms");
            assert_eq!(consumer, 60.0, "{e}");
            let silence = n(e, "silence_ms");
            assert!((consumer..=consumer + 0.5).contains(&silence), "{e}");
            // Standing within the consumer time plus the braking time at the largest
            // deceleration (each ending on a 0.4 ms loop tick).
            let braking = n(e, "from_counts_per_s").abs() / n(e, "max_accel_counts_per_s2") * 1e3;
            assert!(n(e, "standstill_after_heartbeat_ms") <= consumer + 0.5 + braking + 0.5, "{e}");
            fastest = fastest.max(n(e, "from_counts_per_s").abs());
        }
        // 500 counts/s: 0.1 rad/s of a wheel, far above a standing axis's rounding (1e-8).
        assert!(fastest > 500.0, "no axis was moving when its node died: {stops:?}");
    });
    // The drives outlived their node (and its death is no error of theirs).
    let drives = &mut f.helpers[0];
    assert!(drives.running(), "the drive simulator ended: {}", drives.log_text());
    let _ = std::fs::remove_dir_all(&dir);
}

/// The events a Python CSP drive logged (`tests/py/csp_drive.py`), once `count` of kind `kind`
/// are there (within 10 s).
fn python_drive_events(log: &std::path::Path, kind: &str, count: usize) -> Vec<Value> {
    json_lines_once(log, &format!("{count} '{kind}' events"), |events| {
        events.iter().filter(|e| e["event"] == kind).count() >= count
    })
}

/// python-canopen's `LocalNode` as a CiA 402 CSP drive (the rear robot's four axes, its object
/// dictionary `deploy/eds/mprd-cia402-csp.eds`) on a CAN hub, configured and driven by an mprd
/// slave along a planned path, then left by it: the slave is killed in mid-drive.
#[test]
fn a_python_canopen_csp_drive_is_driven_by_a_slave_and_stops_when_it_dies() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let dir = std::env::temp_dir().join(format!("mprd-runtime-python-csp-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    // The rear robot with CiA 402 CSP drives, homed by the drives' own method 35 (here).
    let model = std::fs::read_to_string(example("robot2-csp.toml")).expect("model");
    let model = model.replace("homing_method = 19", "homing_method = 35");
    assert!(model.contains("homing_method = 35"));
    std::fs::write(dir.join("robot2-csp35.toml"), &model).expect("model file");
    let trio = std::fs::read_to_string(example("trio.toml")).expect("fleet");
    let trio = trio.replacen("model = \"robot2.toml\"", "model = \"ROBOT2\"", 1);
    let trio = trio.replacen("model = \"robot2.toml\"", "model = \"robot2-csp35.toml\"", 1);
    let trio = trio.replace("ROBOT2", &example("robot2.toml").display().to_string());
    let trio = trio.replace("model = \"robot3.toml\"", &format!("model = \"{}\"", example("robot3.toml").display()));
    std::fs::write(dir.join("trio.toml"), &trio).expect("fleet file");
    // A planned path at T_d = 20 ms: a Python drive answers every SYNC within half of it.
    let settings = std::fs::read_to_string(example("drive-path.toml")).expect("settings");
    let settings = settings
        .replace("cycle_ms = 10.0", "cycle_ms = 20.0")
        .replace("path = \"s-curve.toml\"", &format!("path = \"{}\"", example("s-curve.toml").display()))
        + "heartbeat_consumer_ms = 100\n";
    let settings_file = dir.join("drive.toml");
    std::fs::write(&settings_file, settings).expect("settings file");
    let log = |salt: u16| dir.join(format!("csp-drive-{salt}.jsonl"));
    let flow = |salt: u16| {
        let (hub, port) = mprd_tests::can_hub(&[]);
        let bus = format!("socketcand:127.0.0.1:{port}:can0");
        let script = workspace_root().join("tests").join("py").join("csp_drive.py");
        let eds = workspace_root().join("deploy").join("eds").join("mprd-cia402-csp.eds");
        let (script, eds, file) =
            (script.display().to_string(), eds.display().to_string(), log(salt).display().to_string());
        let port_s = port.to_string();
        let args = [script.as_str(), "127.0.0.1", &port_s, "can0", &eds, &file, "1", "2", "3", "4"];
        let mut drive = Node::start_program(&python_with_zenoh(), "csp_drive", &args);
        drive.wait_log("csp_drive: nodes [1, 2, 3, 4]", Duration::from_secs(30));
        let options = TrioOptions {
            salt,
            rear_extra: vec!["--drive".into(), bus.clone()],
            fleet_file: Some(dir.join("trio.toml")),
            rear_model: Some(dir.join("robot2-csp35.toml")),
            ..TrioOptions::default()
        };
        let mut f = Trio::start(&options);
        f.helpers.extend([drive, hub]);
        kill_the_rear_in_mid_drive(f, &settings_file, Duration::from_millis(1500))
    };
    let salt = 31;
    let f = judged_flow("a Python CSP drive", salt, &["rear"], flow, |f| {
        let file = [salt, salt + RERUN_SALT].into_iter().map(log).rfind(|p| p.exists());
        let file = file.unwrap_or_else(|| panic!("no drive log in {}", dir.display()));
        let events = python_drive_events(&file, "heartbeat_miss", 4);
        let of = |node: u64, kind: &str| -> Vec<&Value> {
            events.iter().filter(|e| e["node"] == node && e["event"] == kind).collect()
        };
        let states = |node: u64, kind: &str| -> Vec<String> {
            of(node, kind).iter().filter_map(|e| e["state"].as_str().map(String::from)).collect()
        };
        for node in 1..=4u64 {
            // CiA 301: power-on, boot-up, pre-operational; mprd's init started it.
            assert_eq!(states(node, "nmt"), ["INITIALISING", "PRE-OPERATIONAL", "OPERATIONAL"], "node {node}");
            // CiA 402: enabled by shutdown, switch on, enable operation; then, its node gone, a
            // quick stop that ends switched off.
            assert_eq!(
                states(node, "cia402"),
                [
                    "SWITCH ON DISABLED",
                    "READY TO SWITCH ON",
                    "SWITCHED ON",
                    "OPERATION ENABLED",
                    "QUICK STOP ACTIVE",
                    "SWITCH ON DISABLED"
                ],
                "node {node}"
            );
            let miss = of(node, "heartbeat_miss")[0];
            let consumer = miss["consumer_ms"].as_f64().unwrap_or(0.0);
            let silence = miss["silence_ms"].as_f64().unwrap_or(0.0);
            assert_eq!(consumer, 100.0, "{miss}");
            // Python's own timing: a 0.5 ms watch loop on a shared machine.
            assert!((consumer..consumer + 30.0).contains(&silence), "{miss}");
            let stood = of(node, "standstill");
            assert_eq!(stood.len(), 1, "node {node}: {stood:?}");
            // The steering (even nodes) homed by the drive's own method 35.
            if node % 2 == 0 {
                let homing = of(node, "homing");
                assert!(homing.iter().any(|h| h["method"] == 35 && h["result"] == "attained"), "{homing:?}");
            }
        }
        // The wheels were rolling when their node died: its last targets still moved them. (A
        // CSP drive stands at its last target one cycle after the last SYNC; the heartbeat's
        // miss then switches it off.)
        for node in [1u64, 3] {
            let targets: Vec<f64> = of(node, "sync").iter().filter_map(|e| e["target"].as_f64()).collect();
            let last = &targets[targets.len().saturating_sub(2)..];
            assert!(last.len() == 2 && (last[1] - last[0]).abs() > 10.0, "node {node}: last targets {last:?}");
        }
        // A target on every SYNC of the drive: the last run of SYNCs that took a target lasts
        // until the node died, and covers every cycle the slave recorded.
        let data = f.drive_data("python-csp");
        let cycles = data["cycles"].as_array().cloned().unwrap_or_default();
        let rear: Vec<(bool, Vec<Value>)> = cycles
            .iter()
            .filter_map(|c| {
                let r = c["robots"].as_array()?.iter().find(|r| r["robot"] == "rear")?;
                Some((c["align"] == true, r["wheels"].as_array()?.clone()))
            })
            .collect();
        assert!(rear.len() > 100, "{} cycles of the rear robot recorded", rear.len());
        let td = 0.020;
        let m = mprd_common::RobotModel::from_toml_str(&model, "robot2-csp35.toml").expect("model");
        let kw = m.drive.wheel_counts_per_rev / std::f64::consts::TAU;
        let ks = m.drive.steer_counts_per_rev / std::f64::consts::TAU;
        for (w, (drive_node, steer_node)) in [(0usize, (1u64, 2u64)), (1, (3, 4))] {
            let syncs =
                |node: u64| -> Vec<Option<f64>> { of(node, "sync").iter().map(|e| e["target"].as_f64()).collect() };
            let (d, s) = (syncs(drive_node), syncs(steer_node));
            let run_start = d.iter().rposition(Option::is_none).map_or(0, |i| i + 1);
            let run: Vec<f64> = d[run_start..].iter().flatten().copied().collect();
            assert!(
                run.len() + 2 >= rear.len(),
                "node {drive_node}: {} SYNCs with a target for {} cycles",
                run.len(),
                rear.len()
            );
            let steer: Vec<f64> = s[run_start..].iter().map(|t| t.unwrap_or(f64::NAN)).collect();
            assert!(steer.iter().all(|t| t.is_finite()), "node {steer_node}: a SYNC without a target");
            // The targets are the IK's setpoints in counts: the wheel's steps ω·T_d·counts/rad
            // exactly (to the rounding of each target), the steering's β + β_os (plus its lead
            // of half a cycle's change), at one shift for the whole drive (the hold-back to the
            // formation's lag).
            let omega: Vec<f64> = rear.iter().map(|(_, ws)| ws[w]["omega_set"].as_f64().unwrap_or(f64::NAN)).collect();
            let beta: Vec<f64> = rear.iter().map(|(_, ws)| ws[w]["beta_set"].as_f64().unwrap_or(f64::NAN)).collect();
            let offset = m.wheels[w].offset;
            // Target i (of the run) is the command of recorded cycle i + d, for one d.
            let fits = |d: i64| {
                let mut n = 0;
                for i in 1..run.len() {
                    let Some(k) = usize::try_from(i as i64 + d).ok().filter(|&k| k < omega.len()) else { continue };
                    if !omega[k].is_finite() || !beta[k].is_finite() {
                        continue;
                    }
                    // Each target is extrapolated by the SYNC's phase after the cycle boundary, a
                    // tenth of a cycle (`DriverConfig::sync_phase`), of its last step.
                    let previous = omega.get(k.wrapping_sub(1)).copied().filter(|w| w.is_finite()).unwrap_or(omega[k]);
                    let step = (omega[k] + 0.1 * (omega[k] - previous)) * td * kw;
                    if (run[i] - run[i - 1] - step).abs() > 1.5 {
                        return None;
                    }
                    let next = beta.get(k + 1).copied().filter(|b| b.is_finite()).unwrap_or(beta[k]);
                    let before = beta.get(k.wrapping_sub(1)).copied().filter(|b| b.is_finite()).unwrap_or(beta[k]);
                    let lead = (0.5 * (next - beta[k]).abs() + 0.1 * (beta[k] - before).abs()) * ks + 2.0;
                    if (steer[i] - (beta[k] + offset) * ks).abs() > lead {
                        return None;
                    }
                    n += omega[k].abs().gt(&1.0) as usize;
                }
                Some(n)
            };
            let near = rear.len() as i64 - run.len() as i64;
            let matched = (near - 12..=near + 4).find_map(|d| fits(d).map(|n| (d, n)));
            let (d, n) =
                matched.unwrap_or_else(|| panic!("wheel {w}: the targets match the IK's setpoints at no shift"));
            eprintln!("wheel {w}: {} targets, {n} rolling cycles match the IK's setpoints (shift {d})", run.len());
            assert!(n > 50, "wheel {w}: {n} rolling cycles compared");
        }
    });
    drop(f);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_formation_tracks_a_planned_path() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    // s-curve.toml: 2.05 m at 0.3 m/s with 0.3 m/s² ramps ≈ 7.8 s.
    judged_drive(5, "drive-path.toml", |f| f.until_stopped(Duration::from_secs(9)), judge_tracked_path);
}

fn judge_tracked_path(f: &Fleet, s: &[Value]) {
    assert!(s.iter().all(|r| r["late"] == 0), "{s:?}");
    let data = f.drive_data("path");
    let cycles = data["cycles"].as_array().cloned().unwrap_or_default();
    let end = &cycles[cycles.len() - 1]["pose"];
    let (x, y, theta) =
        (end[0].as_f64().unwrap_or(0.0), end[1].as_f64().unwrap_or(0.0), end[2].as_f64().unwrap_or(9.0));
    // The path ends at (0.4 + 2·0.6·sin 1 + 0.4·cos 0 …): computed by the planner itself.
    let path = mprd_common::path::Path::from_toml_str(
        &std::fs::read_to_string(example("s-curve.toml")).expect("path file"),
        "s-curve.toml",
    )
    .expect("valid path");
    let want = path.pose_at(path.length());
    let error = (x - want.x).hypot(y - want.y);
    eprintln!(
        "end of the tracked path: ({x:.3}, {y:.3}, {theta:.3}) vs planned ({:.3}, {:.3}, 0): {error:.3} m",
        want.x, want.y
    );
    assert!(error < 0.05, "ended {error} m from the planned end");
    assert!(theta.abs() < 0.05, "θ {theta} rad (fixed θ = 0)");
}

#[test]
fn a_teleoperated_drive_follows_the_operator_on_every_robot() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let drive = |f: &Fleet| {
        let script = example("teleop-script.txt").display().to_string();
        let (ok, text) = host(&["teleop", "--fleet", "trio", "--connect", &f.endpoint, "--script", &script]);
        assert!(ok, "teleop failed:\n{text}");
        status(&f.endpoint)
    };
    judged_drive(7, "teleop.toml", drive, judge_teleop);
}

fn judge_teleop(f: &Fleet, s: &[Value]) {
    assert!(s.iter().all(|r| r["state"] == "stopped" && r["late"] == 0), "{s:?}");
    let data = f.drive_data("teleop");
    let drive: Vec<&Value> =
        data["cycles"].as_array().map(|c| c.iter().filter(|r| r["align"] == false).collect()).unwrap_or_default();
    let xi = |r: &Value, i: usize| r["xi_m"][i].as_f64().unwrap_or(f64::NAN);
    // The operator's inputs, ramped by the limits: forward at 0.2 m/s, then a turn at 0.3 rad/s.
    assert!(drive.iter().any(|r| (xi(r, 0) - 0.2).abs() < 1e-9), "never reached 0.2 m/s");
    assert!(drive.iter().any(|r| (xi(r, 2) - 0.3).abs() < 1e-9 && xi(r, 0).abs() < 1e-9), "never turned alone");
    assert!(drive.iter().all(|r| xi(r, 0).abs() <= 0.2 + 1e-9 && xi(r, 2).abs() <= 0.3 + 1e-9));
    // Every robot executed every cycle's command (none held), and the drive ended standing.
    let complete = drive.iter().filter(|r| r["robots"].as_array().is_some_and(|a| a.len() == 3)).count();
    assert!(complete * 100 >= drive.len() * 99, "{complete} of {} cycles have all robots", drive.len());
    assert!(drive.iter().all(|r| r["robots"].as_array().is_some_and(|a| a.iter().all(|s| s["held"] == false))));
    let last = drive.last().expect("cycles");
    assert!((0..3).all(|i| xi(last, i) == 0.0), "the drive ends standing: {last}");
    let pose = &last["pose"];
    let (x, theta) = (pose[0].as_f64().unwrap_or(0.0), pose[2].as_f64().unwrap_or(0.0));
    assert!(x > 0.25 && theta > 0.3, "moved to x = {x} m, θ = {theta} rad");
}

/// Waits up to `within` until the master says it stopped (a slave that is gone is named in the
/// reply as unanswered; the status command then fails, which is not asserted).
fn until_master_stopped(f: &Fleet, within: Duration) {
    let deadline = Instant::now() + within;
    loop {
        let (_, text) = host(&["status", "--fleet", "trio", "--connect", &f.endpoint, "--json"]);
        if text.contains("\"state\": \"stopped\"") || text.contains("\"state\":\"stopped\"") {
            return;
        }
        assert!(Instant::now() < deadline, "the master did not stop: {text}");
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// Waits until every robot drives (the align sequence's pre-steering is over).
fn until_driving(f: &Fleet) {
    if let Err(why) = wait_driving(f) {
        panic!("{why}");
    }
}

/// Waits up to 20 s until every robot drives; an error says what each robot did instead.
fn wait_driving(f: &Fleet) -> Result<(), String> {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let statuses = status(&f.endpoint);
        if statuses.iter().all(|r| r["state"] == "driving") {
            return Ok(());
        }
        let summary: Vec<String> = statuses
            .iter()
            .map(|r| {
                format!("{}: {} (stop reason {}, cycles {})", r["robot"], r["state"], r["stop_reason"], r["cycles"])
            })
            .collect();
        if Instant::now() >= deadline {
            return Err(format!("the formation never started driving: {summary:?}"));
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Waits until every robot drives, then holds the process of robot `i` (SIGSTOP) for `d`.
fn hold_while_driving(f: &Fleet, i: usize, d: Duration) {
    until_driving(f);
    f.nodes[i].hold(d);
}

/// `drive-short.toml` with `replace` applied to its text (each pair must match), in `dir`.
fn settings_variant(dir: &std::path::Path, name: &str, replace: &[(&str, &str)]) -> std::path::PathBuf {
    std::fs::create_dir_all(dir).expect("dir");
    let mut text = std::fs::read_to_string(example("drive-short.toml")).expect("settings");
    for (from, to) in replace {
        let changed = text.replacen(from, to, 1);
        assert_ne!(changed, text, "drive-short.toml has no '{from}'");
        text = changed;
    }
    let path = dir.join(name);
    std::fs::write(&path, text).expect("write");
    path
}

fn events_of(f: &Fleet, name: &str) -> String {
    f.drive_data(name)["events"].to_string()
}

#[test]
fn a_briefly_held_slave_reports_the_stall_and_catches_up() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    // With the formation stop for lost motion off, the longest state timeout (32 cycles) and a
    // heartbeat consumer time of 400 ms, a slave held for 20 cycles catches up and the drive ends.
    let dir = std::env::temp_dir().join(format!("mprd-runtime-held-{}", std::process::id()));
    let tolerant = settings_variant(
        &dir,
        "drive-short-tolerant.toml",
        &[
            ("max_rows_behind = 5", "max_rows_behind = 0"),
            ("state_timeout_cycles = 3", "state_timeout_cycles = 32"),
            // Drives that tolerate a node held this long (they would quick-stop after 60 ms).
            ("heartbeat_consumer_ms = 60", "heartbeat_consumer_ms = 400"),
        ],
    );
    let flow = |salt| {
        let f = start_fleet(salt);
        sequence_with_file(&f, &tolerant, &["settings", "init", "reference", "align", "start"]);
        // Twenty cycles of 10 ms: longer than the drives' table lead and the master's lookahead.
        hold_while_driving(&f, 2, Duration::from_millis(200));
        f
    };
    judged_flow("a briefly held slave", 9, &["rear"], flow, judge_held_slave);
    let _ = std::fs::remove_dir_all(&dir);
}

fn judge_held_slave(f: &Fleet) {
    let statuses = f.until_stopped(Duration::from_secs(1));
    let rear = statuses.iter().find(|s| s["robot"] == "rear").unwrap_or_else(|| panic!("no rear: {statuses:?}"));
    eprintln!("the held slave: {rear}");
    let n = |key: &str| rear[key].as_u64().unwrap_or_else(|| panic!("no number '{key}': {rear}"));
    // The slave measured its own stall and names what it did to the drives.
    assert!(n("stall_max_us") >= 180_000, "{rear}");
    assert!(n("stalls") >= 1, "{rear}");
    assert!(n("cycle_late_max_us") >= 150_000, "{rear}");
    assert!(n("pt_underruns") > 0 && n("rows_behind") >= 10, "{rear}");
    assert!(
        rear["faults"]
            .as_array()
            .is_some_and(|f| f.iter().any(|f| f.as_str().is_some_and(|f| f.contains("PT underrun")))),
        "{rear}"
    );
    // Its drives underran for the rows of the stall only (four axes, twenty rows and the lead),
    // not on: the driver found the table's lap again.
    assert!(n("pt_underruns") <= 4 * 30 && n("rows_behind") <= 30, "{rear}");
    // The drive ran to its end, and every cycle is recorded, in order.
    let data = f.drive_data("held");
    let cycles = data["cycles"].as_array().cloned().unwrap_or_default();
    let master = statuses.iter().find(|s| s["role"] == "master").unwrap_or_else(|| panic!("{statuses:?}"));
    let full = master["cycles"].as_u64().unwrap_or(0);
    assert!(full >= 280, "the drive ran to its end: {master}");
    assert_eq!(cycles.len() as u64, full, "one record per cycle");
    assert!(cycles.iter().enumerate().all(|(i, c)| c["k"].as_u64() == Some(i as u64)));
    assert!(cycles.last().is_some_and(|c| c["xi_m"] == serde_json::json!([0.0, 0.0, 0.0])), "the drive ends standing");
    assert!(!data["events"].to_string().contains("stopping"), "{}", data["events"]);
}

/// The cycles named in the master's "sent no state for N cycles" event.
fn silent_cycles(events: &str, robot: &str) -> u64 {
    let marker = format!("robot '{robot}' sent no state for ");
    let Some(at) = events.find(&marker) else { panic!("no silence of '{robot}' in {events}") };
    let rest = &events[at + marker.len()..];
    rest.split(' ').next().and_then(|n| n.parse().ok()).unwrap_or_else(|| panic!("{events}"))
}

#[test]
fn a_frozen_slave_stops_the_formation_within_the_state_timeout() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let flow = |salt| {
        let f = start_fleet(salt);
        sequence(&f, &["settings", "init", "reference", "align", "start"]);
        // Frozen for 2 s (SIGSTOP): far longer than the liveliness lease would need to notice…
        let held = Instant::now();
        hold_while_driving(&f, 2, Duration::from_millis(2000));
        assert!(held.elapsed() < Duration::from_secs(20));
        f
    };
    judged_flow("a frozen slave", 11, &["rear"], flow, judge_frozen_slave);
}

fn judge_frozen_slave(f: &Fleet) {
    let statuses = f.until_stopped(Duration::from_millis(200));
    let events = events_of(f, "frozen");
    eprintln!("events: {events}");
    // …but the master stopped the formation after state_timeout_cycles = 3 silent cycles.
    assert!(events.contains("stopping the formation"), "{events}");
    let silent = silent_cycles(&events, "rear");
    assert!((4..=8).contains(&silent), "stopped after {silent} silent cycles");
    let master = statuses.iter().find(|s| s["role"] == "master").unwrap_or_else(|| panic!("{statuses:?}"));
    assert!(master["stop_reason"].as_str().is_some_and(|r| r.contains("rear")), "{master}");
    // The frozen slave, once it runs again, has no ξ_m and stops its own wheels too.
    let rear = statuses.iter().find(|s| s["robot"] == "rear").unwrap_or_else(|| panic!("{statuses:?}"));
    assert_eq!(rear["state"], "stopped", "{rear}");
}

#[test]
fn a_cut_link_stops_the_slave_and_the_formation() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let flow = |salt| {
        // The rear slave reaches the master through a proxy that can cut the link.
        let endpoint_port = port(salt);
        let proxy = mprd_tests::LinkCut::new(port(salt + 1), &format!("127.0.0.1:{endpoint_port}"));
        let f = start_fleet_with(salt, &format!("tcp/127.0.0.1:{}", proxy.port));
        sequence(&f, &["settings", "init", "reference", "align", "start"]);
        until_driving(&f);
        proxy.set_cut(true);
        // While cut, the master stops the formation; the slave stops its wheels itself.
        until_master_stopped(&f, Duration::from_secs(20));
        proxy.set_cut(false);
        (f, proxy)
    };
    rerun_once_on_stall(
        "a cut link",
        |attempt| flow(13 + RERUN_SALT * (attempt as u16 - 1)),
        |(f, _)| fleet_stall(f, &[]),
        |(f, _)| judge_cut_link(f),
    );
}

fn judge_cut_link(f: &Fleet) {
    let statuses = f.until_stopped(Duration::from_millis(500));
    let events = events_of(f, "cut");
    eprintln!("events: {events}");
    let silent = silent_cycles(&events, "rear");
    assert!((4..=8).contains(&silent), "stopped after {silent} silent cycles");
    let rear = statuses.iter().find(|s| s["robot"] == "rear").unwrap_or_else(|| panic!("{statuses:?}"));
    let reason = rear["stop_reason"].as_str().unwrap_or_default();
    assert!(reason.contains("no ξ_m for") && reason.contains("wheels stopped"), "{rear}");
}

#[test]
fn a_subscriber_that_stops_reading_does_not_hold_the_master() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let drive = |f: &Fleet| {
        // A peer that subscribes to everything and then stops reading (frozen) for the drive.
        let mut reader =
            Node::start("mprd-host", &["echo", "mprd/trio/**", "--fleet", "trio", "--connect", &f.endpoint]);
        // Frozen once it receives: its subscription reaches the nodes.
        reader.wait_log("mprd/trio/", Duration::from_secs(20));
        reader.freeze();
        let s = f.until_stopped(Duration::from_secs(9));
        reader.resume();
        s
    };
    judged_drive(15, "drive-path.toml", drive, judge_unread_subscriber);
}

fn judge_unread_subscriber(f: &Fleet, statuses: &[Value]) {
    for s in statuses {
        let keys = ["cycle_late_max_us", "cycle_blocked_max_us", "missing", "late", "stall_max_us", "stalls"];
        eprintln!("{}: {}", s["robot"], figures(s, &keys));
    }
    for s in statuses {
        assert_eq!(s["missing"], 0, "{s}");
        assert_eq!(s["late"], 0, "{s}");
        assert!(s["cycle_blocked_max_us"].as_u64().unwrap_or(u64::MAX) <= 2000, "{s}");
    }
    let events = events_of(f, "reader");
    assert!(!events.contains("stopping"), "{events}");
}

#[test]
fn a_master_whose_log_nobody_reads_drives_on() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    // At debug level Zenoh alone logs far more than a pipe holds: every thread that logs would
    // block on the full pipe if logging wrote in place, the cycle thread among them.
    let flow = |salt| {
        let f = Trio::start(&TrioOptions { salt, master_unread: true, ..TrioOptions::default() });
        sequence(&f, &["settings", "init", "reference", "align", "start"]);
        f
    };
    judged_flow("a master whose log nobody reads", 23, &[], flow, |f| {
        let statuses = f.until_stopped(Duration::from_millis(3500));
        for s in &statuses {
            assert_eq!(s["missing"], 0, "{s}");
            assert_eq!(s["late"], 0, "{s}");
            assert!(s["cycles"].as_u64().unwrap_or(0) >= 280, "{s}");
        }
        let events = events_of(f, "unread-log");
        assert!(!events.contains("stopping"), "{events}");
    });
}

#[test]
fn a_slave_that_stops_on_its_own_stops_the_formation_and_sigterm_stops_its_drives() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let flow = |salt| {
        let mut f = start_fleet(salt);
        sequence(&f, &["settings", "init", "reference", "align", "start"]);
        until_driving(&f);
        // What `systemctl stop` does: the slave stops its drives and exits cleanly.
        let exit = f.nodes[1].terminate(Duration::from_secs(10));
        assert!(exit.is_some_and(|e| e.success()), "the slave did not exit cleanly on SIGTERM: {exit:?}");
        until_master_stopped(&f, Duration::from_secs(10));
        f
    };
    judged_flow("a slave stopped by SIGTERM", 17, &["front"], flow, |f| {
        let events = events_of(f, "sigterm");
        assert!(events.contains("robot 'front'") && events.contains("stopping the formation"), "{events}");
    });
}

#[test]
fn stop_and_status_are_answered_while_the_master_is_busy() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let f = start_fleet(19);
    sequence(&f, &["settings"]);
    // Teleop on a fleet that is not driving says at once what it waits for.
    let script = example("teleop-script.txt").display().to_string();
    let args = ["teleop", "--fleet", "trio", "--connect", f.endpoint.as_str(), "--script", script.as_str()];
    let mut teleop = Node::start_program(&mprd_tests::binary("mprd-host"), "teleop", &args);
    let deadline = Instant::now() + Duration::from_secs(10);
    while !teleop.log_text().contains("fleet 'trio' is configured; waiting up to") {
        assert!(Instant::now() < deadline && teleop.running(), "teleop said nothing:\n{}", teleop.log_text());
        std::thread::sleep(Duration::from_millis(50));
    }
    drop(teleop);
    // Init keeps every node's cycle thread busy locking the drive clocks for a while.
    let endpoint = f.endpoint.clone();
    let init = std::thread::spawn(move || host(&["init", "--fleet", "trio", "--connect", &endpoint]));
    // Stop only once the init has reached the master: a stop that overtook it would be followed
    // by an init that leaves the nodes initialised. (Init takes tens of ms here, so this waits
    // for its end; the stop is then answered while the slaves may still be answering it.)
    let deadline = Instant::now() + Duration::from_secs(20);
    while status(&f.endpoint)[0]["state"] != "initialised" {
        assert!(Instant::now() < deadline, "the init never reached the master");
        std::thread::sleep(Duration::from_millis(50));
    }
    let t = Instant::now();
    let (ok, text) = host(&["status", "--fleet", "trio", "--connect", &f.endpoint, "--json"]);
    assert!(ok, "{text}");
    let (ok, text) = host(&["stop", "--fleet", "trio", "--connect", &f.endpoint]);
    assert!(ok, "stop was not answered: {text}");
    // Two host processes (each opens a Zenoh session) in well under the 15 s a slave may take.
    assert!(t.elapsed() < Duration::from_secs(8), "{:?}", t.elapsed());
    let _ = init.join();
    let s = status(&f.endpoint);
    assert!(s.iter().all(|r| r["state"] == "stopped"), "{s:?}");
}

/// Every kind of observer a user may run beside a drive, started on fleet `f`: the stock Python
/// client (subscribed to everything, with `queries` unanswered `data` queries), `mprd-host echo`
/// of everything, `mprd-host record`, the ROS 2 bridge and the live view (`mprd-host view`; its
/// own clients are tested in view.rs). Each is waited for until it receives (the view: serves).
fn observers(f: &Fleet, queries: usize, out: &std::path::Path) -> Vec<Node> {
    let ep = f.endpoint.as_str();
    let script = mprd_tests::workspace_root().join("tests").join("py").join("observer.py");
    let script = script.display().to_string();
    let python = mprd_tests::python_with_zenoh();
    let queries = queries.to_string();
    let mcap = out.join("observed.mcap").display().to_string();
    let mut nodes = vec![
        Node::start_program(&python, "observer.py", &[&script, ep, "trio", &queries]),
        Node::start("mprd-host", &["echo", "mprd/trio/**", "--fleet", "trio", "--connect", ep]),
        Node::start("mprd-host", &["record", "--out", &mcap, "--fleet", "trio", "--connect", ep]),
        Node::start("mprd-host", &["ros2", "--fleet", "trio", "--connect", ep, "--operator", "bridge"]),
        Node::start("mprd-host", &["view", "--fleet", "trio", "--connect", ep, "--port", "0"]),
    ];
    for (node, first) in
        nodes.iter_mut().zip(["ready", "mprd/trio/", "mprd-host record: fleet", "mprd-host ros2: node", "ws://"])
    {
        node.wait_log(first, Duration::from_secs(30));
    }
    nodes
}

#[test]
fn frozen_observers_of_every_kind_cost_the_fleet_nothing() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let out = std::env::temp_dir().join(format!("mprd-observers-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&out);
    let flow = |salt| {
        let f = start_fleet(salt);
        // The observers watch from before the drive (their start-up is not what is tested).
        let watchers = observers(&f, 60, &out);
        sequence_with(&f, "drive-path.toml", &["settings", "init", "reference", "align", "start"]);
        until_driving(&f);
        for w in &watchers {
            w.freeze();
        }
        // Held for 5 s while the fleet drives: every status query is answered meanwhile.
        let held = Instant::now();
        let mut answered = Vec::new();
        while held.elapsed() < Duration::from_secs(5) {
            let asked = Instant::now();
            let (ok, text) = host(&["status", "--fleet", "trio", "--connect", &f.endpoint, "--json"]);
            let robots = serde_json::from_str::<Vec<Value>>(&text).map(|s| s.len()).unwrap_or(0);
            answered.push((ok && robots == 3, asked.elapsed()));
            std::thread::sleep(Duration::from_millis(300));
        }
        for w in &watchers {
            w.resume();
        }
        eprintln!("status during the hold (answered, took): {answered:?}");
        assert!(answered.len() >= 3 && answered.iter().all(|(ok, _)| *ok), "status unanswered: {answered:?}");
        f
    };
    judged_flow("frozen observers", 25, &[], flow, |f| {
        let statuses = f.until_stopped(Duration::from_secs(1));
        judge_unread_subscriber(f, &statuses);
    });
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_flood_of_declarations_leaves_the_master_answering_and_its_memory_bounded() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let f = start_fleet(27);
    let script = mprd_tests::workspace_root().join("tests").join("py").join("flood.py").display().to_string();
    let python = mprd_tests::python_with_zenoh();
    // Three times the same flood of an unauthorised peer: 3000 liveliness tokens of robots
    // nobody knows, 2000 subscribers and 1500 queryables in 4 s, then it leaves.
    let baseline = f.nodes[0].rss_kib();
    let mut rss = vec![baseline];
    for _ in 0..3 {
        let args = [script.as_str(), f.endpoint.as_str(), "trio", "4", "3000", "2000", "1500"];
        let mut peer = Node::start_program(&python, "flood.py", &args);
        let mut peak = 0;
        while peer.running() {
            peak = peak.max(f.nodes[0].rss_kib());
            // The master answers throughout.
            assert_eq!(status(&f.endpoint).len(), 3, "status unanswered during the flood");
        }
        assert!(peer.log_text().contains("left"), "{}", peer.log_text());
        rss.push(peak);
    }
    let after = f.nodes[0].rss_kib();
    eprintln!("master RSS (KiB): {baseline} before; at most {:?} during three equal floods; {after} after", &rss[1..]);
    // Zenoh keeps part of a peer's declarations in its routing tables after it left (what the
    // first flood added stays): bounded, the same flood again adds little.
    assert!(rss[1] - baseline.min(rss[1]) < 24 * 1024, "{rss:?} KiB");
    assert!(rss[3].saturating_sub(rss[1]) < 8 * 1024, "equal floods kept growing the master: {rss:?} KiB");
    // Tokens of robots outside the fleet never reach the actor's queue.
    let log = f.nodes[0].log_text();
    assert!(!log.contains("event queue is full"), "{log}");
    assert!(log.contains("a liveliness token of no robot of the fleet: ignored"), "{log}");
}
