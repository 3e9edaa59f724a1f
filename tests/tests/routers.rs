//! The fleet through Zenoh routers, in the topologies a deployment uses: every node connected
//! to one router (none listening), the master listening and on a router beside, and the master
//! and the slaves on two linked routers, the operator's tools on either. The routers are
//! Eclipse's `zenohd` of the workspace's Zenoh version with its REST plugin, started with the
//! README's `deploy/zenoh/router-rest.json5` (built by `deploy/zenoh/build-zenohd.sh`). Each
//! topology drives the short path with every robot in step, and every node's status reads
//! through the REST plugin (urllib); on one router, the live view (Foxglove's client) and the
//! ROS 2 bridge (the stock client) work through it too.

use mprd_tests::{example, host, port, rerun_once_on_stall, stall_in_statuses, Node, Trio, TrioOptions};
use serde_json::Value;
use std::sync::Mutex;
use std::time::Duration;

/// The fleets of these tests share two cores: run them one at a time.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// The clock uncertainty (µs) at which a fleet behind routers counts as up: each hop through a
/// router lengthens the clock exchanges' shortest round trip, half of which bounds the offset's
/// error; below the settings' `max_uncertainty_us` (2000), which a time-triggered start needs.
const ROUTED_UNCERTAINTY_US: f64 = 1800.0;

/// A zenohd router listening on `tcp/127.0.0.1:port(salt)`, its REST plugin on HTTP port
/// `port(salt + 50)`, and linked to `connect`; its endpoint.
fn router(salt: u16, connect: &[&str]) -> (Node, String) {
    let (zenohd, plugins) = mprd_tests::zenohd();
    let endpoint = format!("tcp/127.0.0.1:{}", port(salt));
    let config = mprd_tests::workspace_root().join("deploy").join("zenoh").join("router-rest.json5");
    let (config, plugins) = (config.display().to_string(), plugins.display().to_string());
    let http = format!("127.0.0.1:{}", port(salt + 50));
    let mut args = vec!["-c", config.as_str(), "--plugin-search-dir", plugins.as_str(), "-l", endpoint.as_str()];
    args.extend(["--rest-http-port", http.as_str()]);
    for c in connect {
        args.extend(["-e", c]);
    }
    // On the fleet's real-time path, the router runs at real-time priority too, as the nodes'
    // cycle threads do (SCHED_FIFO 45, where this machine permits it): a router starved by a
    // busy machine holds every robot's commands and states.
    let realtime = std::process::Command::new("chrt").args(["-f", "45", "true"]).status().is_ok_and(|s| s.success());
    let zenohd_s = zenohd.display().to_string();
    let mut node = if realtime {
        let mut chrt = vec!["-f", "45", zenohd_s.as_str()];
        chrt.extend(&args);
        Node::start_program(std::path::Path::new("chrt"), "zenohd", &chrt)
    } else {
        Node::start_program(&zenohd, "zenohd", &args)
    };
    node.wait_listening(port(salt), Duration::from_secs(20));
    node.wait_listening(port(salt + 50), Duration::from_secs(20));
    (node, endpoint)
}

/// What the stock Python client's helper prints for `args` (ecosystem.py), as JSON.
fn python(args: &[&str]) -> Value {
    let script = mprd_tests::workspace_root().join("tests").join("py").join("ecosystem.py");
    let o = std::process::Command::new(mprd_tests::python_with_zenoh()).arg(&script).args(args).output();
    let o = o.unwrap_or_else(|e| panic!("python: {e}"));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "ecosystem.py {args:?}: {text}{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("not JSON ({e}): {text}"))
}

/// Every node's status through the REST plugin of the router at HTTP port `http`.
fn rest_statuses(http: u16) -> Vec<Value> {
    let r = python(&["rest", &format!("http://127.0.0.1:{http}/mprd/trio/status/*?plain")]);
    assert_eq!(r["status"], 200, "{r}");
    r["body"].as_array().cloned().unwrap_or_default()
}

