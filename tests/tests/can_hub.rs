//! `mprd-can-hub` across processes: python-can's own socketcand client (a client mprd did not
//! write) and mprd's socketcand bus exchange frames through the hub, in order, with the hub's
//! injected faults; bad command lines and drive addresses are refused with what is wrong.

use mprd_drive::socketcand::{SocketcandAddress, SocketcandBus};
use mprd_drive::{CanBus, CanFrame};
use mprd_tests::{python_with_zenoh, run, workspace_root, Node};
use std::time::Duration;

/// Starts a hub on a free port with `args`; returns it and its port.
fn hub(args: &[&str]) -> (Node, u16) {
    mprd_tests::can_hub(args)
}

fn frame(id: u16, data: &[u8]) -> CanFrame {
    CanFrame::new(id, data).expect("frame")
}

/// The frames `socketcand_peer.py` sends: identifier 0x100 + i, i % 9 bytes counting from i.
fn peer_frame(i: u16) -> CanFrame {
    let data: Vec<u8> = (0..(i % 9)).map(|j| (i + j) as u8).collect();
    frame(0x100 + i, &data)
}

#[test]
fn python_can_and_mprd_exchange_frames_through_the_hub_with_its_faults() {
    // The hub drops the first frame with identifier 0x102, once.
    let (_hub, port) = hub(&["--fault", "0x102:drop:1:1"]);
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().expect("runtime");
    runtime.block_on(async {
        let address = SocketcandAddress { host: "127.0.0.1".into(), port, channel: "can0".into() };
        let mut bus = SocketcandBus::connect(&address).expect("mprd connects");
        let script = workspace_root().join("tests").join("py").join("socketcand_peer.py");
        let python = python_with_zenoh();
        let port_s = port.to_string();
        // The peer sends 12 frames, then waits for 5 of ours.
        let peer = std::thread::spawn(move || {
            std::process::Command::new(python).arg(script).args(["127.0.0.1", &port_s, "can0", "12", "5"]).output()
        });
        let mut got = Vec::new();
        while got.len() < 11 {
            let tf = tokio::time::timeout(Duration::from_secs(20), bus.recv())
                .await
                .expect("the peer's frames within 20 s")
                .expect("a frame");
            got.push(tf.frame);
        }
        let expected: Vec<CanFrame> = (0..12).filter(|i| *i != 2).map(peer_frame).collect();
        assert_eq!(got, expected, "in the order sent, 0x102 dropped once");
        let ours = [
            frame(0x080, &[]),
            frame(0x181, &[1, 2, 3, 4, 5, 6, 7, 8]),
            frame(0x102, &[0xAB]),
            frame(0x7FF, &[0]),
            frame(0x000, &[1, 0]),
        ];
        for f in ours {
            bus.send(f).await.expect("sent");
        }
        let out = peer.join().expect("joined").expect("python runs");
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{text}{}", String::from_utf8_lossy(&out.stderr));
        let theirs: serde_json::Value =
            serde_json::from_str(text.trim()).unwrap_or_else(|e| panic!("not JSON ({e}): {text}"));
        let stamps: Vec<f64> =
            theirs.as_array().map(|a| a.iter().filter_map(|m| m[2].as_f64()).collect()).unwrap_or_default();
        let theirs: Vec<(u64, String)> = theirs
            .as_array()
            .map(|a| {
                a.iter().map(|m| (m[0].as_u64().unwrap_or(u64::MAX), m[1].as_str().unwrap_or("").to_string())).collect()
            })
            .unwrap_or_default();
        // The hub's time stamps are bus times at 1 Mbit/s: each frame ends at least its own
        // length in bits (µs) after the one before it (to the µs the protocol carries).
        assert_eq!(stamps.len(), ours.len());
        for (i, pair) in stamps.windows(2).enumerate() {
            let gap_us = (pair[1] - pair[0]) * 1e6;
            assert!(
                gap_us + 1.5 >= ours[i + 1].wire_bits() as f64,
                "frame {}: {gap_us:.1} µs after the one before",
                i + 1
            );
        }
        let hex = |f: &CanFrame| f.data().iter().map(|b| format!("{b:02x}")).collect::<String>();
        // The hub's one drop of 0x102 is used up: ours arrives.
        let want: Vec<(u64, String)> = ours.iter().map(|f| (f.id() as u64, hex(f))).collect();
        assert_eq!(theirs, want);
    });
}

#[test]
fn bad_hub_command_lines_say_what_is_wrong() {
    for (args, says) in [
        (vec!["--fault", "0x900:drop"], "identifier '0x900'"),
        (vec!["--fault", "0x100:melt"], "action 'melt'"),
        (vec!["--listen", "not-an-address"], "--listen not-an-address"),
        (vec!["--bitrate", "5"], "--bitrate"),
    ] {
        let o = run("mprd-can-hub", &args);
        let text = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && text.contains(says), "{args:?}: {text}");
    }
}

