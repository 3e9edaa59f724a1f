//! A secured fleet (mutual TLS over QUIC, access control by role, certificates from
//! `mprd-host pki`) drives with real processes while the stock Zenoh client (`eclipse-zenoh`,
//! Python) attacks it: without a certificate, with one of another CA, with an operator's
//! certificate and with a slave's. Every attack is refused and the drive is unharmed. The same
//! forged messages sent to an unsecured fleet do harm it: the attacks are real.

use mprd_common::messages::{Command, CycleCommand, RobotState, TeleopCommand, XiWindow};
use mprd_node::wire;
use mprd_tests::{example, host, port, python_with_zenoh, rerun_once_on_stall, run, stall_in_statuses, Node};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// The fleets of these tests share two cores: one at a time.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// A PKI for fleet `trio` in a fresh temporary directory: the CA, the three robots and operator
/// alice; and beside it a second CA (same fleet name) with its own operator mallory.
fn make_pki(name: &str) -> (PathBuf, PathBuf) {
    let base = std::env::temp_dir().join(format!("mprd-secure-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&base);
    let (dir, other) = (base.join("pki"), base.join("other"));
    for (d, holders) in [
        (&dir, &[("master", "master"), ("front", "slave"), ("rear", "slave"), ("alice", "host"), ("bob", "host")][..]),
        (&other, &[("mallory", "host")][..]),
    ] {
        let d = d.display().to_string();
        let (ok, text) = host(&["pki", "init", &d, "--fleet", "trio"]);
        assert!(ok, "{text}");
        for (holder, role) in holders {
            let (ok, text) = host(&["pki", "issue", &d, holder, "--role", role]);
            assert!(ok, "{text}");
        }
    }
    (dir, other)
}

/// A running fleet and how an operator reaches it.
struct Fleet {
    endpoint: String,
    /// `--tls DIR/alice` for a secured fleet.
    operator: Vec<String>,
    nodes: Vec<Node>,
}

impl Fleet {
    /// Starts master, front and rear on loopback: secured with the certificates in `pki`, else
    /// on plain TCP.
    fn start(salt: u16, pki: Option<&Path>) -> Fleet {
        let protocol = if pki.is_some() { "quic" } else { "tcp" };
        let endpoint = format!("{protocol}/127.0.0.1:{}", port(salt));
        let tls = |holder: &str| {
            pki.map(|d| vec!["--tls".to_string(), d.join(holder).display().to_string()]).unwrap_or_default()
        };
        let trio = example("trio.toml").display().to_string();
        let robot2 = example("robot2.toml").display().to_string();
        let data = std::env::temp_dir().join(format!("mprd-secure-{salt}-{}", std::process::id()));
        let mut args: Vec<String> = ["--fleet", &trio, "--listen", &endpoint].map(String::from).to_vec();
        args.extend(["--data-dir".to_string(), data.display().to_string()]);
        args.extend(tls("master"));
        let mut master = Node::start("mprd-master", &args.iter().map(String::as_str).collect::<Vec<_>>());
        master.wait_listening(port(salt), Duration::from_secs(20));
        let mut nodes = vec![master];
        for (robot, offset) in [("front", "500"), ("rear", "-500")] {
            let mut args: Vec<String> = [
                "--model",
                &robot2,
                "--robot",
                robot,
                "--fleet",
                "trio",
                "--connect",
                &endpoint,
                "--clock-offset-ms",
                offset,
            ]
            .map(String::from)
            .to_vec();
            args.extend(tls(robot));
            nodes.push(Node::start("mprd-slave", &args.iter().map(String::as_str).collect::<Vec<_>>()));
        }
        let fleet = Fleet { endpoint, operator: tls("alice"), nodes };
        let deadline = Instant::now() + Duration::from_secs(45);
        loop {
            let (ok, s) = fleet.try_statuses();
            // Settled within the drives' own limit (max_uncertainty_us = 2000).
            if ok && s.len() == 3 && s.iter().all(|r| r["clock_uncertainty_us"].as_f64().is_some_and(|u| u < 1500.0)) {
                return fleet;
            }
            assert!(Instant::now() < deadline, "the fleet did not come up: {s:?}");
            std::thread::sleep(Duration::from_millis(500));
        }
    }

    /// Runs `mprd-host ARGS --fleet trio --connect E [--tls …]`.
    fn host(&self, args: &[&str]) -> (bool, String) {
        let mut all: Vec<&str> = args.to_vec();
        all.extend(["--fleet", "trio", "--connect", &self.endpoint]);
        all.extend(self.operator.iter().map(String::as_str));
        host(&all)
    }

    fn try_statuses(&self) -> (bool, Vec<Value>) {
        let (ok, text) = self.host(&["status", "--json"]);
        (ok, serde_json::from_str(&text).unwrap_or_default())
    }

    fn statuses(&self) -> Vec<Value> {
        let (ok, s) = self.try_statuses();
        assert!(ok && !s.is_empty(), "no status: {s:?}");
        s
    }

    fn drive(&self, settings: &str) {
        let settings = example(settings).display().to_string();
        for step in [vec!["settings", settings.as_str()], vec!["init"], vec!["reference"], vec!["align"], vec!["start"]]
        {
            let (ok, text) = self.host(&step);
            assert!(ok, "{step:?} failed:\n{text}");
        }
    }

    fn until_stopped(&self) -> Vec<Value> {
        let deadline = Instant::now() + Duration::from_secs(40);
        loop {
            let s = self.statuses();
            if s.iter().all(|r| r["state"] == "stopped") {
                return s;
            }
            assert!(Instant::now() < deadline, "the drive did not end: {s:?}");
            std::thread::sleep(Duration::from_millis(1000));
        }
    }

    fn events(&self, name: &str) -> String {
        let out = std::env::temp_dir().join(format!("mprd-secure-{name}-{}.json", std::process::id()));
        let (ok, text) = self.host(&["data", "--out", &out.display().to_string()]);
        assert!(ok, "{text}");
        let data: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap_or_default()).unwrap_or_default();
        let _ = std::fs::remove_file(&out);
        data["events"].to_string()
    }
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn encoded<T: serde::Serialize>(message: &T) -> String {
    hex(&wire::encode(message).unwrap_or_else(|e| panic!("{e}")))
}

/// ξ_m windows that end the drive (`last`, standing) at cycles from `from` on, one window per
/// 100 ms of the drive: whichever reaches a slave before the master's own commands for those
/// cycles would be executed.
fn forged_xi(from: u64) -> Vec<String> {
    (0..60u64)
        .map(|i| {
            let first = from + 10 * i + 20;
            let commands = (first..first + 30)
                .map(|k| CycleCommand { k, t_us: 0, xi: [0.0; 3], align: false, roll: false, last: true })
                .collect();
            encoded(&XiWindow { commands, robots: Vec::new() })
        })
        .collect()
}

/// A state of robot `front` that is a thousand cycles behind.
fn forged_state() -> Vec<String> {
    let s = RobotState {
        robot: "front".into(),
        k: 100,
        t_us: 0,
        xi: [0.0; 3],
        held: false,
        wheels: Vec::new(),
        odometry_twist: [0.0; 3],
        rows_behind: 1000,
    };
    vec![encoded(&s); 20]
}

/// Clock answers to front that are 20–40 ms off.
fn forged_pongs() -> Vec<String> {
    (0..50).map(|i| encoded(&(1.0e15 + i as f64, 2.0e15 + 20_000.0 * (i % 2) as f64, 2.0e15))).collect()
}

/// Runs one attack plan with the Python client and returns what it observed.
fn attack(name: &str, endpoint: &str, credentials: Option<(&Path, &str)>, attacks: Value) -> Value {
    let plan = json!({
        "endpoint": endpoint,
        "credentials": credentials.map(|(dir, holder)| json!({
            "ca": dir.join("ca.pem"),
            "cert": dir.join(format!("{holder}.pem")),
            "key": dir.join(format!("{holder}.key")),
        })),
        "attacks": attacks,
    });
    let path = std::env::temp_dir().join(format!("mprd-attack-{name}-{}.json", std::process::id()));
    std::fs::write(&path, plan.to_string()).unwrap_or_else(|e| panic!("{e}"));
    let script = mprd_tests::workspace_root().join("tests").join("py").join("attack.py");
    let out = std::process::Command::new(python_with_zenoh())
        .arg(&script)
        .arg(&path)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", script.display()));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "attack {name} failed: {text}{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_str(text.trim()).unwrap_or_else(|e| panic!("attack {name}: not JSON ({e}): {text}"))
}

/// What an operator's certificate tries beyond its role.
fn operator_attacks(from: u64) -> Value {
    json!([
        {"name": "status", "kind": "get", "key": "mprd/trio/status/*", "timeout": 2.0},
        {"name": "stop_slave", "kind": "get", "key": "mprd/trio/node/front/command", "payload": encoded(&Command::Stop), "timeout": 1.0},
        {"name": "xi", "kind": "put", "key": "mprd/trio/xi", "payloads": forged_xi(from), "interval": 0.1},
        {"name": "state", "kind": "put", "key": "mprd/trio/state/front", "payloads": forged_state()},
        {"name": "pong", "kind": "put", "key": "mprd/trio/time/pong/front", "payloads": forged_pongs(), "interval": 0.02},
        {"name": "ghost", "kind": "token", "key": "mprd/trio/alive/ghost", "query": "mprd/trio/alive/*"},
    ])
}

/// What a slave's certificate (rear's) tries beyond its role.
fn slave_attacks() -> Value {
    json!([
        {"name": "alive", "kind": "alive", "query": "mprd/trio/alive/*"},
        {"name": "state", "kind": "put", "key": "mprd/trio/state/front", "payloads": forged_state()},
        {"name": "stop_fleet", "kind": "get", "key": "mprd/trio/master/command", "payload": encoded(&Command::Stop), "timeout": 1.0},
        {"name": "stop_front", "kind": "get", "key": "mprd/trio/node/front/command", "payload": encoded(&Command::Stop), "timeout": 1.0},
    ])
}

fn assert_unharmed(statuses: &[Value], events: &str) {
    for s in statuses {
        assert_eq!(s["missing"], 0, "{s}");
        assert_eq!(s["late"], 0, "{s}");
        assert!(s["stop_reason"].is_null(), "{s}");
    }
    assert!(!events.contains("stopping"), "{events}");
}

#[test]
fn a_secured_fleet_drives_and_refuses_everything_beyond_each_role() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let (pki, other) = make_pki("refuses");
    let drive = |attempt: u32| {
        let f = Fleet::start(31 + 100 * (attempt as u16 - 1), Some(&pki));
        f.drive("drive-path.toml");
        let k = f.statuses()[0]["cycles"].as_u64().unwrap_or(0);
        let ep = f.endpoint.clone();
        let nobody =
            attack("nobody", &ep, None, json!([{"name": "status", "kind": "get", "key": "mprd/trio/status/*"}]));
        let stranger = attack("stranger", &ep, Some((&other, "mallory")), json!([]));
        let operator = attack("operator", &ep, Some((&pki, "alice")), operator_attacks(k));
        let slave = attack("slave", &ep, Some((&pki, "rear")), slave_attacks());
        let statuses = f.until_stopped();
        let events = f.events("refuses");
        eprintln!("nobody: {nobody}\nstranger: {stranger}\noperator: {operator}\nslave: {slave}");
        Attacked { fleet: f, statuses, events, nobody, stranger, operator, slave }
    };
    // The attacks are judged on every run; the drive's own figures may meet a machine stall.
    rerun_once_on_stall(
        "the secured drive under attack",
        drive,
        |a| stall_in_statuses(&a.statuses, &[]),
        judge_secured_drive,
    );
}

/// What a secured drive under attack left: its fleet, the final statuses and events, and what
/// each attacker saw.
struct Attacked {
    #[allow(dead_code)] // kept running until judged
    fleet: Fleet,
    statuses: Vec<Value>,
    events: String,
    nobody: Value,
    stranger: Value,
    operator: Value,
    slave: Value,
}

fn judge_secured_drive(a: &Attacked) {
    let Attacked { statuses, events, nobody, stranger, operator, slave, .. } = a;
    // No certificate of the fleet's CA: no session at all.
    assert_eq!(nobody["opened"], false, "{nobody}");
    assert_eq!(stranger["opened"], false, "{stranger}");
    // The operator is connected (its status query is answered by all three) but may not stop a
    // slave directly, nor hold a robot's liveliness token.
    assert_eq!(operator["status"].as_array().map(Vec::len), Some(3), "{operator}");
    assert_eq!(operator["stop_slave"], json!([]), "{operator}");
    assert!(!operator["ghost"].to_string().contains("ghost"), "{operator}");
    // A slave sees the fleet but may not query the master's commands.
    assert_eq!(slave["alive"].as_array().map(Vec::len), Some(3), "{slave}");
    assert_eq!(slave["stop_fleet"], json!([]), "{slave}");
    assert_eq!(slave["stop_front"], json!([]), "{slave}");
    // The forged ξ_m, states and clock answers never arrived: the drive went on to its end.
    assert_unharmed(statuses, events);
    for s in statuses {
        assert!(s["cycles"].as_u64().unwrap_or(0) > 800, "the drive did not run to its end: {s}");
    }
    // Forged clock answers 20 ms off would have moved front's estimate by ten milliseconds
    // (13.5 ms seen when they got through); honest exchanges over QUIC on this shared machine
    // stay within about 2.5 ms, as the robot nobody attacked shows.
    let front = statuses.iter().find(|s| s["robot"] == "front").cloned().unwrap_or_default();
    assert!(front["clock_uncertainty_us"].as_f64().unwrap_or(f64::INFINITY) < 5000.0, "{front}");
}

#[test]
fn the_same_attacks_harm_an_unsecured_fleet() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let f = Fleet::start(33, None);
    // Only the master listens (on its one port); the slaves only connect.
    let master_port = port(33);
    assert_eq!(f.nodes[0].tcp_listen_ports(), [master_port]);
    for slave in &f.nodes[1..] {
        assert_eq!(slave.tcp_listen_ports(), Vec::<u16>::new(), "a slave listens");
    }
    f.drive("drive-path.toml");
    let k = f.statuses()[0]["cycles"].as_u64().unwrap_or(0);
    let operator = attack("unsecured", &f.endpoint, None, operator_attacks(k));
    let statuses = f.until_stopped();
    let events = f.events("unsecured");
    eprintln!("operator: {operator}\nstatuses: {statuses:?}\nevents: {events}");
    // Anyone may stop a slave directly, and hold a liveliness token in the fleet.
    assert_eq!(operator["stop_slave"].as_array().map(Vec::len), Some(1), "{operator}");
    assert!(operator["ghost"].to_string().contains("alive/ghost"), "{operator}");
    // The forged messages stop the formation early.
    assert!(events.contains("stopping"), "{events}");
    assert!(statuses.iter().all(|s| s["cycles"].as_u64().unwrap_or(0) < 800), "{statuses:?}");
}

#[test]
fn credentials_are_checked_before_a_node_starts() {
    let (pki, _) = make_pki("checks");
    let trio = example("trio.toml").display().to_string();
    let robot2 = example("robot2.toml").display().to_string();
    let front = pki.join("front").display().to_string();
    // A copy of the PKI whose master certificate was revoked, and one without its roster.
    let copy = |tag: &str| {
        let d = pki.with_file_name(tag);
        let _ = std::fs::remove_dir_all(&d);
        assert!(std::fs::create_dir_all(&d).is_ok());
        for e in std::fs::read_dir(&pki).into_iter().flatten().flatten() {
            let _ = std::fs::copy(e.path(), d.join(e.file_name()));
        }
        d
    };
    let revoked_dir = copy("revoked");
    let (ok, text) = host(&["pki", "revoke", &revoked_dir.display().to_string(), "master"]);
    assert!(ok, "{text}");
    let _ = std::fs::rename(revoked_dir.join("master.pem.revoked"), revoked_dir.join("master.pem"));
    let revoked = revoked_dir.join("master").display().to_string();
    let unlisted_dir = copy("unlisted");
    let _ = std::fs::remove_file(unlisted_dir.join("roster.toml"));
    let unlisted = unlisted_dir.join("front").display().to_string();
    // A slave's certificate for the master, another robot's for a slave, TLS on plain TCP, plain
    // TCP beyond loopback.
    for (binary, args, expected) in [
        (
            "mprd-master",
            vec!["--fleet", &trio, "--listen", "quic/127.0.0.1:7999", "--tls", &front],
            "needs a master certificate",
        ),
        (
            "mprd-slave",
            vec![
                "--model",
                &robot2,
                "--robot",
                "rear",
                "--fleet",
                "trio",
                "--connect",
                "quic/127.0.0.1:7999",
                "--tls",
                &front,
            ],
            "is for 'front', not 'rear'",
        ),
        (
            "mprd-slave",
            vec![
                "--model",
                &robot2,
                "--robot",
                "front",
                "--fleet",
                "trio",
                "--connect",
                "tcp/127.0.0.1:7999",
                "--tls",
                &front,
            ],
            "speaks only QUIC",
        ),
        ("mprd-master", vec!["--fleet", &trio, "--listen", "tcp/0.0.0.0:7999"], "plain TCP beyond this machine"),
        ("mprd-master", vec!["--fleet", &trio, "--listen", "tls/127.0.0.1:7999"], "not 'tls'"),
        ("mprd-master", vec!["--fleet", &trio, "--listen", "tcp/127.0.0.1:79x9"], "no valid port"),
        (
            "mprd-master",
            vec!["--fleet", &trio, "--listen", "quic/127.0.0.1:7999", "--tls", &revoked],
            "'master' was revoked",
        ),
        (
            "mprd-slave",
            vec!["--model", &robot2, "--robot", "front", "--fleet", "trio", "--tls", &unlisted],
            "roster.toml: missing",
        ),
    ] {
        // `--check` runs every check a start runs, short of connecting: both refuse alike.
        for check in [false, true] {
            let mut args = args.clone();
            if check {
                args.push("--check");
            }
            let out = run(binary, &args);
            let text = String::from_utf8_lossy(&out.stderr);
            assert!(!out.status.success() && text.contains(expected), "{binary} {args:?}: {text}");
        }
    }
}

/// A teleop script file: `lines`, written under the temp dir as `name`.
fn script(name: &str, lines: &str) -> PathBuf {
    let path = std::env::temp_dir().join(format!("mprd-secure-{name}-{}.txt", std::process::id()));
    std::fs::write(&path, lines).unwrap_or_else(|e| panic!("{e}"));
    path
}

/// Operator `who`'s teleop with `script` on fleet `f` (plus `extra` flags), in the background.
fn teleop(f: &Fleet, pki: &Path, who: &str, script: &Path, extra: &[&str]) -> Node {
    let tls = pki.join(who).display().to_string();
    let script = script.display().to_string();
    let mut args = vec!["teleop", "--fleet", "trio", "--connect", &f.endpoint, "--tls", &tls, "--script", &script];
    args.extend(extra);
    Node::start("mprd-host", &args)
}

/// The recorded ξ_m of every drive cycle (`x` component) in the master's data.
fn driven_x(f: &Fleet) -> Vec<f64> {
    let out = std::env::temp_dir().join(format!("mprd-secure-teleop-data-{}.json", std::process::id()));
    let (ok, text) = f.host(&["data", "--out", &out.display().to_string()]);
    assert!(ok, "{text}");
    let data: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap_or_default()).unwrap_or_default();
    let _ = std::fs::remove_file(&out);
    let cycles = data["cycles"].as_array().cloned().unwrap_or_default();
    cycles.iter().filter(|c| c["align"] == false).filter_map(|c| c["xi_m"][0].as_f64()).collect()
}