/// The live view and the ROS 2 bridge on `endpoint`, a Foxglove client of the view, and the
/// stock Zenoh client counting the bridge's joint states of one robot.
struct Observers {
    _view: Node,
    client: Node,
    _bridge: Node,
    counter: Node,
}

fn observers(endpoint: &str) -> Observers {
    let mut view = Node::start("mprd-host", &["view", "--fleet", "trio", "--connect", endpoint, "--port", "0"]);
    view.wait_log("ws://", Duration::from_secs(30));
    let log = view.log_text();
    let Some(url) = log.lines().find(|l| l.starts_with("ws://")).map(str::to_string) else { panic!("{log}") };
    let script = mprd_tests::foxglove_client().display().to_string();
    let client = Node::start_program(std::path::Path::new("node"), "view-client", &[&script, &url]);
    let mut bridge =
        Node::start("mprd-host", &["ros2", "--fleet", "trio", "--connect", endpoint, "--operator", "bridge"]);
    bridge.wait_log("mprd-host ros2: node", Duration::from_secs(30));
    let script = mprd_tests::workspace_root().join("tests").join("py").join("ecosystem.py").display().to_string();
    let args = [script.as_str(), "count", endpoint, "0/master/joint_states/**", "120"];
    let mut counter = Node::start_program(&mprd_tests::python_with_zenoh(), "count", &args);
    counter.wait_log("ready", Duration::from_secs(30));
    Observers { _view: view, client, _bridge: bridge, counter }
}

/// Starts the trio as `options` say (with the view and the bridge on the tools' router if
/// `observed`), drives the short path from `f.endpoint`, and judges it: every robot drove every
/// cycle in step, the master recorded all three in nearly every cycle, and every status reads
/// through the REST plugin of the first router (HTTP port `port(salt + 50)`).
fn drive_through(what: &str, options: impl Fn(u16) -> (Vec<Node>, TrioOptions), salt: u16, observed: bool) {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    rerun_once_on_stall(
        what,
        |attempt| {
            let salt = salt + 100 * (attempt as u16 - 1);
            let (routers, o) = options(salt);
            let f = Trio::start(&o);
            let mut watching = observed.then(|| observers(&f.endpoint));
            f.sequence(&example("drive-short.toml"), &["settings", "init", "reference", "align", "start"]);
            let statuses = f.until_stopped(Duration::from_millis(1500));
            let rest = rest_statuses(port(salt + 50));
            // What the counter saw of the bridge's joint states through the router.
            let bridged = watching.as_mut().map(|w| {
                assert!(w.counter.terminate(Duration::from_secs(10)).is_some(), "the counter did not end");
                w.counter
                    .last_json()
                    .unwrap_or_else(|| panic!("the counter printed no JSON:\n{}", w.counter.log_text()))
            });
            let viewed = watching.as_mut().map(|w| {
                assert!(w.client.terminate(Duration::from_secs(10)).is_some(), "the view's client did not end");
                w.client
                    .last_json()
                    .unwrap_or_else(|| panic!("the view's client printed no JSON:\n{}", w.client.log_text()))
            });
            Run { _routers: routers, fleet: f, statuses, rest, bridged, viewed, _watching: watching }
        },
        |r| stall_in_statuses(&r.statuses, &[]),
        |r| judge(what, r, salt),
    );
}

/// One drive through routers and what was seen of it.
struct Run {
    _routers: Vec<Node>,
    fleet: Trio,
    statuses: Vec<Value>,
    rest: Vec<Value>,
    bridged: Option<Value>,
    viewed: Option<Value>,
    _watching: Option<Observers>,
}

