//! The three test drives of SPEC §10, shortened (1.5 m instead of 5.3 m), run end to end by
//! `mprd-host launch` with real node processes: settings → init → reference → align → start,
//! drive data, report files. The bounds are the correctness bounds of this simulation (see the
//! README's comparison table for the full drives): measured on this 2-core machine in debug
//! builds, tracking stays below 0.6 mm RMS and 1.3 mm max and formations mostly within 1.5 mm;
//! the bounds leave room for a busier CI machine and its stalls while still failing on a lagging
//! heading (the predecessor's law misses the 1.5 m eye-catcher path by 40–70 mm).
//!
//! The simulated drives run inside the node processes: when the machine does not run a process
//! for a while, its "hardware" stops too, which real drives never do. Every node watches for that
//! (`mprd_node::stall`): a drive that fails while a process was held for two cycles or more is
//! run once more, the first failure and the stall printed, and the second run is judged as fully
//! (`mprd_tests::rerun_once_on_stall`). A drive that passes, or fails without such a stall, is
//! never run again. Here processes are held for 2–10 ms normally.

use mprd_tests::{binary, rerun_once_on_stall, run, workspace_root};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// Formations stay within about 1 mm here; a stall of this shared machine (a process or the
/// whole VM held for a few cycles, about one 30 s drive in fifteen) can leave a transient of up
/// to 15 mm. Robots that do not run in step (a late start, lost commands) open centimetres
/// within a second, which this bound still catches; start skew and lost commands are asserted
/// directly as well.
const FORMATION_BOUND_M: f64 = 0.025;

/// Drive cycles of the short path for an omnidirectional formation: 1.5 m at 0.3 m/s with
/// 0.4 m/s² ramps, 5.75 s = 288 cycles of 20 ms, plus the run-out.
const HOLONOMIC_CYCLES: std::ops::RangeInclusive<u64> = 288..=300;

/// Each drive runs three real-time processes on two cores: one drive at a time.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// A scenario of `deploy/scenarios/ci` (a full one above it as `../NAME`).
fn scenario(name: &str) -> PathBuf {
    workspace_root().join("deploy").join("scenarios").join("ci").join(name)
}

/// Launches `name` (with the `launch` options `extra`, e.g. `["--tracking", "predecessor"]`),
/// which must succeed, and judges its summary.json and output directory with `judge`; returns
/// them.
fn launch(name: &str, extra: &[&str], judge: impl Fn(&Value, &Path)) -> (Value, PathBuf) {
    let (summary, out, _) = launch_expecting(name, extra, true, |s, out, _| judge(s, out));
    (summary, out)
}

/// The machine stall a failed launch may be blamed on, in words: a node's process held for two
/// cycles or more, or a cycle loop late by more than 2 ms while the machine held one of its CPUs
/// even longer (the stall watch saw the machine, whose holds the blocked figure cannot always
/// tell apart: which cycle a held vCPU delayed). `None` without a summary or such a stall.
fn stall_in(summary: Option<&Value>) -> Option<String> {
    let s = summary?;
    let (held, cycle, blocked) = (f(s, "process_stall_max_ms"), f(s, "cycle_ms"), f(s, "cycle_blocked_max_ms"));
    if held >= 2.0 * cycle {
        Some(format!("the machine held a node's process for {held:.0} ms ({:.1} cycles)", held / cycle))
    } else if blocked > 2.0 && held >= blocked {
        Some(format!("a cycle loop was held {blocked:.1} ms while the machine held a CPU for {held:.0} ms"))
    } else {
        None
    }
}

/// As [`launch`], for a launch that must succeed (`succeeds`) or fail after writing its report;
/// `judge` also gets its output, which is returned too. A launch that fails (its exit or
/// `judge`) while [`stall_in`] shows a stall runs once more and is judged as fully.
fn launch_expecting(
    name: &str,
    extra: &[&str],
    succeeds: bool,
    judge: impl Fn(&Value, &Path, &str),
) -> (Value, PathBuf, String) {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let (_, text, summary, out) = rerun_once_on_stall(
        &format!("launch {name}"),
        |attempt| launch_once(name, extra, attempt),
        |(_, _, summary, _)| stall_in(summary.as_ref()),
        |(ok, text, summary, out)| {
            assert_eq!(*ok, succeeds, "launch {name}:\n{text}");
            let summary = summary.as_ref().unwrap_or_else(|| panic!("launch {name} wrote no summary.json:\n{text}"));
            judge(summary, out, text);
        },
    );
    let summary = summary.unwrap_or_default();
    (summary, out, text)
}

