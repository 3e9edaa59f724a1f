//! The live view (`mprd-host view`) against software mprd did not write: Foxglove's own
//! WebSocket protocol client (`@foxglove/ws-protocol` on npm) subscribes to every channel as it
//! is advertised and decodes every message with Foxglove's ROS 2 CDR reader and the schemas as
//! served. What it received is compared with the master's recording of the same drive; a second
//! client frozen (SIGSTOP) through the whole drive costs the fleet nothing.

use mprd_tests::{example, foxglove_client, rerun_once_on_stall, stall_in_statuses, Node, Trio, TrioOptions};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;

/// A run: the fleet, its final statuses, what the reading client received, the view's log.
struct Run {
    fleet: Trio,
    statuses: Vec<Value>,
    received: Value,
    view_log: String,
}

fn client(url: &str) -> Node {
    let script = foxglove_client().display().to_string();
    Node::start_program(Path::new("node"), "view-client", &[&script, url])
}

fn drive(salt: u16) -> Run {
    let fleet = Trio::start(&TrioOptions { salt, ..TrioOptions::default() });
    let args = ["view", "--fleet", "trio", "--connect", fleet.endpoint.as_str(), "--port", "0"];
    let mut view = Node::start("mprd-host", &args);
    view.wait_log("ws://", Duration::from_secs(30));
    let log = view.log_text();
    let Some(url) = log.lines().find(|l| l.starts_with("ws://")).map(str::to_string) else { panic!("{log}") };
    let mut reading = client(&url);
    let mut frozen = client(&url);
    // The plan, latched, is the first message either client gets once the settings are saved.
    let settings = example("drive-path.toml");
    fleet.sequence(&settings, &["settings"]);
    reading.wait_log("ready", Duration::from_secs(30));
    frozen.wait_log("ready", Duration::from_secs(30));
    frozen.freeze();
    fleet.sequence(&settings, &["init", "reference", "align", "start"]);
    let statuses = fleet.until_stopped(Duration::from_secs(1));
    // The last samples reach the reading client; it then prints what it received.
    std::thread::sleep(Duration::from_secs(1));
    assert!(reading.terminate(Duration::from_secs(10)).is_some(), "the client did not end");
    let received = reading.last_json().unwrap_or_else(|| panic!("the client printed no JSON:\n{}", reading.log_text()));
    // The frozen client vanishes: the view forgets it and serves on.
    frozen.kill();
    view.wait_log("left:", Duration::from_secs(10));
    assert!(view.running(), "the view ended when a client vanished:\n{}", view.log_text());
    assert!(view.terminate(Duration::from_secs(10)).is_some(), "the view did not end on SIGTERM");
    Run { fleet, statuses, received, view_log: view.log_text() }
}