#[test]
fn a_socketcand_drive_is_checked_with_the_other_arguments() {
    let free = std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).map(|a| a.port()).expect("port");
    let model = workspace_root().join("deploy").join("examples").join("robot2.toml");
    let model = model.display().to_string();
    let drive = format!("socketcand:127.0.0.1:{free}:can0");
    // A malformed address is refused by --check, before anything starts.
    let o = run("mprd-slave", &["--model", &model, "--fleet", "f", "--drive", "socketcand:127.0.0.1:can0", "--check"]);
    let text = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && text.contains("HOST:PORT:CHANNEL"), "{text}");
    let o = run("mprd-slave", &["--model", &model, "--fleet", "f", "--drive", &drive, "--check"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn python_canopen_reads_the_simulated_drive_as_mprd_configured_it() {
    let (_hub, port) = hub(&[]);
    let bus = format!("socketcand:127.0.0.1:{port}:can0");
    let model_file = mprd_tests::example("robot2.toml");
    let model_arg = model_file.display().to_string();
    let mut drives = Node::start("mprd-drive-sim", &["--bus", &bus, "--model", &model_arg]);
    drives.wait_log("axes of robot", Duration::from_secs(20));
    // mprd's driver configures the drives (NMT start, TPDO1 remap, heartbeat consumer, PT table,
    // clock lock), then leaves the bus.
    let model = mprd_node::files::load_model(&model_file).expect("robot2");
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().expect("runtime");
    runtime.block_on(async {
        let address = SocketcandAddress { host: "127.0.0.1".into(), port, channel: "can0".into() };
        let can = SocketcandBus::connect(&address).expect("mprd connects");
        let mut cfg = mprd_node::robot::driver_config(Duration::from_millis(20), 1, None);
        cfg.lock_threshold_us = mprd_node::robot::SOCKETCAND_LOCK_THRESHOLD_US;
        let mut driver = mprd_drive::driver::WheelCellDriver::new(can, &model, cfg).expect("driver");
        driver.init().await.expect("init");
    });
    let script = workspace_root().join("tests").join("py").join("canopen_client.py");
    let out = std::process::Command::new(python_with_zenoh())
        .arg(script)
        .args(["127.0.0.1", &port.to_string(), "can0", "3"])
        .output()
        .expect("python runs");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}{}", String::from_utf8_lossy(&out.stderr));
    let r: serde_json::Value = serde_json::from_str(text.trim()).unwrap_or_else(|e| panic!("not JSON ({e}): {text}"));
    eprintln!("python-canopen read: {r}");
    assert!(r.get("error").is_none(), "{r}");
    let value = |v: &serde_json::Value| v["value"].as_u64().unwrap_or_else(|| panic!("{v} in {r}"));
    let size = |v: &serde_json::Value| v["size"].as_u64().unwrap_or_else(|| panic!("{v} in {r}"));
    assert_eq!(value(&r["device_type"]), 0x0002_0192);
    let identity: Vec<(u64, u64)> =
        r["identity"].as_array().map(|a| a.iter().map(|v| (size(v), value(v))).collect()).unwrap_or_default();
    assert_eq!(
        identity,
        [
            (1, 4),
            (4, mprd_drive::sim::ELMO_VENDOR_ID as u64),
            (4, mprd_drive::sim::SIM_PRODUCT_CODE as u64),
            (4, mprd_drive::sim::SIM_REVISION as u64),
            (4, 3)
        ]
    );
    // The mapping mprd wrote: position actual value, PT head and tail, on every SYNC.
    let mapping: Vec<(u64, u64)> =
        r["mapping"].as_array().map(|a| a.iter().map(|v| (size(v), value(v))).collect()).unwrap_or_default();
    assert_eq!(mapping, [(1, 3), (4, 0x6064_0020), (4, 0x2F11_0010), (4, 0x2F12_0010)]);
    assert_eq!((size(&r["transmission"]), value(&r["transmission"])), (1, 1));
    // This node's heartbeat (node 127) with three 20 ms cycles.
    assert_eq!(value(&r["consumer"]), 0x007F_003C);
    assert_eq!(r["missing"], mprd_drive::canopen::ABORT_NO_OBJECT as u64);
    assert_eq!(r["read_only"], mprd_drive::canopen::ABORT_READ_ONLY as u64);
    assert_eq!(r["heartbeat_state"], "OPERATIONAL");
    assert_eq!(r["booted"], true);
    assert_eq!((size(&r["heartbeat_after_reset"]), value(&r["heartbeat_after_reset"])), (2, 0));
    assert_eq!(value(&r["consumer_after_reset"]), 0);
}
