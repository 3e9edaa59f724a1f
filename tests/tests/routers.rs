//! The fleet through Zenoh routers, in the topologies a deployment uses: every node connected
//! to one router (none listening), the master listening and on a router beside, and the master
//! and the slaves on two linked routers, the operator's tools on either. The routers are the
//! stock client's (eclipse-zenoh in router mode, `tests/py/router.py`), which route as zenohd
//! does. Each topology drives the short path with every robot in step.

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

/// A router listening on `tcp/127.0.0.1:port(salt)` and linked to `connect`; its endpoint.
fn router(salt: u16, connect: &[&str]) -> (Node, String) {
    let endpoint = format!("tcp/127.0.0.1:{}", port(salt));
    let script = mprd_tests::workspace_root().join("tests").join("py").join("router.py").display().to_string();
    let mut args = vec![script.as_str(), endpoint.as_str()];
    args.extend(connect);
    let mut node = Node::start_program(&mprd_tests::python_with_zenoh(), "router", &args);
    node.wait_listening(port(salt), Duration::from_secs(20));
    (node, endpoint)
}

/// Starts the trio as `options` say, drives the short path from `f.endpoint`, and judges it:
/// every robot drove every cycle in step, and the master recorded all three in nearly every cycle.
fn drive_through(what: &str, options: impl Fn(u16) -> (Vec<Node>, TrioOptions), salt: u16) {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    rerun_once_on_stall(
        what,
        |attempt| {
            let (routers, o) = options(salt + 100 * (attempt as u16 - 1));
            let f = Trio::start(&o);
            f.sequence(&example("drive-short.toml"), &["settings", "init", "reference", "align", "start"]);
            let statuses = f.until_stopped(Duration::from_millis(3500));
            (routers, f, statuses)
        },
        |(_, _, statuses)| stall_in_statuses(statuses, &[]),
        |(_, f, statuses)| {
            assert_eq!(statuses.len(), 3, "{what}: {statuses:?}");
            for s in statuses {
                assert_eq!(s["late"], 0, "{what}: late commands at {}: {s}", s["robot"]);
                assert_eq!(s["missing"], 0, "{what}: missing commands at {}: {s}", s["robot"]);
                assert!(s["cycles"].as_u64().unwrap_or(0) >= 280, "{what}: {s}");
            }
            let data = f.drive_data(&format!("routers-{salt}"));
            let cycles = data["cycles"].as_array().cloned().unwrap_or_default();
            let with_all = cycles.iter().filter(|c| c["robots"].as_array().map_or(0, Vec::len) == 3).count();
            assert!(
                !cycles.is_empty() && with_all * 100 >= cycles.len() * 99,
                "{what}: {with_all} of {} cycles have all three robots",
                cycles.len()
            );
            // Every node's own status queryable answers through the routers too.
            let (ok, text) = host(&["status", "--direct", "--fleet", "trio", "--connect", &f.endpoint]);
            let direct: Vec<Value> = serde_json::from_str(&text).unwrap_or_default();
            assert!(ok && direct.len() == 3, "{what}: {text}");
        },
    );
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
    );
}
