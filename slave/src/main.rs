//! `mprd-slave`: a slave node (SPEC §2): follows the master's clock and ξ_m stream and drives its
//! own robot.

use anyhow::{anyhow, Result};
use clap::Parser;
use mprd_common::messages::Role;
use mprd_node::cli::{init_logging, NodeArgs};
use mprd_node::robot::DriveSpec;
use mprd_node::runtime::{self, NodeConfig};
use mprd_node::session;
use std::path::PathBuf;
use std::process::ExitCode;

/// mprd slave node: drives one robot of a formation.
#[derive(Debug, Parser)]
#[command(name = "mprd-slave", version, about)]
struct Cli {
    /// Robot model definition (TOML).
    #[arg(long)]
    model: PathBuf,
    /// The robot's name in the fleet (default: the model's name).
    #[arg(long)]
    robot: Option<String>,
    /// Fleet name (the key space prefix `mprd/<fleet>/`).
    #[arg(long)]
    fleet: String,
    /// Zenoh configuration file (default: peer mode, multicast scouting off).
    #[arg(long)]
    zenoh_config: Option<PathBuf>,
    /// Zenoh endpoint to listen on (repeatable).
    #[arg(long)]
    listen: Vec<String>,
    /// Zenoh endpoint to connect to (repeatable), e.g. the master's tcp/127.0.0.1:7447.
    #[arg(long)]
    connect: Vec<String>,
    /// Drive backend: `sim` (simulated drives) or `socketcan:IFACE`.
    #[arg(long, default_value = "sim")]
    drive: String,
    /// Injected offset of this node's clock (ms), for simulation.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    clock_offset_ms: f64,
    /// Injected drift of this node's clock (ppm), for simulation.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    clock_drift_ppm: f64,
    /// Only check the arguments and the model, then exit.
    #[arg(long)]
    check: bool,
}

async fn run(cli: Cli) -> Result<()> {
    let drive = DriveSpec::parse(&cli.drive).map_err(|e| anyhow!(e))?;
    mprd_node::keys::check_fleet(&cli.fleet).map_err(|e| anyhow!("--fleet: {e}"))?;
    let model = runtime::load_model(&cli.model).map_err(|e| anyhow!(e))?;
    let robot = cli.robot.clone().unwrap_or_else(|| model.name.clone());
    mprd_node::keys::check_fleet(&robot).map_err(|e| anyhow!("--robot: {e}"))?;
    let args = NodeArgs {
        zenoh_config: cli.zenoh_config.clone(),
        listen: cli.listen.clone(),
        connect: cli.connect.clone(),
        clock_offset_ms: cli.clock_offset_ms,
        clock_drift_ppm: cli.clock_drift_ppm,
    };
    let clock = args.clock().map_err(|e| anyhow!(e))?;
    if cli.check {
        println!("mprd-slave: robot '{robot}' ({} wheels) for fleet '{}' is valid", model.wheels.len(), cli.fleet);
        return Ok(());
    }
    let session = session::open(args.zenoh_config.as_deref(), &args.endpoints()).await?;
    let cfg = NodeConfig { fleet: cli.fleet.clone(), robot, role: Role::Slave, model, drive, clock, fleet_def: None };
    eprintln!("mprd-slave: robot '{}' of fleet '{}' ready", cfg.robot, cfg.fleet);
    runtime::run(session, cfg).await?;
    Ok(())
}

#[tokio::main]
async fn main() -> ExitCode {
    init_logging();
    match run(Cli::parse()).await {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mprd-slave: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
