//! mprd seen by software mprd did not write, with real processes on loopback: the stock Python
//! Zenoh client (`eclipse-zenoh`) reads every node's status with a default `get` and every topic
//! with its encoding, the JSON mirror validates against `deploy/schemas` (`jsonschema`), a live
//! MCAP recording decodes with `mcap` + `mcap-ros2-support`, and a ROS 2 client built from
//! `rosbags` (CDR, RIHS01 type hashes) drives the formation through `mprd-host ros2` on
//! rmw_zenoh's keys and reads its odometry. (The MCAP of `launch` is checked against drive.csv in
//! `scenarios.rs`.)

use mprd_tests::{
    example, host, python_with_zenoh, rerun_once_on_stall, stall_in_statuses, workspace_root, Node, Trio, TrioOptions,
};
use serde_json::Value;
use std::time::{Duration, Instant};

/// Runs `tests/py/ecosystem.py ARGS` and returns its JSON report.
fn python(args: &[&str]) -> Value {
    let script = workspace_root().join("tests").join("py").join("ecosystem.py");
    let o = std::process::Command::new(python_with_zenoh()).arg(script).args(args).output().expect("python runs");
    let text = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(o.status.success(), "ecosystem.py {args:?} failed: {text}{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("ecosystem.py {args:?}: not JSON ({e}): {text}"))
}

fn statuses(f: &Trio) -> Vec<Value> {
    mprd_tests::statuses_at(&f.endpoint)
}

fn wait_for(f: &Trio, state: &str, within: Duration) {
    let deadline = Instant::now() + within;
    while !statuses(f).iter().all(|r| r["state"] == state) {
        assert!(Instant::now() < deadline, "the fleet never was {state}: {:?}", statuses(f));
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// The ROS 2 key names of mprd's JSON samples: `application/json;mprd.<Type>`.
fn json_type(encoding: &str) -> &str {
    encoding.split_once(";mprd.").map_or("", |(_, t)| t)
}

#[test]
fn tools_mprd_did_not_write_inspect_record_and_drive_a_fleet() {
    // A fleet drive: once more if it failed while the machine held a node's process for
    // `STALL_LIMIT_US` or more (the formation then stops, as it must; nothing is left to see).
    rerun_once_on_stall(
        "the ecosystem drive",
        |attempt| {
            let salt = 61 + 100 * (attempt as u16 - 1);
            Trio::start(&TrioOptions { salt, extra: vec!["--json-mirror".into()], ..TrioOptions::default() })
        },
        // The drive's settings are saved once more midway (the bridge's settings service), which
        // restarts the nodes' counters: a stall before that was noted then.
        |f| {
            stall_in_statuses(&statuses(f), &[])
                .or_else(|| STALL_BEFORE_NEW_SETTINGS.lock().ok().and_then(|mut s| s.take()))
        },
        inspect_record_and_drive,
    );
}

/// The longest machine stall the nodes reported before the bridge's settings service gave them
/// new settings (and so new counters), in words: what a failure may be blamed on.
static STALL_BEFORE_NEW_SETTINGS: std::sync::Mutex<Option<String>> = std::sync::Mutex::new(None);

/// What [`tools_mprd_did_not_write_inspect_record_and_drive_a_fleet`] does with fleet `f`.
fn inspect_record_and_drive(f: &Trio) {
    if let Ok(mut s) = STALL_BEFORE_NEW_SETTINGS.lock() {
        *s = None;
    }
    f.sequence(&example("teleop.toml"), &["settings", "init", "reference", "align", "start"]);
    let dir = std::env::temp_dir().join(format!("mprd-ecosystem-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let live = dir.join("live.mcap");
    let live_s = live.display().to_string();
    let mut recorder =
        Node::start("mprd-host", &["record", "--fleet", "trio", "--connect", &f.endpoint, "--out", &live_s]);
    let mut bridge = Node::start("mprd-host", &["ros2", "--fleet", "trio", "--connect", &f.endpoint]);
    wait_for(f, "driving", Duration::from_secs(20));

    // The stock Zenoh client: one status per node with a default get, every sample with a
    // non-default encoding, every JSON sample valid against its schema.
    let schemas = workspace_root().join("deploy").join("schemas").display().to_string();
    let r = python(&["inspect", &f.endpoint, "trio", &schemas, "2"]);
    let status = r["status"].as_array().cloned().unwrap_or_default();
    let mut robots: Vec<&str> = status.iter().filter_map(|s| s["robot"].as_str()).collect();
    robots.sort_unstable();
    assert_eq!(robots, ["front", "master", "rear"], "{r}");
    for s in &status {
        assert_eq!(s["encoding"], "application/json;mprd.Status", "{s}");
        assert_eq!(s["invalid"], Value::Null, "{s}");
        assert_eq!(s["key"], format!("mprd/trio/status/{}", s["robot"].as_str().unwrap_or("")), "{s}");
    }
    let samples = r["samples"].as_object().cloned().unwrap_or_default();
    for (key, s) in &samples {
        let enc = s["encoding"].as_str().unwrap_or("");
        assert!(enc != "zenoh/bytes" && !enc.is_empty(), "{key} has the default encoding");
        if key.contains("/json/") {
            assert!(enc.starts_with("application/json;mprd."), "{key}: {enc}");
            assert_eq!(s["invalid"], Value::Null, "{key}: {s}");
        } else {
            let version = format!(".v{}", mprd_node::wire::SCHEMA_VERSION);
            assert!(enc.starts_with("application/octet-stream;mprd.") && enc.ends_with(&version), "{key}: {enc}");
        }
    }
    for (key, ty) in [
        ("xi", "XiWindow"),
        ("odom", "FormationOdometry"),
        ("state/master", "RobotState"),
        ("state/front", "RobotState"),
        ("state/rear", "RobotState"),
        ("clock/front", "ClockReport"),
        ("clock/rear", "ClockReport"),
        ("time/ping/rear", "ClockPing"),
        ("time/pong/rear", "ClockPong"),
    ] {
        for k in [format!("mprd/trio/{key}"), format!("mprd/trio/json/{key}")] {
            let s = samples.get(&k).unwrap_or_else(|| panic!("no sample on {k}: {r}"));
            assert!(s["count"].as_u64().unwrap_or(0) > 0, "{k}");
            if k.contains("/json/") {
                assert_eq!(json_type(s["encoding"].as_str().unwrap_or("")), ty, "{k}");
            }
        }
    }
    // 2 s of a 20 ms cycle: ~100 windows of ξ_m; a state per robot and cycle.
    assert!(samples["mprd/trio/json/xi"]["count"].as_u64().unwrap_or(0) >= 50, "{r}");

    // `mprd-host topic list` and `topic info`, like `ros2 topic`: the same keys, their types, rates.
    // Three seconds: two samples, and so a rate, of the clock reports that come once a second.
    let (ok, text) = host(&["topic", "list", "--fleet", "trio", "--connect", &f.endpoint, "--seconds", "3"]);
    assert!(ok, "{text}");
    for key in ["mprd/trio/xi", "mprd/trio/odom", "mprd/trio/state/front", "mprd/trio/clock/rear"] {
        let line = text.lines().find(|l| l.starts_with(&format!("{key}  "))).unwrap_or_else(|| panic!("{key}: {text}"));
        assert!(line.contains("[application/octet-stream;mprd.") && line.contains(" Hz"), "{line}");
    }
    let (ok, text) = host(&["topic", "info", "mprd/trio/state/front", "--fleet", "trio", "--connect", &f.endpoint]);
    assert!(ok && text.contains("encoding   application/octet-stream;mprd.RobotState.v"), "{text}");
    let rate: f64 = text
        .lines()
        .find_map(|l| l.trim().strip_prefix("rate")?.trim().strip_suffix(" Hz")?.parse().ok())
        .unwrap_or_else(|| panic!("{text}"));
    // One state per 20 ms cycle.
    assert!((40.0..60.0).contains(&rate), "{text}");
    let (ok, text) =
        host(&["topic", "echo", "mprd/trio/odom", "--count", "1", "--fleet", "trio", "--connect", &f.endpoint]);
    assert!(ok && text.contains("\"key\":\"mprd/trio/odom\""), "{text}");

    // `mprd-host status --direct` is what a default get returns: every node.
    let (ok, text) = host(&["status", "--direct", "--fleet", "trio", "--connect", &f.endpoint]);
    assert!(ok, "{text}");
    let direct: Vec<Value> = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{e}: {text}"));
    assert_eq!(direct.len(), 3, "{text}");

    // A ROS 2 client (rosbags' CDR and type hashes, rmw_zenoh's keys) drives the formation
    // forward at 0.2 m/s for 2 s through the bridge and reads its odometry.
    let r = python(&["ros2", &f.endpoint, "2.0", "0.2", "0.0"]);
    let tokens: Vec<&str> =
        r["tokens"].as_array().map(|t| t.iter().filter_map(Value::as_str).collect()).unwrap_or_default();
    let has = |kind: &str, topic: &str, ty: &str| {
        tokens.iter().any(|t| t.contains(&format!("/{kind}/%/%/mprd_bridge/{topic}/{ty}/RIHS01_")))
    };
    assert!(tokens.iter().any(|t| t.ends_with("/NN/%/%/mprd_bridge")), "{r}");
    assert!(has("MS", "%cmd_vel", "geometry_msgs::msg::dds_::Twist_"), "{r}");
    assert!(has("MP", "%odom", "nav_msgs::msg::dds_::Odometry_"), "{r}");
    assert!(has("MP", "%tf", "tf2_msgs::msg::dds_::TFMessage_"), "{r}");
    assert!(has("MP", "%tf_static", "tf2_msgs::msg::dds_::TFMessage_"), "{r}");
    assert!(has("MP", "%diagnostics", "diagnostic_msgs::msg::dds_::DiagnosticArray_"), "{r}");
    for robot in ["master", "front", "rear"] {
        assert!(has("MP", &format!("%{robot}%joint_states"), "sensor_msgs::msg::dds_::JointState_"), "{robot}: {r}");
        assert!(has("MP", &format!("%{robot}%odom"), "nav_msgs::msg::dds_::Odometry_"), "{robot}: {r}");
        assert!(has("MP", &format!("%{robot}%robot_description"), "std_msgs::msg::dds_::String_"), "{robot}: {r}");
    }
    // Every publisher's token names the hash rosbags computes for its type.
    let hashes = r["hashes"].as_object().cloned().unwrap_or_default();
    let mut checked = 0;
    for t in tokens.iter().filter(|t| t.contains("/MP/")) {
        let parts: Vec<&str> = t.split('/').collect();
        let Some(i) = parts.iter().position(|p| p.contains("::msg::dds_::")) else { panic!("{t}") };
        let want = hashes.get(parts[i]).and_then(Value::as_str).unwrap_or_else(|| panic!("no rosbags hash for {t}"));
        assert_eq!(parts.get(i + 1).copied(), Some(want), "{t}");
        checked += 1;
    }
    assert!(checked >= 8, "{checked} publishers: {tokens:?}");
    // The token names the hash rosbags computes for the type.
    let cmd_key = r["cmd_vel_key"].as_str().unwrap_or("");
    let hash = cmd_key.rsplit('/').next().unwrap_or("");
    assert!(tokens.iter().any(|t| t.contains("%cmd_vel") && t.contains(hash)), "{cmd_key} vs {r}");
    assert_eq!(r["errors"].as_array().map(Vec::len), Some(0), "{r}");
    assert!(r["odom_count"].as_u64().unwrap_or(0) > 50, "{r}");
    let last = &r["last_odom"];
    assert_eq!((last["frame"].as_str(), last["child"].as_str()), (Some("odom"), Some("base_link")), "{r}");
    assert_eq!(last["attachment_bytes"], 33, "rmw_zenoh's attachment: {r}");
    let x = last["x"].as_f64().unwrap_or(0.0);
    // 2 s at 0.2 m/s after a 0.4 s ramp (0.5 m/s²), then braking: about 0.4 m.
    assert!(x > 0.25 && x < 0.6, "the formation moved {x} m: {r}");
    assert!(last["y"].as_f64().unwrap_or(1.0).abs() < 0.01, "{r}");

    // The operator's commands are ROS 2 services of the bridge (std_srvs/srv/Trigger): a call
    // the fleet refuses (init while driving) says why.
    for name in ["settings", "init", "reference", "align", "start", "stop"] {
        assert!(
            tokens
                .iter()
                .any(|t| t.contains(&format!("/SS/%/%/mprd_bridge/%{name}/std_srvs::srv::dds_::Trigger_/RIHS01_"))),
            "{name}: {tokens:?}"
        );
    }
    let call = |name: &str| {
        let r = python(&["service", &f.endpoint, name]);
        let replies = r["replies"].as_array().cloned().unwrap_or_default();
        assert_eq!(replies.len(), 1, "{name}: {r}");
        let reply = replies[0].clone();
        assert_eq!((reply["sequence"].as_i64(), &reply["gid_echoed"]), (Some(7), &Value::Bool(true)), "{name}: {r}");
        reply
    };
    let init = call("init");
    assert_eq!(init["success"], false, "{init}");
    assert!(init["message"].as_str().is_some_and(|m| m.contains("master") && m.contains("FAILED")), "{init}");
    // This bridge was started without --settings: its settings service says so.
    let settings = call("settings");
    assert!(
        settings["success"] == false && settings["message"].as_str().is_some_and(|m| m.contains("--settings")),
        "{settings}"
    );

    // The bridge ends the drive when it goes (SIGTERM); the recorder finishes its file.
    assert!(bridge.terminate(Duration::from_secs(5)).is_some_and(|s| s.success()), "the bridge did not end cleanly");
    wait_for(f, "stopped", Duration::from_secs(20));
    if let Ok(mut s) = STALL_BEFORE_NEW_SETTINGS.lock() {
        *s = stall_in_statuses(&statuses(f), &[]);
    }
    // A bridge given a settings file saves it on the fleet through its settings service.
    let short = example("drive-short.toml").display().to_string();
    let mut second =
        Node::start("mprd-host", &["ros2", "--fleet", "trio", "--connect", &f.endpoint, "--settings", &short]);
    second.wait_log("mprd-host ros2: node", Duration::from_secs(20));
    let settings = call("settings");
    assert_eq!(settings["success"], true, "{settings}");
    wait_for(f, "configured", Duration::from_secs(10));
    assert_eq!(call("stop")["success"], true);
    drop(second);

    assert!(
        recorder.terminate(Duration::from_secs(5)).is_some_and(|s| s.success()),
        "the recorder did not end cleanly"
    );
    let r = python(&["mcap", &live_s, "-"]);
    let counts = &r["counts"];
    let n = |topic: &str| counts[topic].as_u64().unwrap_or(0);
    // Several seconds at 50 Hz: every channel has hundreds of messages, the commands one per
    // cycle (each recorded once however many windows carried it).
    // /tf: the formation every cycle, and every robot's own odometry and wheels with its state.
    assert!(n("/trio/cmd") > 200 && n("/trio/odom") > 200 && n("/tf") >= n("/trio/odom") * 3, "{r}");
    assert_eq!(r["nan_positions"], 0, "{r}");
    let statics = r["tf_static"].to_string();
    // Every node's state: OK throughout this drive, none stale.
    assert_eq!(r["diagnostics"]["levels"].to_string(), "[0]", "{r}");
    assert!(n("/diagnostics") >= 3, "{r}");
    assert!(n("/trio/cmd").abs_diff(n("/trio/odom")) < 40, "{r}");
    for robot in ["master", "front", "rear"] {
        assert!(n(&format!("/trio/{robot}/joint_states")) > 200, "{robot}: {r}");
        assert!(n(&format!("/trio/{robot}/joint_commands")) > 200, "{robot}: {r}");
        assert!(n(&format!("/trio/{robot}/odom")) > 200, "{robot}: {r}");
        assert_eq!(r["urdf"][robot]["valid"], true, "{robot}: {r}");
        assert!(statics.contains(&format!("\"base_link->{robot}/base_link\"")), "{statics}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_operator_tool_says_when_nobody_answers_and_what_is_wrong_with_an_endpoint() {
    let (ok, text) = host(&["status", "--fleet", "trio", "--connect", "tcp/127.0.0.1:9"]);
    assert!(!ok && text.contains("cannot reach tcp/127.0.0.1:9") && text.contains("no Zenoh node answered"), "{text}");
    let (ok, text) = host(&["status", "--fleet", "trio", "--connect", "udp/127.0.0.1:9"]);
    assert!(!ok && text.contains("not 'udp'"), "{text}");
    let dir = std::env::temp_dir().join(format!("mprd-bad-zenoh-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let bad = dir.join("zenoh.json5");
    std::fs::write(&bad, "{ mode: \"peer\", bogus: 1 }").expect("write");
    let (ok, text) = host(&["status", "--fleet", "trio", "--zenoh-config", &bad.display().to_string()]);
    assert!(!ok && text.contains("line 1, column") && text.contains("unknown field `bogus`"), "{text}");
    assert!(!text.contains(".rs:"), "no source locations for people: {text}");
    let _ = std::fs::remove_dir_all(&dir);
}