#[test]
fn one_operator_at_a_time_drives_and_a_takeover_is_told_and_recorded() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let (pki, _) = make_pki("lease");
    let f = Fleet::start(35, Some(&pki));
    f.drive("teleop.toml");
    // Alice drives forward at +0.2 m/s for 30 s.
    let alice_script = script("alice", "0 0.2 0 0\n30 end\n");
    let mut alice = teleop(&f, &pki, "alice", &alice_script, &[]);
    alice.wait_log("ξ_m = (+0.20", Duration::from_secs(30));
    std::thread::sleep(Duration::from_secs(1));
    // Bob, with his own certificate: alice's key is not his (access control), and with
    // sequence 2^64 − 1 under alice's session id nothing of his gets through.
    let hostile = |session| TeleopCommand {
        session,
        seq: u64::MAX,
        sent_us: 0.0,
        xi: [-0.3, 0.0, 0.0],
        end: false,
        take_over: false,
    };
    let payloads: Vec<String> = (0..60).map(|s| encoded(&hostile(s))).collect();
    let bob_attacks = json!([
        {"name": "as_alice", "kind": "put", "key": "mprd/trio/teleop/alice", "payloads": payloads, "interval": 0.02},
        {"name": "as_bob", "kind": "put", "key": "mprd/trio/teleop/bob", "payloads": payloads, "interval": 0.02},
    ]);
    let bob_seen = attack("bob", &f.endpoint, Some((&pki, "bob")), bob_attacks);
    assert_eq!(bob_seen["opened"], true, "{bob_seen}");
    // Bob's own teleop, without --take-over: refused, and told who holds the lease.
    let bob_script = script("bob", "0 -0.1 0 0\n2 end\n");
    let mut bob = teleop(&f, &pki, "bob", &bob_script, &[]);
    let status = bob.wait_exit(Duration::from_secs(30));
    assert!(status.is_some_and(|s| !s.success()), "bob's teleop was not refused: {}", bob.log_text());
    assert!(bob.log_text().contains("operator 'alice' holds the teleop lease"), "{}", bob.log_text());
    assert!(alice.running(), "alice lost the lease to a refused operator:\n{}", alice.log_text());
    let before = driven_x(&f);
    assert!(before.iter().all(|x| *x >= 0.0), "a refused operator moved the formation backwards: {before:?}");
    assert!(before.iter().any(|x| *x > 0.19), "alice never drove: {before:?}");
    // With --take-over bob gets the lease; alice's tool says so at once and ends.
    let mut bob = teleop(&f, &pki, "bob", &bob_script, &["--take-over"]);
    let status = alice.wait_exit(Duration::from_secs(10));
    assert!(status.is_some_and(|s| !s.success()), "alice was not told: {}", alice.log_text());
    assert!(alice.log_text().contains("operator 'bob' took the teleop lease over"), "{}", alice.log_text());
    let status = bob.wait_exit(Duration::from_secs(40));
    assert!(status.is_some_and(|s| s.success()), "bob's take-over: {}", bob.log_text());
    let s = f.until_stopped();
    let events = f.events("lease");
    eprintln!("bob: {bob_seen}\nevents: {events}\nstatuses: {s:?}");
    assert!(events.contains("operator 'bob'") && events.contains("took it over from operator 'alice'"), "{events}");
    assert!(events.contains("input of operator 'bob'") && events.contains("refused"), "{events}");
    let after = driven_x(&f);
    assert!(after.iter().any(|x| *x < -0.05), "bob never drove after taking over: {after:?}");
}

