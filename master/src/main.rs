//! `mprd-master`: the master node (SPEC §2): drives its own robot (the fleet's first), leads the
//! formation, serves the master clock, streams ξ_m and records the drive data.

use anyhow::{anyhow, Result};
use clap::Parser;
use mprd_common::messages::Role;
use mprd_node::cli::NodeArgs;
use mprd_node::robot::DriveSpec;
use mprd_node::runtime::{self, NodeConfig};
use mprd_node::session;
use std::path::PathBuf;
use std::process::ExitCode;

/// mprd master node: drives its own robot and leads the formation.
#[derive(Debug, Parser)]
#[command(name = "mprd-master", version, about)]
struct Cli {
    /// Fleet definition (TOML); the first robot is the master's own.
    #[arg(long)]
    fleet: PathBuf,
    /// Where every drive is recorded (`drive-NNN.mprd`, streamed, synced every second; read it
    /// with `mprd-host data --file`). Default: runs/<fleet>/<UTC start time>/.
    #[arg(long, value_name = "DIR")]
    data_dir: Option<PathBuf>,
    #[command(flatten)]
    node: NodeArgs,
}

async fn run(cli: Cli) -> Result<()> {
    let drive =
        DriveSpec::parse(&cli.node.drive).and_then(|d| d.with_faults(&cli.node.sim_fault)).map_err(|e| anyhow!(e))?;
    let fleet = mprd_node::files::load_fleet(&cli.fleet).map_err(|e| anyhow!(e))?;
    let args = &cli.node;
    let clock = args.clock().map_err(|e| anyhow!(e))?;
    let impairment = args.impairment().map_err(|e| anyhow!(e))?;
    let can_log = args.can_log().map_err(|e| anyhow!(e))?;
    let own = fleet.robots[0].clone();
    let data_dir = cli.data_dir.clone().unwrap_or_else(|| runtime::drive_log::default_dir(&fleet.name));
    // Everything a start checks, short of connecting: the credentials against the role and
    // fleet, every endpoint against what the security allows, and the data directory.
    let robots: Vec<String> = fleet.robots.iter().map(|r| r.name.clone()).collect();
    let security = args.security(&fleet.name, Role::Master, &own.name, &robots).map_err(|e| anyhow!(e))?;
    session::node_config(args.zenoh_config.as_deref(), &args.endpoints(), &security)?;
    if data_dir.exists() && !data_dir.is_dir() {
        return Err(anyhow!("--data-dir {}: exists and is not a directory", data_dir.display()));
    }
    if cli.node.check {
        println!(
            "mprd-master: fleet '{}' with {} robots is valid; own robot '{}'",
            fleet.name,
            fleet.robots.len(),
            own.name
        );
        return Ok(());
    }
    eprintln!("mprd-master: recording every drive to {}", data_dir.display());
    let session = session::open_secured(args.zenoh_config.as_deref(), &args.endpoints(), &security).await?;
    let cfg = NodeConfig {
        fleet: fleet.name.clone(),
        robot: own.name.clone(),
        role: Role::Master,
        model: own.model.clone(),
        drive,
        clock,
        fleet_def: Some(fleet),
        impairment,
        rt_priority: args.rt_priority,
        json_mirror: args.json_mirror,
        data_dir: Some(data_dir.clone()),
        can_log,
    };
    eprintln!("mprd-master: robot '{}' of fleet '{}' ready", cfg.robot, cfg.fleet);
    runtime::run(session, cfg).await?;
    Ok(())
}

fn main() -> ExitCode {
    mprd_node::cli::node_main("mprd-master", || run(Cli::parse()))
}
