//! `mprd-drive-sim`: one robot's simulated Elmo axes in a process of their own, on a socketcand
//! bus (`mprd-can-hub`), so that every frame between a node and its drives crosses processes as
//! it crosses a real bus. The axes are those a node simulates in its own process
//! (`mprd_node::robot::sim_axis_configs`): the same node ids, clock errors and light barriers.
//!
//! ```sh
//! mprd-drive-sim --bus socketcand:127.0.0.1:29536:can0 --model deploy/examples/robot2.toml
//! ```
//!
//! All axes share one connection to the hub (one controller for the robot's drives: their
//! frames go on the bus in the order they send them). It runs until SIGTERM or SIGINT, or until
//! the hub goes away (an error naming it).
//!
//! Every quick stop of an axis's heartbeat consumer (its node's heartbeat stopped) is reported
//! once the axis stands: a line on stdout and, with `--events FILE`, a JSON line there
//! (`node`, `consumer_ms`, `silence_ms`: from the last heartbeat to the stop, `from_counts_per_s`,
//! `braking_ms`, `standstill_after_heartbeat_ms`, `max_accel_counts_per_s2`).

use clap::Parser;
use mprd_drive::sim::{spawn_axis_on, SimAxisConfig};
use mprd_drive::socketcand::{SocketcandAddress, SocketcandBus};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

/// One robot's simulated Elmo drives on a socketcand bus.
#[derive(Parser, Debug)]
#[command(name = "mprd-drive-sim", version)]
struct Cli {
    /// The bus: `socketcand:HOST:PORT:CHANNEL`.
    #[arg(long, value_name = "socketcand:HOST:PORT:CHANNEL")]
    bus: String,
    /// The robot's model file: its wheels' drive and steering node ids.
    #[arg(long)]
    model: PathBuf,
    /// `SCHED_FIFO` priority of the axes' thread (0: normal scheduling); where not permitted,
    /// the simulator warns once and runs normally.
    #[arg(long, default_value_t = 49, value_parser = clap::value_parser!(i32).range(0..=99))]
    rt_priority: i32,
    /// Where to append one JSON line for every quick stop of an axis's heartbeat consumer.
    #[arg(long, value_name = "FILE")]
    events: Option<PathBuf>,
}

/// A quick stop of one axis, as reported.
#[derive(serde::Serialize)]
struct QuickStopEvent {
    node: u8,
    consumer_ms: u64,
    silence_ms: f64,
    from_counts_per_s: f64,
    braking_ms: f64,
    standstill_after_heartbeat_ms: f64,
    max_accel_counts_per_s2: f64,
}

/// Reports the quick stops that have come to standstill since the last call (`reported`: the
/// quick stops already reported, per axis).
fn report_quick_stops(
    axes: &[(SimAxisConfig, mprd_drive::sim::SimAxisHandle)],
    reported: &mut [u64],
    events: &mut Option<std::fs::File>,
) -> Result<(), String> {
    for ((cfg, axis), seen) in axes.iter().zip(reported.iter_mut()) {
        let o = axis.observe();
        let (Some(braking), Some(total)) = (o.quick_stop_s, o.standstill_after_heartbeat_s) else { continue };
        if o.quick_stops == *seen {
            continue;
        }
        *seen = o.quick_stops;
        let e = QuickStopEvent {
            node: cfg.node,
            consumer_ms: o.heartbeat_consumer_ms as u64,
            silence_ms: o.heartbeat_silence_s * 1e3,
            from_counts_per_s: o.quick_stop_from_counts_per_s,
            braking_ms: braking * 1e3,
            standstill_after_heartbeat_ms: total * 1e3,
            max_accel_counts_per_s2: cfg.motor.max_accel,
        };
        println!(
            "mprd-drive-sim: axis {}: no heartbeat for {:.1} ms: quick stop from {:.0} counts/s, standing {:.1} ms later",
            e.node, e.silence_ms, e.from_counts_per_s, e.braking_ms
        );
        if let Some(file) = events {
            use std::io::Write;
            let line = serde_json::to_string(&e).map_err(|err| format!("--events: {err}"))?;
            writeln!(file, "{line}").and_then(|_| file.flush()).map_err(|err| format!("--events: {err}"))?;
        }
    }
    Ok(())
}

fn run(cli: Cli) -> Result<(), String> {
    let address = cli
        .bus
        .strip_prefix("socketcand:")
        .ok_or_else(|| format!("--bus '{}': expected socketcand:HOST:PORT:CHANNEL", cli.bus))
        .and_then(|a| SocketcandAddress::parse(a).map_err(|e| format!("--bus socketcand:{e}")))?;
    let model = mprd_node::files::load_model(&cli.model)?;
    let configs = mprd_node::robot::sim_axis_configs(&model).map_err(|e| format!("{}: {e}", cli.model.display()))?;
    if cli.rt_priority > 0 {
        if let mprd_node::realtime::Scheduling::Normal(why) = mprd_node::realtime::make_thread_realtime(cli.rt_priority)
        {
            tracing::warn!("the axes run at normal priority: {why}");
        }
    }
    // One thread for every axis, as in a node's process.
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the runtime: {e}"))?;
    let _on = runtime.enter();
    // One connection for all axes: the hub passes every frame once to this process, not once
    // to each axis.
    let bus = SocketcandBus::connect(&address).map_err(|e| e.to_string())?;
    let configs: Vec<_> = configs.into_iter().flat_map(|(drive, steer)| [drive, steer]).collect();
    let endpoints = bus.share(configs.len());
    let mut events = match &cli.events {
        Some(path) => Some(
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(path)
                .map_err(|e| format!("--events {}: {e}", path.display()))?,
        ),
        None => None,
    };
    let axes: Vec<_> =
        configs.into_iter().zip(endpoints).map(|(cfg, e)| (cfg.clone(), spawn_axis_on(e, cfg))).collect();
    let mut reported = vec![0u64; axes.len()];
    println!("mprd-drive-sim: {} axes of robot '{}' on socketcand {address}", axes.len(), model.name);
    runtime.block_on(async {
        let mut check = tokio::time::interval(Duration::from_millis(100));
        loop {
            tokio::select! {
                _ = mprd_node::cli::shutdown_signal() => return Ok(()),
                _ = check.tick() => {
                    if let Some((cfg, _)) = axes.iter().find(|(_, a)| a.ended()) {
                        return Err(format!("axis {}: its bus socketcand {address} is gone", cfg.node));
                    }
                    report_quick_stops(&axes, &mut reported, &mut events)?;
                }
            }
        }
    })
}

fn main() -> ExitCode {
    let _logs = mprd_node::cli::init_logging();
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mprd-drive-sim: error: {e}");
            ExitCode::FAILURE
        }
    }
}