/// Launch `attempt` of `name`: whether it succeeded, its output, summary.json if it wrote one,
/// and the output directory (one per attempt, so that a rerun keeps the first run's files).
fn launch_once(name: &str, extra: &[&str], attempt: u32) -> (bool, String, Option<Value>, PathBuf) {
    // The node binaries must exist next to mprd-host.
    let _ = binary("mprd-master");
    let out = std::env::temp_dir().join(format!(
        "mprd-scenario-{}-{}-{}-run{attempt}",
        name.replace("../", "").replace('/', "-"),
        if extra.is_empty() { "default".to_string() } else { extra.join("").replace('-', "") },
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&out);
    let path = scenario(name).display().to_string();
    let out_s = out.display().to_string();
    let mut args = vec!["launch", path.as_str(), "--out", out_s.as_str()];
    args.extend(extra);
    let o = run("mprd-host", &args);
    let text = format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    let summary = std::fs::read_to_string(out.join("summary.json")).ok().map(|t| {
        serde_json::from_str::<Value>(&t).unwrap_or_else(|e| panic!("summary.json of {name} is not JSON ({e}): {t}"))
    });
    if let Some(s) = &summary {
        eprintln!(
            "{name} ({}): {s}",
            if extra.is_empty() { "as the scenario says".to_string() } else { extra.join(" ") }
        );
    }
    (o.status.success(), text, summary, out)
}

fn f(s: &Value, key: &str) -> f64 {
    s[key].as_f64().unwrap_or_else(|| panic!("summary has no number '{key}': {s}"))
}

/// The first drive-phase row of every wheel in drive.csv, by column name (non-numeric columns
/// read as NaN).
fn first_drive_rows(csv: &str) -> Vec<std::collections::BTreeMap<String, f64>> {
    let header: Vec<&str> = csv.lines().next().unwrap_or("").split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap_or_else(|| panic!("no column {name}"));
    let (phase, robot, wheel) = (col("phase"), col("robot"), col("wheel"));
    let mut seen = std::collections::BTreeSet::new();
    let mut out = Vec::new();
    for line in csv.lines().skip(1) {
        let cells: Vec<&str> = line.split(',').collect();
        if cells.get(phase) == Some(&"drive") && seen.insert((cells[robot].to_string(), cells[wheel].to_string())) {
            out.push(header.iter().zip(&cells).map(|(h, c)| (h.to_string(), c.parse().unwrap_or(f64::NAN))).collect());
        }
    }
    assert!(!out.is_empty(), "no drive rows");
    out
}

/// `OUT/drive.mcap` against `OUT/drive.csv` as `tests/py/ecosystem.py MODE` reads them (`mcap`
/// for a formation's drive, `mcap-own` for robots on their own paths): its report, which must
/// list no mismatch.
fn read_mcap(mode: &str, out: &Path) -> Value {
    let script = workspace_root().join("tests").join("py").join("ecosystem.py");
    let o = std::process::Command::new(mprd_tests::python_with_zenoh())
        .arg(&script)
        .arg(mode)
        .arg(out.join("drive.mcap"))
        .arg(out.join("drive.csv"))
        .output()
        .expect("python runs");
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{text}{}", String::from_utf8_lossy(&o.stderr));
    let r: Value = serde_json::from_str(&text).unwrap_or_else(|e| panic!("not JSON ({e}): {text}"));
    assert_eq!(r["mismatches"].as_array().map(Vec::len), Some(0), "{r}");
    r
}

/// drive.mcap read by the stock MCAP reader with its ROS 2 decoder (`mcap`, `mcap-ros2-support`):
/// every message decodes, one command and one odometry message per cycle of drive.csv, the
/// values of the commands, the odometry and the wheels those of the CSV.
fn check_mcap(out: &std::path::Path, robots: &[&str]) {
    let r = read_mcap("mcap", out);
    let cycles = r["csv_cycles"].as_u64().unwrap_or(0);
    let counts = &r["counts"];
    let fleet =
        r["schemas"].as_object().and_then(|m| m.keys().find(|k| k.ends_with("/cmd")).cloned()).unwrap_or_default();
    let fleet = fleet.trim_end_matches("/cmd");
    assert!(cycles > 100, "{r}");
    for (topic, n) in
        [(format!("{fleet}/cmd"), cycles), (format!("{fleet}/odom"), cycles), (format!("{fleet}/plan"), 1)]
    {
        assert_eq!(counts[&topic].as_u64(), Some(n), "{topic}: {r}");
    }
    // What moves, every cycle: the formation, and every robot's own odometry and wheels.
    assert!(counts["/tf"].as_u64().unwrap_or(0) >= cycles * (1 + robots.len() as u64) * 99 / 100, "{r}");
    let statics = r["tf_static"].to_string();
    let diagnosed = r["diagnostics"]["names"].to_string();
    for robot in robots {
        for kind in ["joint_states", "joint_commands", "odom"] {
            let topic = format!("{fleet}/{robot}/{kind}");
            let n = counts[&topic].as_u64().unwrap_or(0);
            assert!(n * 100 >= cycles * 99 && n <= cycles, "{topic}: {n} of {cycles}: {r}");
        }
        assert_eq!(r["schemas"][format!("{fleet}/{robot}/joint_states")], "sensor_msgs/msg/JointState");
        assert_eq!(r["schemas"][format!("{fleet}/{robot}/odom")], "nav_msgs/msg/Odometry");
        // Its body: a URDF that a parser mprd did not write reads and validates, with the
        // joints its joint states name.
        let urdf = &r["urdf"][robot];
        assert_eq!(urdf["valid"], true, "{robot}: {urdf}");
        let joints = urdf["joints"].to_string();
        assert!(joints.contains("_steer\"") && joints.contains("_drive\""), "{robot}: {joints}");
        assert_eq!(counts[format!("{fleet}/{robot}/robot_description")].as_u64(), Some(1), "{r}");
        assert!(statics.contains(&format!("\"base_link->{robot}/base_link\"")), "{statics}");
        assert!(statics.contains(&format!("\"odom->{robot}/odom\"")), "{statics}");
        assert!(diagnosed.contains(&format!("mprd{fleet}/{robot}")), "{diagnosed}");
    }
    assert!(counts[format!("{fleet}/scene")].as_u64().unwrap_or(0) >= 1, "{r}");
    // The instantaneous centre is shown exactly when ξ_m turns about one within 50 m.
    let csv = std::fs::read_to_string(out.join("drive.csv")).unwrap_or_default();
    let turning = csv_rows(&csv).iter().any(|c| {
        let (vx, vy, w) = (c["xi_x_mps"], c["xi_y_mps"], c["xi_theta_radps"]);
        w.abs() > 1e-6 && vx.hypot(vy) / w.abs() <= 50.0
    });
    assert_eq!(counts[format!("{fleet}/icr")].as_u64().unwrap_or(0) > 0, turning, "{r}");
    assert_eq!(r["schemas"][format!("{fleet}/scene")], "visualization_msgs/msg/MarkerArray");
    // The plan, the URDFs, the static transforms and the scene are latched (transient local).
    let latched = r["latched"].to_string();
    for topic in [format!("{fleet}/plan"), "/tf_static".into(), format!("{fleet}/scene")] {
        assert!(latched.contains(&format!("\"{topic}\"")), "{topic} not latched: {latched}");
    }
    assert!(!latched.contains(&format!("\"{fleet}/cmd\"")), "{latched}");
    for robot in robots {
        assert!(latched.contains(&format!("\"{fleet}/{robot}/robot_description\"")), "{latched}");
    }
    // Every joint has a position (the drive angle integrated), none NaN.
    assert_eq!(r["nan_positions"], 0, "{r}");
    assert!(r["diagnostics"]["count"].as_u64().unwrap_or(0) >= 3, "{r}");
    // From the statuses launch sampled too: the clock's figures, the process holds.
    let keys = r["diagnostics"]["keys"].to_string();
    assert!(keys.contains("clock uncertainty (us)") && keys.contains("process held max (us)"), "{keys}");
    // What the file says about itself.
    assert_eq!(r["metadata"]["mprd"]["schema_version"].as_str().map(|v| v.parse::<u32>().is_ok()), Some(true), "{r}");
    assert!(r["metadata"]["settings"]["json"].as_str().is_some_and(|j| j.contains("cycle_us")), "{r}");
    let attached = r["attachments"].to_string();
    assert!(
        attached.contains("\"summary.json\"") && attached.contains("scenario/") && attached.contains("fleet/"),
        "{attached}"
    );
    assert_eq!(r["schemas"][format!("{fleet}/odom")], "nav_msgs/msg/Odometry");
    assert_eq!(r["schemas"][format!("{fleet}/cmd")], "geometry_msgs/msg/TwistStamped");
    assert!(r["joint_values_checked"].as_u64().unwrap_or(0) >= 100, "{r}");
}

/// The CAN logs of a launch with `can_log = true` (`OUT/can/<robot>.log`), as python-can's
/// candump reader sees them: every line parses as a classic 11-bit frame of `channel`, the times never go
/// back, and each log holds what its bus carried both ways: a SYNC for every drive cycle (sent)
/// and every axis's TPDO1 for each (received), for `robots` (name, axes numbered 1..). The times
/// are master time: the slaves' SYNCs, which go out at the same master times as the master's,
/// lie within a millisecond of them (their clocks are hundreds of ms off true time here).
fn check_can_logs(out: &Path, channel: &str, robots: &[(&str, u8)], cycle_s: f64, cycles: usize) {
    let script = workspace_root().join("tests").join("py").join("candump.py");
    let logs: Vec<PathBuf> = robots.iter().map(|(r, _)| out.join("can").join(format!("{r}.log"))).collect();
    let o = std::process::Command::new(mprd_tests::python_with_zenoh())
        .arg(&script)
        .args(&logs)
        .output()
        .expect("python runs");
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{text}{}", String::from_utf8_lossy(&o.stderr));
    let r: Value = serde_json::from_str(&text).unwrap_or_else(|e| panic!("not JSON ({e}): {text}"));
    let syncs_of = |log: &Path| -> Vec<f64> {
        r[log.display().to_string()]["sync_times"]
            .as_array()
            .map(|a| a.iter().filter_map(Value::as_f64).collect())
            .unwrap_or_default()
    };
    for ((robot, axes), log) in robots.iter().zip(&logs) {
        let l = &r[log.display().to_string()];
        assert_eq!(l["monotonic"], true, "{robot}: {l}");
        assert_eq!(l["channels"], serde_json::json!([channel]), "{robot}");
        assert_eq!(l["not_classic_11_bit"].as_array().map(Vec::len), Some(0), "{robot}: {l}");
        assert!(syncs_of(log).len() >= cycles, "{robot}: {} SYNCs for {cycles} cycles", syncs_of(log).len());
        for node in 1..=*axes {
            let n = l["ids"][format!("{:03X}", 0x180 + node as u16)].as_u64().unwrap_or(0);
            assert!(n as usize >= cycles, "{robot}: {n} TPDO1 of node {node} for {cycles} cycles: {l}");
        }
    }
    let master = syncs_of(&logs[0]);
    for ((robot, _), log) in robots.iter().zip(&logs).skip(1) {
        let theirs = syncs_of(log);
        // For each of the master's SYNCs, the slave's nearest, if within half a cycle.
        let mut gaps: Vec<f64> = master
            .iter()
            .filter_map(|t| {
                let i = theirs.partition_point(|x| x < t);
                let near = [i.checked_sub(1), Some(i)].into_iter().flatten().filter_map(|j| theirs.get(j));
                near.map(|x| (x - t).abs()).fold(None, |m: Option<f64>, g| Some(m.map_or(g, |m| m.min(g))))
            })
            .filter(|g| *g < cycle_s / 2.0)
            .collect();
        gaps.sort_by(f64::total_cmp);
        assert!(gaps.len() >= cycles, "{robot}: {} SYNCs paired with the master's for {cycles} cycles", gaps.len());
        let median = gaps[gaps.len() / 2];
        assert!(median < 0.001, "{robot}: its SYNCs are {:.3} ms from the master's (median)", median * 1e3);
    }
}

/// What every drive must meet, and the report files every launch writes.
fn check_common(
    s: &Value,
    out: &std::path::Path,
    wheels: usize,
    robots: &[&str],
    cycles: std::ops::RangeInclusive<u64>,
) {
    assert_eq!(s["late_commands"], 0, "{s}");
    assert_eq!(s["missing_commands"], 0, "{s}");
    assert_eq!(s["pt_underruns"], 0, "{s}");
    assert_eq!(s["reconfigured_commands"], 0, "every plan lies in its formation's B_m: {s}");
    assert_eq!(s["reconfigured_max_distance"], 0.0, "{s}");
    assert!(s["faults"].as_array().is_some_and(|a| a.is_empty()), "{s}");
    let n = s["cycles"].as_u64().unwrap_or(0);
    assert!(cycles.contains(&n), "{n} drive cycles, expected {cycles:?}");
    assert!(f(s, "end_error_m") < 0.01, "{s}");
    // The drives start within a fraction of a cycle of each other, on true time, beyond what
    // the machine held a node's process as its drives began (which no software can undo).
    assert!(f(s, "start_skew_max_us") < 5000.0 + f(s, "start_held_max_us"), "{s}");
    assert!(f(s, "bus_load_max_fraction") > 0.0 && f(s, "bus_load_max_fraction") < 0.5, "{s}");
    // Nothing inside a node held its cycle loop up (lateness its process's stalls do not
    // explain), and every node's cycle thread ran real-time where this machine permits it.
    assert!(f(s, "cycle_blocked_max_ms") <= 2.0, "{s}");
    // Every node's cost over the drive, from /proc: a share of a core that it really used
    // (simulated drives included, and they are part of it), and its peak memory.
    let footprint = s["footprint"].as_array().cloned().unwrap_or_default();
    let named: Vec<&str> = footprint.iter().filter_map(|n| n["robot"].as_str()).collect();
    assert_eq!(named, robots, "{s}");
    for n in &footprint {
        let (cpu, sim, own) = (f(n, "cpu_percent"), f(n, "sim_drives_cpu_percent"), f(n, "node_cpu_percent"));
        assert!(cpu > 0.0 && cpu < 100.0 && sim > 0.0 && sim < cpu, "{n}");
        assert!((own - (cpu - sim)).abs() < 0.02, "{n}");
        assert!(f(n, "rss_max_mib") > 1.0 && f(n, "rss_max_mib") < 1024.0, "{n}");
    }
    for file in ["path.svg", "errors.svg", "steering.svg", "speeds.svg", "following.svg", "twist.svg", "timing.svg"] {
        let text = std::fs::read_to_string(out.join(file)).unwrap_or_default();
        assert!(text.starts_with("<svg") && text.contains("<polyline"), "{file} is not a plot");
        if file != "path.svg" {
            // Over time: the align phase shaded; the figures written on the plots.
            assert!(text.contains(">align</text>"), "{file}: no align phase shaded");
        }
    }
    let errors = std::fs::read_to_string(out.join("errors.svg")).unwrap_or_default();
    assert!(errors.contains("RMS ") && !errors.contains("RMS —"), "errors.svg has no figures");
    let timing = std::fs::read_to_string(out.join("timing.svg")).unwrap_or_default();
    // Every slave's clock error with its uncertainty band (a filled area), and the held count.
    assert!(timing.contains("held in all"), "timing.svg");
    assert_eq!(timing.contains("<polygon"), robots.len() > 1, "timing.svg: a band for each slave, none without");
    let csv = std::fs::read_to_string(out.join("drive.csv")).expect("drive.csv");
    // Align pre-steered every wheel: at the first drive cycle each stands at its setpoint, so
    // rolling starts at once (the predecessor waited up to 0.8 s here).
    for row in first_drive_rows(&csv) {
        let (set, actual) = (row["beta_set_rad"], row["beta_actual_rad"]);
        let error = (actual - set + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
        assert!(error.abs() < 0.05, "a wheel is {error} rad off its steering setpoint at the start");
    }
    let rows = csv.lines().count() as u64 - 1;
    let records = s["cycles"].as_u64().unwrap_or(0) + s["align_cycles"].as_u64().unwrap_or(0);
    // One row per cycle and wheel; telemetry may drop a robot's state now and then (it is sent
    // with congestion control Drop), at most one cycle in a hundred.
    let expected = records * wheels as u64;
    assert!(rows <= expected && rows * 100 >= expected * 99, "{rows} rows for {records} cycles of {wheels} wheels");
    assert!(s["mode"]["kind"].is_string(), "mode is machine-readable: {s}");
    check_mcap(out, robots);
}

#[test]
fn drive1_five_wheels_fixed_theta() {
    // At the SCHED_FIFO priority it is given (the nodes' default is 50).
    launch("drive1-five-wheels.toml", &["--rt-priority", "37"], |s, out| {
        check_common(s, out, 5, &["robot5"], HOLONOMIC_CYCLES);
        let scheduling = s["realtime"].to_string();
        assert!(scheduling.contains("SCHED_FIFO 37") && !scheduling.contains("50"), "{scheduling}");
        assert!(f(s, "tracking_rms_m") < 0.006 && f(s, "tracking_max_m") < 0.015, "{s}");
        assert!(f(s, "heading_rms_rad") < 0.01, "{s}");
        assert_eq!(f(s, "formation_max_m"), 0.0, "one robot is its own formation");
    });
}

#[test]
fn drive2_pair_fixed_theta_keeps_the_formation() {
    launch("drive2-pair.toml", &[], |s, out| {
        check_common(s, out, 5, &["master", "slave"], HOLONOMIC_CYCLES);
        // The scenario logs the buses (`can_log = true`): python-can reads both logs.
        check_can_logs(out, "sim", &[("master", 6), ("slave", 4)], 0.020, f(s, "cycles") as usize);
        assert!(f(s, "tracking_rms_m") < 0.006 && f(s, "tracking_max_m") < 0.015, "{s}");
        assert!(f(s, "formation_max_m") < FORMATION_BOUND_M, "the gap the predecessor opened: {s}");
        assert!(f(s, "clock_offset_error_max_us") < 3000.0, "{s}");
        // Elmo PT: three cycles of interpolation and two lead rows, as measured.
        assert_eq!(s["drive_lag_cycles"], 5, "{s}");
        assert!((f(s, "drive_delay_cycles") - 5.0).abs() <= 0.25, "{s}");
    });
}

#[test]
fn drive2_pair_with_its_drives_in_processes_of_their_own_drives_as_well() {
    launch("drive2-pair-process.toml", &[], |s, out| {
        assert_eq!(s["late_commands"], 0, "{s}");
        assert_eq!(s["missing_commands"], 0, "{s}");
        assert_eq!(s["pt_underruns"], 0, "{s}");
        assert!(s["faults"].as_array().is_some_and(|a| a.is_empty()), "{s}");
        let n = s["cycles"].as_u64().unwrap_or(0);
        assert!(HOLONOMIC_CYCLES.contains(&n), "{n} drive cycles");
        assert!(f(s, "tracking_rms_m") < 0.006 && f(s, "tracking_max_m") < 0.015, "{s}");
        assert!(f(s, "formation_max_m") < FORMATION_BOUND_M, "{s}");
        assert!(f(s, "end_error_m") < 0.01, "{s}");
        // The drives ran where the scenario says: each robot's hub and simulator, whose CPU is
        // the simulated drives' share of the node's.
        for robot in ["master", "slave"] {
            let hub = std::fs::read_to_string(out.join("logs").join(format!("{robot}-hub.log"))).unwrap_or_default();
            let sim = std::fs::read_to_string(out.join("logs").join(format!("{robot}-drives.log"))).unwrap_or_default();
            assert!(hub.contains("mprd-can-hub: socketcand on 127.0.0.1:"), "{robot}: {hub}");
            assert!(sim.contains("mprd-drive-sim: ") && sim.contains(" on socketcand 127.0.0.1:"), "{robot}: {sim}");
            // Stopped after their node and before their hub: nothing went missing.
            assert!(!sim.contains("WARN") && !sim.contains("ERROR"), "{robot}: {sim}");
        }
        for node in s["footprint"].as_array().cloned().unwrap_or_default() {
            assert!(f(&node, "sim_drives_cpu_percent") > 0.0 && f(&node, "node_cpu_percent") > 0.0, "{node}");
        }
        // Every frame crossed the hub: the logs hold what they hold in one process.
        check_can_logs(out, "can0", &[("master", 6), ("slave", 4)], 0.020, n as usize);
    });
}

/// The pair with CiA 402 CSP drives on both robots (the slave's homed by the drives' own
/// method): the same drive, with a drive delay of two cycles instead of 3 + lead rows.
#[test]
fn drive2_pair_with_cia402_csp_drives_keeps_the_formation_two_cycles_behind() {
    launch("drive2-pair-csp.toml", &[], |s, out| {
        check_common(s, out, 5, &["master", "slave"], HOLONOMIC_CYCLES);
        assert!(f(s, "tracking_rms_m") < 0.006 && f(s, "tracking_max_m") < 0.015, "{s}");
        assert!(f(s, "formation_max_m") < FORMATION_BOUND_M, "{s}");
        assert_eq!(s["drive_lag_cycles"], 2, "{s}");
        assert!((f(s, "drive_delay_cycles") - 2.0).abs() <= 0.25, "{s}");
        // Every target crossed the bus as an RPDO1 (0x200 + node, controlword and target).
        let log = std::fs::read_to_string(out.join("can").join("slave.log")).expect("slave's CAN log");
        let rpdos = log.lines().filter(|l| l.contains(" 201#0F00")).count() as f64;
        assert!(rpdos >= f(s, "cycles"), "{rpdos} RPDO1s to node 1 for {} cycles", f(s, "cycles"));
    });
}

/// Drives of both profiles in one formation, each robot's in a process of its own: the CSP
/// slave holds its targets back to the Elmo master's lag, and the formation moves in step.
#[test]
fn drive2_pair_of_both_profiles_moves_in_step() {
    launch("drive2-pair-mixed.toml", &[], |s, _| {
        // (Drives in processes of their own: no simulated drive in the node to time the start by.)
        assert_eq!(
            (&s["late_commands"], &s["missing_commands"], &s["pt_underruns"]),
            (&0.into(), &0.into(), &0.into()),
            "{s}"
        );
        assert!(s["faults"].as_array().is_some_and(|a| a.is_empty()), "{s}");
        assert!(HOLONOMIC_CYCLES.contains(&s["cycles"].as_u64().unwrap_or(0)), "{s}");
        assert!(f(s, "end_error_m") < 0.01, "{s}");
        assert!(f(s, "tracking_rms_m") < 0.006 && f(s, "tracking_max_m") < 0.015, "{s}");
        assert!(f(s, "formation_max_m") < FORMATION_BOUND_M, "{s}");
        assert_eq!(s["drive_lag_cycles"], 5, "three cycles of PT interpolation and two lead rows: {s}");
        assert!((f(s, "drive_delay_cycles") - 5.0).abs() <= 0.25, "{s}");
    });
}

#[test]
fn drive3_distributed_eye_catcher_beats_the_predecessor() {
    let (s, _) = launch("drive3-distributed.toml", &[], |s, out| {
        check_common(s, out, 2, &["left", "right"], HOLONOMIC_CYCLES);
        // The formation stood at θ = 0; align turned it to face p_eye from the start point.
        let csv = std::fs::read_to_string(out.join("drive.csv")).expect("drive.csv");
        let theta = first_drive_rows(&csv)[0]["theta_rad"];
        assert!((theta - (-0.5f64).atan2(1.0)).abs() < 0.01, "started at θ = {theta} rad");
        assert!(f(s, "tracking_rms_m") < 0.006 && f(s, "tracking_max_m") < 0.015, "{s}");
        assert!(f(s, "heading_rms_rad") < 0.02, "{s}");
        assert!(f(s, "formation_max_m") < FORMATION_BOUND_M, "{s}");
    });
    // The same drive with the predecessor's law (θ from the lagging odometry, open loop).
    launch("drive3-distributed.toml", &["--tracking", "predecessor"], |old, _| {
        assert_eq!(old["tracking"], "predecessor");
        assert!(
            f(&s, "tracking_rms_m") < 0.5 * f(old, "tracking_rms_m"),
            "mprd {} m vs predecessor {} m",
            f(&s, "tracking_rms_m"),
            f(old, "tracking_rms_m")
        );
    });
}

#[test]
fn a_bad_scenario_is_refused_with_its_file_and_line() {
    let dir = std::env::temp_dir().join(format!("mprd-bad-scenario-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "name = \"x\"\nfleet = \"nowhere.toml\"\n[drive]\ncycle_ms = 20\nlookahead = -1\n")
        .expect("write");
    let o = run("mprd-host", &["launch", &bad.display().to_string(), "--out", &dir.join("out").display().to_string()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(err.contains("bad.toml: line 5") && err.contains("lookahead"), "{err}");
}

/// The car-like formation (two steered wheels in front, two fixed wheels with collinear axles
/// behind; B_m = span(ẋ, θ̇) at the rear axle) in tangent mode: the nonholonomic law keeps it on
/// the path without ever asking for sideways motion, the clothoid joints and the steering-aware
/// speed profile keep the front wheels with their setpoints, and the fixed wheel at −120° was
/// brought there without a following error.
#[test]
fn a_car_like_formation_drives_tangent_inside_its_b_m() {
    launch("car-tangent.toml", &[], |s, out| {
        // The S-bend of the short path turns the front wheels from +46° to −46°: the steering
        // limits slow the formation there (328 cycles here).
        check_common(s, out, 4, &["front-left", "front-right", "rear-left", "rear-right"], 300..=360);
        assert_eq!(s["tracking_law"], "nonholonomic", "{s}");
        assert!(f(s, "tracking_rms_m") < 0.003 && f(s, "tracking_max_m") < 0.008, "{s}");
        assert!(f(s, "heading_max_rad") < 1f64.to_radians(), "{s}");
        assert!(f(s, "formation_max_m") < FORMATION_BOUND_M, "{s}");
        assert!(f(s, "steer_error_max_rad") < 3f64.to_radians(), "{s}");
        // Every executed ξ_m (drive.csv columns 4–6) lies in B_m: no ẏ at p0,m.
        let csv = std::fs::read_to_string(out.join("drive.csv")).expect("csv");
        for line in csv.lines().skip(1) {
            let c: Vec<f64> = line.split(',').skip(3).take(3).map(|v| v.parse().unwrap_or(f64::NAN)).collect();
            assert!(c[1].abs() < 1e-9, "ξ_m {c:?} is not in B_m: {line}");
        }
    });
}

/// Test drive 1's robot loses wheel 3 to `free` (both amplifiers off) 2 s into the drive: it
/// classifies the fault, the master finds B_m unchanged (four wheels are left) and the drive goes
/// on to its end, the IK no longer driving or steering that wheel.
#[test]
fn a_robot_that_loses_a_wheel_drives_on() {
    launch("fault-free-wheel.toml", &[], |s, out| {
        let events = s["fault_events"].as_array().cloned().unwrap_or_default();
        assert_eq!(events.len(), 1, "{s}");
        let e = &events[0];
        assert_eq!(
            (e["robot"].as_str(), e["wheel"].as_u64(), e["mode"].as_str()),
            (Some("robot5"), Some(3), Some("free")),
            "{e}"
        );
        assert_eq!((e["dim_b_before"].as_u64(), e["dim_b_after"].as_u64()), (Some(3), Some(3)), "{e}");
        assert_eq!(e["decision"], "continue", "{e}");
        assert!(e["reaction_cycles"].as_u64().is_some_and(|n| n <= 2), "{e}");
        assert!(s["stop_reason"].is_null(), "{s}");
        assert_eq!(s["late_commands"], 0, "{s}");
        assert_eq!(s["missing_commands"], 0, "{s}");
        assert_eq!(s["pt_underruns"], 0, "the faulted axes' stopped tables are not underruns: {s}");
        assert!(HOLONOMIC_CYCLES.contains(&s["cycles"].as_u64().unwrap_or(0)), "{s}");
        assert!(f(s, "tracking_rms_m") < 0.006 && f(s, "end_error_m") < 0.01, "{s}");
        // After the fault, wheel 3 is neither driven nor steered.
        let csv = std::fs::read_to_string(out.join("drive.csv")).expect("csv");
        let rows = csv_rows(&csv);
        let late: Vec<_> = rows.iter().filter(|r| r["wheel"] == 3.0 && r["t_s"] > 2.5).collect();
        assert!(late.len() > 100);
        assert!(late.iter().all(|r| r["omega_set_radps"] == 0.0), "wheel 3 still driven");
        assert!(late.windows(2).all(|w| w[0]["beta_set_rad"] == w[1]["beta_set_rad"]), "wheel 3 still steered");
    });
}

/// Test drive 1's robot: the steering of wheel 1 blocks in the first curve. Its drive reports
/// a following error, the robot classifies it as `steer_blocked`, the master finds dim B_m 3 → 2
/// and the rest of the path outside it, and the formation brakes to a standstill within its
/// limits; `launch` writes every report and fails.
#[test]
fn a_robot_whose_steering_blocks_mid_curve_stops() {
    launch_expecting("fault-steer-blocked.toml", &[], false, |s, out, text| {
        assert!(text.contains("the drive was stopped") && text.contains("steer_blocked"), "{text}");
        let events = s["fault_events"].as_array().cloned().unwrap_or_default();
        assert_eq!(events.len(), 1, "{s}");
        let e = &events[0];
        assert_eq!((e["wheel"].as_u64(), e["mode"].as_str()), (Some(1), Some("steer_blocked")), "{e}");
        assert_eq!((e["dim_b_before"].as_u64(), e["dim_b_after"].as_u64()), (Some(3), Some(2)), "{e}");
        assert_eq!(e["decision"], "stop", "{e}");
        assert!(e["reaction_cycles"].as_u64().is_some_and(|n| n <= 2), "{e}");
        assert!(s["stop_reason"].as_str().is_some_and(|r| r.contains("braked to a standstill")), "{s}");
        assert!(s["cycles"].as_u64().unwrap_or(0) < 288, "it stopped before the end: {s}");
        for file in ["drive.csv", "path.svg", "errors.svg", "steering.svg", "speeds.svg", "timing.svg", "drive.mcap"] {
            assert!(out.join(file).exists(), "{file} was not written");
        }
        // It braked: ξ_m falls by at most the path's deceleration (0.4 m/s²) per cycle, to zero. (From
        // the recorded data at full precision: drive.csv's six decimals alone move a difference of
        // two speeds by up to 1.4e-6 m/s.)
        let data: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("drive-data.json")).expect("drive data"))
                .expect("drive data is JSON");
        let fault_k = e["cycle"].as_u64().unwrap_or(0);
        let mut cycles: Vec<&serde_json::Value> = data["cycles"]
            .as_array()
            .map(|c| c.iter().filter(|r| r["k"].as_u64().is_some_and(|k| k >= fault_k)).collect())
            .unwrap_or_default();
        cycles.sort_by_key(|r| r["k"].as_u64());
        let xi = |r: &serde_json::Value, i: usize| r["xi_m"][i].as_f64().unwrap_or(f64::NAN);
        let speeds: Vec<f64> = cycles.iter().map(|r| xi(r, 0).hypot(xi(r, 1))).collect();
        assert!(speeds.len() > 10, "{speeds:?}");
        assert!(speeds.windows(2).all(|w| w[0] - w[1] <= 0.4 * 0.02 + 1e-6), "{speeds:?}");
        assert_eq!(speeds.last().copied(), Some(0.0), "{speeds:?}");
    });
}

/// Two wheels fail at the same instant: one decision each, one stop, and the stop reason names
/// both wheels.
#[test]
fn several_wheels_failing_at_once_stop_the_drive_once_naming_them() {
    launch_expecting("fault-two-wheels.toml", &[], false, |s, _, text| {
        assert!(text.contains("the drive was stopped"), "{text}");
        let events = s["fault_events"].as_array().cloned().unwrap_or_default();
        let wheels: Vec<u64> = events.iter().filter_map(|e| e["wheel"].as_u64()).collect();
        assert!(wheels.contains(&1) && wheels.contains(&4), "{s}");
        assert!(events.iter().any(|e| e["decision"] == "stop"), "{s}");
        let reason = s["stop_reason"].as_str().unwrap_or_default();
        assert!(reason.contains("wheel 1 is") && reason.contains("wheel 4 is"), "one stop naming both: {s}");
        assert!(s["cycles"].as_u64().unwrap_or(0) < 288, "it stopped before the end: {s}");
    });
}

/// Test drive 2 with both robots given only by their contact tables: the master's fleet and the
/// slave node (started with `--cells`, no model file) find the models by the geometry protocol,
/// and the drive is as good as with the model files.
#[test]
fn robots_given_by_their_contact_tables_drive_end_to_end() {
    // With the live view served beside it (on any free port): it serves, follows the drive and
    // ends with it (its clients are tested in view.rs).
    launch("drive2-pair-cells.toml", &["--view", "0"], |s, out| {
        check_common(s, out, 5, &["master", "slave"], HOLONOMIC_CYCLES);
        let view = std::fs::read_to_string(out.join("logs").join("view.log")).unwrap_or_default();
        assert!(view.contains("ws://127.0.0.1:") && view.contains("mprd-host view: ended"), "{view}");
        assert!(f(s, "tracking_rms_m") < 0.006 && f(s, "tracking_max_m") < 0.015, "{s}");
        assert!(f(s, "formation_max_m") < FORMATION_BOUND_M, "{s}");
        assert!(!out.join("models").join("slave.toml").exists(), "the slave was handed a model file");
        let log = std::fs::read_to_string(out.join("logs").join("slave.log")).unwrap_or_default();
        assert!(log.contains("ready"), "{log}");
    });
}

/// Every row of a `drive.csv` by column name (the phase column as 0, drive, or 1, align).
fn csv_rows(csv: &str) -> Vec<std::collections::BTreeMap<String, f64>> {
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    lines
        .map(|l| {
            header
                .iter()
                .zip(l.split(','))
                .map(|(h, v)| (h.to_string(), v.parse().unwrap_or(if v == "align" { 1.0 } else { 0.0 })))
                .collect()
        })
        .collect()
}

/// A plan the formation cannot follow is refused at settings, before anything moves: the car
/// in fixed θ would have to move sideways in every arc.
#[test]
fn a_plan_outside_b_m_is_refused_at_settings() {
    let dir = std::env::temp_dir().join(format!("mprd-refused-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let car = std::fs::read_to_string(scenario("car-tangent.toml")).expect("car scenario");
    let fleet = workspace_root().join("deploy/examples/car.toml").display().to_string();
    let path = scenario("../paths/short.toml").display().to_string();
    let fixed = car
        .replace("mode = \"tangent\"", "mode = \"fixed_theta\"\ntheta = 0.0")
        .replace("\"../../examples/car.toml\"", &format!("{fleet:?}"))
        .replace("\"../paths/short.toml\"", &format!("{path:?}"));
    assert!(fixed.contains("fixed_theta"));
    std::fs::write(dir.join("fixed.toml"), fixed).expect("write");
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let out = dir.join("out");
    let o = run(
        "mprd-host",
        &["launch", &dir.join("fixed.toml").display().to_string(), "--out", &out.display().to_string()],
    );
    let text = format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(!o.status.success(), "{text}");
    assert!(text.contains("segment 2 (arc)") && text.contains("needs ẏ"), "{text}");
    assert!(text.contains("translate along x_R,m and rotate about p0,m"), "{text}");
    assert!(!out.join("drive.csv").exists(), "nothing drove");
}

/// What every drive of robots on their own paths must show: no late or missing command, no
/// underrun, no fault; every robot on its path and at its end within 5 mm; no two footprints
/// closer than the clearance, recomputed from the recorded poses; the plots; the MCAP with
/// every robot's own odometry and its frame moving on /tf where drive.csv has it.
fn check_own_paths(s: &Value, out: &Path, robots: &[&str]) {
    assert_eq!(s["late_commands"], 0, "{s}");
    assert_eq!(s["missing_commands"], 0, "{s}");
    assert_eq!(s["pt_underruns"], 0, "{s}");
    assert_eq!(s["reconfigured_commands"], 0, "every robot's path lies in its own B_i: {s}");
    assert!(s["faults"].as_array().is_some_and(|a| a.is_empty()), "{s}");
    assert!(s["stop_reason"].is_null(), "{s}");
    assert_eq!(s["mode"]["kind"], "own_paths", "{s}");
    let own = &s["own_paths"];
    let clearance = f(own, "clearance_m");
    // None: no two came within 0.25 m more than the clearance (outside the contact zones).
    let closest = own["min_clearance_m"].as_f64().unwrap_or(f64::INFINITY);
    assert!(closest >= clearance, "the robots came closer than the clearance: {own}");
    assert!(f(own, "plan_ms") > 0.0 && f(own, "makespan_s") >= f(own, "longest_alone_s"), "{own}");
    assert!(f(s, "cycles") >= f(own, "makespan_s") / f(s, "cycle_ms") * 1e3, "the drive ended early: {s}");
    let named: Vec<&str> =
        own["robots"].as_array().map_or(Vec::new(), |r| r.iter().filter_map(|r| r["robot"].as_str()).collect());
    assert_eq!(named, robots, "{own}");
    for r in own["robots"].as_array().into_iter().flatten() {
        assert!(f(r, "end_error_m") < 0.005 && f(r, "tracking_max_m") < 0.005, "{r}");
    }
    let path = std::fs::read_to_string(out.join("path.svg")).unwrap_or_default();
    for robot in robots {
        assert!(path.contains(&format!(">{robot} 0")), "path.svg has no time marks of {robot}");
    }
    for file in ["path.svg", "errors.svg", "steering.svg", "speeds.svg", "following.svg", "timing.svg"] {
        let text = std::fs::read_to_string(out.join(file)).unwrap_or_default();
        assert!(text.starts_with("<svg") && text.contains("<polyline"), "{file} is not a plot");
    }
    let r = read_mcap("mcap-own", out);
    let records = r["records"].as_u64().unwrap_or(0);
    for robot in robots {
        assert!(f(&r["travelled_m"], robot) > 1.0, "{robot} did not move on /tf: {r}");
        let own_odometry = format!("/{robot}/odom");
        let counts = r["counts"].as_object().into_iter().flatten();
        let odom = counts.filter(|(k, _)| k.ends_with(&own_odometry)).find_map(|(_, v)| v.as_u64());
        assert!(odom.is_some_and(|n| n * 100 >= records * 99), "{robot}'s own odometry: {r}");
    }
}

#[test]
fn four_robots_swap_corners_on_their_own_paths_without_touching() {
    launch("../swap4.toml", &[], |s, out| {
        check_own_paths(s, out, &["r1", "r2", "r3", "r4"]);
        assert!(s["own_paths"]["min_clearance_m"].is_number(), "they pass each other closely: {s}");
    });
}

#[test]
fn a_pair_drives_in_joins_drives_coupled_and_parts() {
    launch("pair-part-join.toml", &[], |s, out| {
        check_own_paths(s, out, &["master", "slave"]);
        let own = &s["own_paths"];
        assert_eq!(s["mode_text"], "2 robots in 3 phases (1 joins)", "{s}");
        // The join: both within 5 mm of their places, on their own odometry.
        let joins = own["joins"].as_array().cloned().unwrap_or_default();
        assert_eq!(joins.len(), 1, "{own}");
        assert!(f(&joins[0], "dock_error_max_m") < 0.005, "{own}");
        assert!(s["events"].to_string().contains("join for phase 2: every robot within"), "{s}");
        // The coupled phase tracks as test drive 2 does, and keeps the figure.
        let coupled = own["coupled"].as_array().cloned().unwrap_or_default();
        assert_eq!(coupled.len(), 1, "{own}");
        assert!(f(&coupled[0], "tracking_max_m") < 0.001, "{own}");
        assert!(f(&coupled[0], "formation_max_m") < 0.002, "{own}");
    });
}

/// A join the robots miss (its tolerance below what their odometry shows): the master stops the
/// drive at the join, naming the robot and by how much, and the coupled phase never drives.
#[test]
fn a_join_outside_its_tolerance_stops_the_drive_naming_the_robot() {
    launch_expecting("pair-join-off.toml", &[], false, |s, out, text| {
        assert!(text.contains("the drive was stopped"), "{text}");
        let reason = s["stop_reason"].as_str().unwrap_or_default();
        assert!(reason.contains("join for phase 2: robot '") && reason.contains("mm from its place"), "{s}");
        assert!(reason.contains("(tolerance 0.10 mm)"), "{s}");
        let own = &s["own_paths"];
        let joins = own["joins"].as_array().cloned().unwrap_or_default();
        assert!(joins.len() == 1 && f(&joins[0], "dock_error_max_m") > 0.0001, "{own}");
        let driven_s = f(s, "cycles") * f(s, "cycle_ms") / 1e3;
        assert!(driven_s < f(own, "makespan_s") - 3.0, "it stopped at the join: {s}");
        for file in ["drive.csv", "path.svg", "summary.json", "drive.mcap"] {
            assert!(out.join(file).exists(), "{file} was not written");
        }
    });
}

/// A wheel fault on one robot on its own path brakes every robot (the schedule keeps the gaps only
/// while all follow it) to a standstill, and the drive stops naming the wheel; no two robots came
/// closer than the clearance.
#[test]
fn a_wheel_fault_on_one_robot_on_its_own_path_brakes_every_robot() {
    launch_expecting("cross3-fault.toml", &[], false, |s, out, text| {
        assert!(text.contains("the drive was stopped"), "{text}");
        let events = s["fault_events"].as_array().cloned().unwrap_or_default();
        assert!(events.iter().any(|e| e["robot"] == "c" && e["wheel"] == 1 && e["decision"] == "stop"), "{s}");
        assert!(s["stop_reason"].as_str().is_some_and(|r| r.contains("robot 'c' wheel 1")), "{s}");
        let closest = s["own_paths"]["min_clearance_m"].as_f64().unwrap_or(f64::INFINITY);
        assert!(closest >= 0.1, "{s}");
        // Every robot had all but stopped when the drive ended (its last recorded twist: a
        // state of the last cycles may come too late to be recorded): all of them braked.
        let data: Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("drive-data.json")).unwrap_or_default())
                .unwrap_or_default();
        let mut cycles: Vec<&Value> = data["cycles"].as_array().map(|c| c.iter().collect()).unwrap_or_default();
        cycles.sort_by_key(|r| r["k"].as_u64());
        for robot in ["a", "b", "c"] {
            let last =
                cycles.iter().rev().find_map(|r| r["robots"].as_array()?.iter().find(|x| x["robot"] == robot).cloned());
            let xi: Vec<f64> = last
                .and_then(|l| l["xi"].as_array().map(|x| x.iter().filter_map(Value::as_f64).collect()))
                .unwrap_or_default();
            assert!(xi.len() == 3 && xi[0].hypot(xi[1]) < 0.01, "{robot} still moves: {xi:?}");
        }
    });
}

#[test]
fn robots_of_three_models_cross_on_their_own_paths_without_touching() {
    launch("cross3.toml", &[], |s, out| {
        check_own_paths(s, out, &["a", "b", "c"]);
        // Two of them wait for the others to pass.
        assert!(f(&s["own_paths"], "makespan_s") > f(&s["own_paths"], "longest_alone_s") + 1.0, "{s}");
    });
}