fn judge(run: &Run) {
    let data = run.fleet.drive_data("view");
    let topics = &run.received["topics"];
    assert!(run.received["serverInfo"]["name"].as_str().is_some_and(|n| n.starts_with("mprd-host view")));
    let robots: Vec<String> = data["robots"]
        .as_array()
        .map(|a| a.iter().filter_map(|r| r.as_str().map(String::from)).collect())
        .unwrap_or_default();
    assert_eq!(robots.len(), 3, "{}", data["robots"]);
    let mut expected = vec![
        "/trio/cmd".to_string(),
        "/trio/odom".into(),
        "/trio/plan".into(),
        "/tf".into(),
        "/tf_static".into(),
        "/diagnostics".into(),
        "/trio/scene".into(),
    ];
    for r in &robots {
        for kind in ["joint_states", "joint_commands", "odom", "robot_description"] {
            expected.push(format!("/trio/{r}/{kind}"));
        }
    }
    for topic in &expected {
        let t = &topics[topic.as_str()];
        assert_eq!(t["encoding"], "cdr", "{topic}: {t}");
        assert_eq!(t["schemaEncoding"], "ros2msg", "{topic}");
        assert!(t["schemaError"].is_null(), "{topic}: the schema does not parse: {}", t["schemaError"]);
        assert_eq!(t["decodeErrors"], 0, "{topic}: {}", t["lastError"]);
        assert_eq!(t["trailing"], 0, "{topic}: messages longer than their schema");
        assert!(t["count"].as_u64().unwrap_or(0) > 0, "{topic}: nothing received");
    }
    let cycles = data["cycles"].as_array().cloned().unwrap_or_default();
    let cycle_us = data["cycle_us"].as_u64().unwrap_or(0);
    assert!(cycles.len() > 100, "{} cycles", cycles.len());
    // ξ_m: every cycle's command once, with the recorded value, stamped with its cycle's time.
    let cmd: BTreeMap<u64, [f64; 3]> = topics["/trio/cmd"]["values"]
        .as_array()
        .map(|a| {
            a.iter()
                .map(|v| (v[0].as_u64().unwrap_or(0), [0, 1, 2].map(|i| v[i + 1].as_f64().unwrap_or(f64::NAN))))
                .collect()
        })
        .unwrap_or_default();
    // Each once: as many as cycles, and the last window's commands beyond the drive's end
    // (lookahead 5), commanded but never executed.
    assert_eq!(topics["/trio/cmd"]["count"].as_u64(), Some(cmd.len() as u64), "a cycle's cmd twice");
    let last = cycles.iter().filter_map(|c| c["t_us"].as_u64()).max().unwrap_or(0);
    let beyond = cmd.keys().filter(|t| **t > last).count();
    assert_eq!(cmd.len() - beyond, cycles.len(), "one cmd per cycle");
    assert!(beyond <= 5, "{beyond} commands after the last cycle");
    for c in &cycles {
        let t = c["t_us"].as_u64().unwrap_or(0);
        let Some(xi) = cmd.get(&t) else { panic!("no cmd stamped {t} (cycle {})", c["k"]) };
        for i in 0..3 {
            let want = c["xi_m"][i].as_f64().unwrap_or(f64::NAN);
            assert!((xi[i] - want).abs() < 1e-12, "cycle {}: cmd {xi:?}, recorded {}", c["k"], c["xi_m"]);
        }
    }
    // At the cycle's rate: consecutive stamps one T_d apart.
    let stamps: Vec<u64> = cmd.keys().copied().collect();
    assert!(stamps.windows(2).all(|w| w[1] - w[0] == cycle_us), "cmd stamps not {cycle_us} µs apart");
    // Every robot's wheels: the actual steering angles as recorded, in (nearly) every cycle.
    let by_time: BTreeMap<u64, &Value> = cycles.iter().map(|c| (c["t_us"].as_u64().unwrap_or(0), c)).collect();
    for r in &robots {
        let states = &topics[format!("/trio/{r}/joint_states").as_str()];
        let values = states["values"].as_array().cloned().unwrap_or_default();
        assert!(
            values.len() * 10 >= cycles.len() * 9,
            "{r}: {} joint states for {} cycles",
            values.len(),
            cycles.len()
        );
        let mut compared = 0;
        for v in &values {
            let Some(c) = by_time.get(&v[0].as_u64().unwrap_or(0)) else { continue };
            let Some(state) = c["robots"].as_array().and_then(|a| a.iter().find(|s| s["robot"] == r.as_str())) else {
                continue;
            };
            for (i, w) in state["wheels"].as_array().cloned().unwrap_or_default().iter().enumerate() {
                let got = v[1][2 * i].as_f64().unwrap_or(f64::NAN);
                let want = w["beta_actual"].as_f64().unwrap_or(f64::NAN);
                assert!((got - want).abs() < 1e-12, "{r} wheel {}: β {got}, recorded {want}", w["id"]);
            }
            compared += 1;
        }
        assert!(
            compared * 10 >= values.len() * 9,
            "{r}: {compared} of {} joint states match a recorded cycle",
            values.len()
        );
    }
    let odom = topics["/trio/odom"]["values"].as_array().cloned().unwrap_or_default();
    assert!(odom.len() * 10 >= cycles.len() * 9, "{} odometry messages", odom.len());
    assert!(odom.iter().all(|o| o[1] == "odom" && o[2] == "base_link"), "odometry frames: {:?}", odom.first());
    let (moving, fixed) = (topics["/tf"]["frames"].to_string(), topics["/tf_static"]["frames"].to_string());
    assert!(moving.contains("\"odom->base_link\""), "{moving}");
    let diagnosed = topics["/diagnostics"]["values"].to_string();
    for r in &robots {
        assert!(fixed.contains(&format!("\"base_link->{r}/base_link\"")), "{fixed}");
        assert!(moving.contains(&format!("\"{r}/odom->{r}/base_footprint\"")), "{moving}");
        assert!(moving.contains(&format!("\"{r}/base_link->{r}/wheel")), "{moving}");
        // Every joint has a position; its body arrives as URDF.
        assert_eq!(topics[format!("/trio/{r}/joint_states").as_str()]["nanPositions"], 0, "{r}");
        let urdf = topics[format!("/trio/{r}/robot_description").as_str()]["values"][0][1].to_string();
        assert!(urdf.contains("<robot name="), "{urdf}");
        // Every node's state, from its status and its states.
        assert!(diagnosed.contains(&format!("\"mprd/trio/{r}\"")), "{diagnosed}");
    }
    assert!(topics["/trio/plan"]["values"][0][1].as_u64().unwrap_or(0) > 100, "{}", topics["/trio/plan"]);
    // The scene: every robot's footprint (six edges per cell, in its own frame) and the plan.
    let scene = topics["/trio/scene"]["values"].as_array().and_then(|v| v.last().cloned()).unwrap_or_default();
    for r in &robots {
        let frame = format!("{r}/base_link");
        let f =
            scene.as_array().and_then(|m| m.iter().find(|x| x[0] == "footprint" && x[3] == frame.as_str()).cloned());
        assert!(
            f.is_some_and(|f| f[4].as_u64().unwrap_or(0) >= 12 && f[4].as_u64().unwrap_or(0) % 12 == 0),
            "{r}: {scene}"
        );
    }
    assert!(scene.to_string().contains("\"plan\""), "{scene}");
    // A formation at fixed θ never turns: no instantaneous centre (scenarios.rs checks one
    // that turns).
    assert_eq!(topics["/trio/icr"]["count"].as_u64().unwrap_or(0), 0, "{}", topics["/trio/icr"]);
    // The frozen client cost the fleet nothing.
    for s in &run.statuses {
        assert_eq!(s["missing"], 0, "{s}");
        assert_eq!(s["late"], 0, "{s}");
    }
    eprintln!("{}", run.view_log);
}

#[test]
fn foxglove_sees_the_drive_live_and_a_frozen_viewer_costs_the_fleet_nothing() {
    rerun_once_on_stall(
        "live view",
        |attempt| drive(61 + 100 * (attempt as u16 - 1)),
        |r| stall_in_statuses(&r.statuses, &[]),
        judge,
    );
}