/// The commands of the README's shell block after `<!-- secured-setup:NAME -->`, each split
/// into words (comments dropped), with `MASTER` and the CAN interface replaced as a test bench
/// needs: the master's address, simulated drives.
fn readme_block(name: &str, master: &str) -> Vec<Vec<String>> {
    let readme = std::fs::read_to_string(mprd_tests::workspace_root().join("README.md")).unwrap_or_default();
    let marker = format!("<!-- secured-setup:{name} -->");
    let Some(at) = readme.find(&marker) else { panic!("README.md has no {marker}") };
    let block = readme[at..].split("```").nth(1).unwrap_or_default();
    block
        .lines()
        .skip(1)
        .map(|l| l.split('#').next().unwrap_or("").trim())
        .filter(|l| !l.is_empty())
        .map(|l| {
            l.replace("MASTER", master).replace("socketcan:can0", "sim").split_whitespace().map(String::from).collect()
        })
        .collect()
}

/// Network namespaces for the master and two slaves, each linked by a veth pair to a bridge in
/// this namespace (the operator's), addresses 10.77.<n>.1..3 and .254 here; removed on drop.
struct Namespaces {
    names: Vec<String>,
    bridge: String,
}

fn ip(args: &[&str]) {
    let out = std::process::Command::new("ip").args(args).output();
    let ok = out.as_ref().is_ok_and(|o| o.status.success());
    let err = out.map(|o| String::from_utf8_lossy(&o.stderr).to_string()).unwrap_or_else(|e| e.to_string());
    assert!(ok, "ip {}: {err} (this test needs root and iproute2: network namespaces and veth pairs)", args.join(" "));
}