fn judge(what: &str, r: &Run, salt: u16) {
    let statuses = &r.statuses;
    assert_eq!(statuses.len(), 3, "{what}: {statuses:?}");
    for s in statuses {
        assert_eq!(s["late"], 0, "{what}: late commands at {}: {s}", s["robot"]);
        assert_eq!(s["missing"], 0, "{what}: missing commands at {}: {s}", s["robot"]);
        assert!(s["cycles"].as_u64().unwrap_or(0) >= 280, "{what}: {s}");
    }
    let data = r.fleet.drive_data(&format!("routers-{salt}"));
    let cycles = data["cycles"].as_array().cloned().unwrap_or_default();
    let with_all = cycles.iter().filter(|c| c["robots"].as_array().map_or(0, Vec::len) == 3).count();
    assert!(
        !cycles.is_empty() && with_all * 100 >= cycles.len() * 99,
        "{what}: {with_all} of {} cycles have all three robots",
        cycles.len()
    );
    // Every node's own status queryable answers through the routers, and through the REST
    // plugin of zenohd as JSON.
    let (ok, text) = host(&["status", "--direct", "--fleet", "trio", "--connect", &r.fleet.endpoint]);
    let direct: Vec<Value> = serde_json::from_str(&text).unwrap_or_default();
    assert!(ok && direct.len() == 3, "{what}: {text}");
    let robots: Vec<&str> = r.rest.iter().filter_map(|e| e["value"]["robot"].as_str()).collect();
    for robot in ["master", "front", "rear"] {
        assert!(robots.contains(&robot), "{what}: {robot} not in the REST plugin's statuses: {:?}", r.rest);
    }
    if let Some(b) = &r.bridged {
        let n: u64 = b["counts"].as_object().map_or(0, |c| c.values().filter_map(Value::as_u64).sum());
        let log = r._watching.as_ref().map(|w| w._bridge.log_text()).unwrap_or_default();
        assert!(n > 20, "{what}: the bridge's joint states through the router: {b}\n{log}");
    }
    if let Some(v) = &r.viewed {
        let cmd = v["topics"]["/trio/cmd"]["count"].as_u64().unwrap_or(0);
        assert!(cmd as usize >= cycles.len(), "{what}: the view passed {cmd} commands of {} cycles", cycles.len());
        assert_eq!(v["topics"]["/trio/cmd"]["decodeErrors"], 0, "{what}");
        let described = v["topics"]["/trio/master/robot_description"]["count"].as_u64().unwrap_or(0);
        assert!(described >= 1, "{what}: no robot_description through the router");
    }
}

#[test]
fn every_node_on_one_router_listening_nowhere() {
    drive_through(
        "every node on one router",
        |salt| {
            let (r, at) = router(salt, &[]);
            let o = TrioOptions {
                salt: salt + 1,
                master_net: Some(vec!["--connect".into(), at.clone()]),
                slaves_connect: Some(at.clone()),
                tools_connect: Some(at),
                settled_uncertainty_us: Some(ROUTED_UNCERTAINTY_US),
                ..TrioOptions::default()
            };
            (vec![r], o)
        },
        10,
        true,
    );
}

#[test]
fn the_master_listening_and_on_a_router_the_slaves_and_tools_on_the_router() {
    drive_through(
        "the master listening and on a router",
        |salt| {
            let (r, at) = router(salt, &[]);
            let listen = format!("tcp/127.0.0.1:{}", port(salt + 1));
            let o = TrioOptions {
                salt: salt + 1,
                master_net: Some(vec!["--listen".into(), listen, "--connect".into(), at.clone()]),
                slaves_connect: Some(at.clone()),
                tools_connect: Some(at),
                settled_uncertainty_us: Some(ROUTED_UNCERTAINTY_US),
                ..TrioOptions::default()
            };
            (vec![r], o)
        },
        20,
        false,
    );
}

#[test]
fn master_and_slaves_on_two_linked_routers_tools_on_either() {
    drive_through(
        "master and slaves on two linked routers",
        |salt| {
            let (a, at_a) = router(salt, &[]);
            let (b, at_b) = router(salt + 1, &[&at_a]);
            let o = TrioOptions {
                salt: salt + 2,
                master_net: Some(vec!["--connect".into(), at_a]),
                slaves_connect: Some(at_b.clone()),
                tools_connect: Some(at_b),
                settled_uncertainty_us: Some(ROUTED_UNCERTAINTY_US),
                ..TrioOptions::default()
            };
            (vec![a, b], o)
        },
        30,
        false,
    );
}
