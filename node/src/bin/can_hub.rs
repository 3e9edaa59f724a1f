//! `mprd-can-hub`: a socketcand server for simulation and tests across processes. Every client
//! that opens a channel is a controller on that channel's virtual CAN bus: the frames one sends
//! reach all the others in arbitration order, after their exact bit time, hit by the injected
//! faults. mprd's nodes (`--drive socketcand:HOST:PORT:CHANNEL`) and python-can
//! (`interface="socketcand"`) connect to it.
//!
//! ```sh
//! mprd-can-hub --listen 127.0.0.1:29536 [--bitrate 1000000] [--fault 0x181-0x186:drop:0.01]
//! ```
//!
//! It runs on one thread, under `SCHED_FIFO` (`--rt-priority`, default 49, as the drive
//! simulator) where permitted.

use clap::Parser;
use mprd_drive::can_hub::{parse_fault, serve, HubConfig};
use std::process::ExitCode;

/// A socketcand server whose buses are mprd's virtual CAN buses.
#[derive(Parser, Debug)]
#[command(name = "mprd-can-hub", version)]
struct Cli {
    /// TCP address to listen on (port 0: any free port; the address served is printed).
    #[arg(long, default_value = "127.0.0.1:29536")]
    listen: String,
    /// Bit rate of every channel (bit/s), 10 000 to 1 000 000.
    #[arg(long, default_value_t = 1_000_000, value_parser = clap::value_parser!(u32).range(10_000..=1_000_000))]
    bitrate: u32,
    /// Fault rule `IDS:ACTION[:PROBABILITY[:COUNT]]` on every channel (repeatable): IDS one
    /// identifier or FIRST-LAST (hex with 0x, else decimal), ACTION drop, corrupt or delay=MS.
    #[arg(long, value_name = "IDS:ACTION[:P[:N]]")]
    fault: Vec<String>,
    /// Seed of the fault draws.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Most clients connected at once.
    #[arg(long, default_value_t = 64, value_parser = clap::value_parser!(u32).range(1..=1024))]
    max_clients: u32,
    /// `SCHED_FIFO` priority of the hub's one thread (0: normal scheduling): it is the bus, and
    /// a bus is never late because a computer is busy. Where not permitted, the hub warns once
    /// and runs normally.
    #[arg(long, default_value_t = 49, value_parser = clap::value_parser!(i32).range(0..=99))]
    rt_priority: i32,
}

async fn run(cli: Cli) -> Result<(), String> {
    let faults = cli.fault.iter().map(|f| parse_fault(f)).collect::<Result<Vec<_>, _>>()?;
    let listener = tokio::net::TcpListener::bind(&cli.listen)
        .await
        .map_err(|e| format!("--listen {}: cannot listen: {e}", cli.listen))?;
    let addr = listener.local_addr().map_err(|e| format!("the address listened on: {e}"))?;
    println!("{}", mprd_node::hub_ready::ready_line(addr, cli.bitrate));
    let cfg = HubConfig { bitrate: cli.bitrate, faults, seed: cli.seed, max_clients: cli.max_clients as usize };
    tokio::select! {
        r = serve(listener, cfg) => r.map_err(|e| format!("accepting clients: {e}"))?,
        _ = mprd_node::cli::shutdown_signal() => {}
    }
    Ok(())
}

fn main() -> ExitCode {
    let _logs = mprd_node::cli::init_logging();
    let cli = Cli::parse();
    if cli.rt_priority > 0 {
        if let mprd_node::realtime::Scheduling::Normal(why) = mprd_node::realtime::make_thread_realtime(cli.rt_priority)
        {
            tracing::warn!("the hub runs at normal priority: {why}");
        }
    }
    // One thread, real-time where permitted: every client, every channel's bus.
    let runtime = match tokio::runtime::Builder::new_current_thread().enable_all().build() {
        Ok(r) => r,
        Err(e) => {
            eprintln!("mprd-can-hub: error: cannot start the async runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    match runtime.block_on(run(cli)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mprd-can-hub: error: {e}");
            ExitCode::FAILURE
        }
    }
}