impl Namespaces {
    fn new(net: u8) -> Namespaces {
        let tag = std::process::id() % 100_000;
        let bridge = format!("mprdbr{tag}");
        let ns = Namespaces { names: Vec::new(), bridge: bridge.clone() };
        ip(&["link", "add", &bridge, "type", "bridge"]);
        ip(&["addr", "add", &format!("10.77.{net}.254/24"), "dev", &bridge]);
        ip(&["link", "set", &bridge, "up"]);
        let mut ns = ns;
        for (i, role) in ["m", "f", "r"].iter().enumerate() {
            let name = format!("mprd{role}{tag}");
            let (outer, inner) = (format!("mv{role}{tag}"), format!("mi{role}{tag}"));
            ip(&["netns", "add", &name]);
            ns.names.push(name.clone());
            ip(&["link", "add", &outer, "type", "veth", "peer", "name", &inner]);
            ip(&["link", "set", &inner, "netns", &name]);
            ip(&["link", "set", &outer, "master", &bridge]);
            ip(&["link", "set", &outer, "up"]);
            let address = format!("10.77.{net}.{}/24", i + 1);
            ip(&["netns", "exec", &name, "ip", "addr", "add", &address, "dev", &inner]);
            ip(&["netns", "exec", &name, "ip", "link", "set", &inner, "up"]);
            ip(&["netns", "exec", &name, "ip", "link", "set", "lo", "up"]);
        }
        ns
    }
}

