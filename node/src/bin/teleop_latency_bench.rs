//! `mprd-teleop-latency-bench`: how long an operator's teleop input takes to become a wheel
//! setpoint. A real master node (the runtime of `mprd-master`, in this process, simulated
//! drives, its cycle thread real-time where permitted) drives a single robot teleoperated at
//! T_d = 10 ms; an operator session in the same process publishes steps of ẋ on
//! `mprd/<fleet>/teleop/bench` and watches the robot's state on `mprd/<fleet>/state/<robot>`. The
//! latency of a step is the master time of the first cycle whose wheel speed setpoint moved
//! minus the time the input was sent (one machine: master time is this machine's clock). Prints
//! a table per lookahead.

use mprd_common::messages::{Command, CommandSource, RobotState, Role, Settings, TeleopCommand, TeleopSettings};
use mprd_node::bench::percentile;
use mprd_node::client::ask;
use mprd_node::clock::{true_now_us, NodeClock};
use mprd_node::impair::Impairment;
use mprd_node::robot::DriveSpec;
use mprd_node::runtime::{self, NodeConfig};
use mprd_node::session::{self, Endpoints};
use mprd_node::{keys, wire};
use std::sync::{Arc, Mutex};
use std::time::Duration;

const STEPS: usize = 40;

/// Latencies (ms) of `STEPS` input steps with `lookahead` cycles, on a master listening at `port`.
async fn measure(lookahead: u32, port: u16) -> Result<Vec<f64>, String> {
    // A fleet of its own per run: the nodes of earlier runs are still in this process.
    let fleet_name = format!("bench{lookahead}");
    let fleet_name = fleet_name.as_str();
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/examples");
    let mut fleet = mprd_node::files::load_fleet(&dir.join("single5.toml"))?;
    fleet.name = fleet_name.into();
    let robot = fleet.robots[0].name.clone();
    let ep = format!("tcp/127.0.0.1:{port}");
    let node = session::open(None, &Endpoints { listen: vec![ep.clone()], connect: vec![] })
        .await
        .map_err(|e| e.to_string())?;
    let cfg = NodeConfig {
        fleet: fleet_name.into(),
        robot: robot.clone(),
        role: Role::Master,
        model: fleet.robots[0].model.clone(),
        drive: DriveSpec::Sim(Vec::new()),
        clock: NodeClock::new(0.0, 0.0),
        fleet_def: Some(fleet),
        impairment: Impairment::default(),
        rt_priority: 50,
        json_mirror: false,
        data_dir: Some(std::env::temp_dir().join(format!("mprd-teleop-bench-{}", std::process::id()))),
        can_log: None,
    };
    let master = tokio::spawn(runtime::run(node, cfg));
    let host =
        session::open(None, &Endpoints { listen: vec![], connect: vec![ep] }).await.map_err(|e| e.to_string())?;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let settings = Settings {
        cycle_us: 10_000,
        lookahead,
        align_cycles: 30,
        source: CommandSource::Teleop(TeleopSettings {
            max: [0.5, 0.5, 1.0],
            accel: [100.0, 100.0, 100.0],
            timeout_ms: 2000,
        }),
        ..Settings::default()
    };
    let key = keys::master_command(fleet_name);
    for c in [
        Command::Settings { settings, pose: [0.0; 3] },
        Command::Init,
        Command::Reference,
        Command::Align { at_us: 0 },
        Command::Start { at_us: 0 },
    ] {
        let r = ask(&host, &key, &c).await?;
        if !r.ok() {
            return Err(format!("{}: {}", c.name(), r.message()));
        }
    }
    // Wait for the drive cycles (after align's pre-steering).
    tokio::time::sleep(Duration::from_millis(1500)).await;
    // (sent true µs, wanted ẋ) of the step in progress; the cycles' (t_us, ω_set of wheel 1).
    let pending: Arc<Mutex<Option<(f64, bool)>>> = Arc::default();
    let latencies: Arc<Mutex<Vec<f64>>> = Arc::default();
    let (p, l) = (pending.clone(), latencies.clone());
    let _states = host
        .declare_subscriber(keys::state(fleet_name, &robot))
        .callback(move |sample| {
            let Ok(s) = wire::decode::<RobotState>(&sample.payload().to_bytes(), "state") else { return };
            let Some(w) = s.wheels.first() else { return };
            let (Ok(mut p), Ok(mut l)) = (p.lock(), l.lock()) else { return };
            if let Some((sent, moving)) = *p {
                if (w.omega_set.abs() > 1e-9) == moving && s.t_us as f64 >= sent {
                    l.push((s.t_us as f64 - sent) / 1000.0);
                    *p = None;
                }
            }
        })
        .await
        .map_err(|e| e.to_string())?;
    let teleop = host
        .declare_publisher(keys::teleop(fleet_name, "bench"))
        .encoding(wire::encoding::<TeleopCommand>())
        .express(true)
        .await
        .map_err(|e| e.to_string())?;
    let session_id = 0x5eed;
    for i in 0..STEPS {
        let moving = i % 2 == 0;
        let sent_us = true_now_us();
        if let Ok(mut p) = pending.lock() {
            *p = Some((sent_us, moving));
        }
        let input = TeleopCommand {
            session: session_id,
            seq: i as u64 + 1,
            sent_us,
            xi: [if moving { 0.2 } else { 0.0 }, 0.0, 0.0],
            end: false,
            take_over: false,
        };
        let _ = teleop.put(wire::encode(&input).map_err(|e| e.to_string())?).await;
        // Off the 10 ms grid, so that inputs land at every phase of a cycle.
        tokio::time::sleep(Duration::from_millis(203 + (i as u64 * 7) % 10)).await;
    }
    let _ = ask(&host, &key, &Command::Stop).await;
    master.abort();
    let mut v = latencies.lock().map(|l| l.clone()).unwrap_or_default();
    v.sort_by(f64::total_cmp);
    Ok(v)
}

fn main() {
    let rt = match tokio::runtime::Builder::new_multi_thread().enable_all().build() {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("mprd-teleop-latency-bench: cannot start the runtime: {e}");
            std::process::exit(1);
        }
    };
    println!("| T_d | lookahead | steps | p50 | p99 | max |");
    println!("|---|---|---|---|---|---|");
    for (i, lookahead) in [1u32, 3, 5].into_iter().enumerate() {
        match rt.block_on(measure(lookahead, 27_400 + i as u16)) {
            Ok(v) => println!(
                "| 10 ms | {lookahead} | {} | {:.1} ms | {:.1} ms | {:.1} ms |",
                v.len(),
                percentile(&v, 0.5),
                percentile(&v, 0.99),
                v.last().copied().unwrap_or(f64::NAN),
            ),
            Err(e) => println!("| 10 ms | {lookahead} | failed: {e} | | | |"),
        }
    }
    // The nodes started here keep threads; end the process.
    std::process::exit(0);
}