impl Drop for Namespaces {
    fn drop(&mut self) {
        for n in &self.names {
            let _ = std::process::Command::new("ip").args(["netns", "del", n]).output();
        }
        let _ = std::process::Command::new("ip").args(["link", "del", &self.bridge]).output();
    }
}

/// A machine's directory holding `files` (paths relative to the workspace or the operator's
/// directory `op`, where the PKI was made), as the README's table says to copy them.
fn machine(base: &Path, name: &str, op: &Path, files: &[&str]) -> PathBuf {
    let dir = base.join(name);
    for f in files {
        let from = if f.starts_with("pki/") { op.join(f) } else { mprd_tests::workspace_root().join(f) };
        let to = dir.join(f);
        let _ = std::fs::create_dir_all(to.parent().unwrap_or(&dir));
        assert!(std::fs::copy(&from, &to).is_ok(), "cannot copy {} to {}", from.display(), to.display());
    }
    dir
}

#[test]
fn the_readme_secured_set_up_runs_as_written_in_network_namespaces() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let run_once = |attempt: u32| {
        let net = 10 + attempt as u8;
        let master_ip = format!("10.77.{net}.1");
        let base = std::env::temp_dir().join(format!("mprd-netns-{}-{attempt}", std::process::id()));
        let _ = std::fs::remove_dir_all(&base);
        let op = base.join("operator");
        assert!(std::fs::create_dir_all(&op).is_ok());
        // 1. The five pki commands, on the operator's machine.
        for cmd in readme_block("pki", &master_ip) {
            let args: Vec<&str> = cmd.iter().skip(1).map(String::as_str).collect();
            let out = std::process::Command::new(mprd_tests::binary(&cmd[0])).args(&args).current_dir(&op).output();
            let out = out.unwrap_or_else(|e| panic!("{cmd:?}: {e}"));
            assert!(out.status.success(), "{cmd:?}: {}", String::from_utf8_lossy(&out.stderr));
        }
        // 2. The files of each machine, as the README's table lists them.
        let ex = |f: &str| format!("deploy/examples/{f}");
        let pki = |h: &str| {
            vec!["pki/ca.pem".to_string(), "pki/roster.toml".into(), format!("pki/{h}.pem"), format!("pki/{h}.key")]
        };
        let mut m_files = pki("master");
        m_files.extend([ex("trio.toml"), ex("robot3.toml"), ex("robot2.toml")]);
        let machines: Vec<PathBuf> = [
            ("master", m_files),
            ("front", [pki("front"), vec![ex("robot2.toml")]].concat()),
            ("rear", [pki("rear"), vec![ex("robot2.toml")]].concat()),
        ]
        .iter()
        .map(|(name, files)| machine(&base, name, &op, &files.iter().map(String::as_str).collect::<Vec<_>>()))
        .collect();
        let _ = std::fs::create_dir_all(op.join("deploy/examples"));
        for f in ["drive-path.toml", "s-curve.toml"] {
            assert!(std::fs::copy(mprd_tests::workspace_root().join(ex(f)), op.join(ex(f))).is_ok(), "{f}");
        }
        // 3. The nodes, each in its own namespace and directory.
        let spaces = Namespaces::new(net);
        let mut nodes = Vec::new();
        for ((cmd, dir), space) in readme_block("nodes", &master_ip).iter().zip(&machines).zip(&spaces.names) {
            let mut args: Vec<&str> = vec!["netns", "exec", space];
            let bin = mprd_tests::binary(&cmd[0]).display().to_string();
            let bin: &'static str = Box::leak(bin.into_boxed_str());
            args.push(bin);
            args.extend(cmd.iter().skip(1).map(String::as_str));
            nodes.push(Node::start_in(Some(dir), Path::new("ip"), &cmd[0], &args));
            if nodes.len() == 1 {
                nodes[0].wait_log("ready", Duration::from_secs(30));
            }
        }
        // 4. The drive, from the operator's namespace; status until the clocks have settled.
        let drive = readme_block("drive", &master_ip);
        let status: Vec<&str> = drive[0].iter().skip(1).map(String::as_str).collect();
        let deadline = Instant::now() + Duration::from_secs(60);
        let host_in_op = |args: &[&str]| {
            let out = std::process::Command::new(mprd_tests::binary("mprd-host")).args(args).current_dir(&op).output();
            let out = out.unwrap_or_else(|e| panic!("mprd-host {args:?}: {e}"));
            (
                out.status.success(),
                format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr)),
            )
        };
        loop {
            let (ok, text) = host_in_op(&[&status[..], &["--json"]].concat());
            let s: Vec<Value> = serde_json::from_str(&text).unwrap_or_default();
            if ok && s.len() == 3 && s.iter().all(|r| r["clock_uncertainty_us"].as_f64().is_some_and(|u| u < 1500.0)) {
                break;
            }
            let logs: Vec<String> = nodes.iter().map(|n| n.log_text()).collect();
            assert!(Instant::now() < deadline, "the fleet did not come up in its namespaces: {text}\n{logs:#?}");
            std::thread::sleep(Duration::from_millis(500));
        }
        for cmd in &drive[1..] {
            let args: Vec<&str> = cmd.iter().skip(1).map(String::as_str).collect();
            let (ok, text) = host_in_op(&args);
            assert!(ok, "{cmd:?}: {text}");
        }
        let deadline = Instant::now() + Duration::from_secs(60);
        let statuses = loop {
            std::thread::sleep(Duration::from_secs(1));
            let (ok, text) = host_in_op(&[&status[..], &["--json"]].concat());
            let s: Vec<Value> = serde_json::from_str(&text).unwrap_or_default();
            if ok && s.len() == 3 && s.iter().all(|r| r["state"] == "stopped") {
                break s;
            }
            assert!(Instant::now() < deadline, "the drive did not end: {text}");
        };
        (spaces, nodes, statuses)
    };
    rerun_once_on_stall(
        "the README's secured set-up in namespaces",
        run_once,
        |(_, _, s)| stall_in_statuses(s, &[]),
        |(_, nodes, statuses)| {
            eprintln!("statuses: {statuses:?}");
            for s in statuses {
                assert!(s["stop_reason"].is_null(), "{s}");
                assert_eq!(s["missing"], 0, "{s}");
                assert!(s["cycles"].as_u64().unwrap_or(0) > 800, "the drive did not run to its end: {s}");
            }
            // Every node ran secured: none refused its credentials or an endpoint.
            for n in nodes {
                assert!(!n.log_text().contains("error"), "{}: {}", n.name, n.log_text());
            }
        },
    );
}
