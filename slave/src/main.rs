//! `mprd-slave`: a slave node (SPEC §2): follows the master's clock and ξ_m stream and drives its
//! own robot.

use anyhow::{anyhow, Result};
use clap::Parser;
use mprd_common::messages::Role;
use mprd_node::cli::NodeArgs;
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
    #[arg(long, required_unless_present = "cells", conflicts_with = "cells")]
    model: Option<PathBuf>,
    /// The robot's contact tables (TOML): the model is worked out from them (SPEC §4).
    #[arg(long)]
    cells: Option<PathBuf>,
    /// The robot's name in the fleet (default: the model's name).
    #[arg(long)]
    robot: Option<String>,
    /// Fleet name (the key space prefix `mprd/<fleet>/`).
    #[arg(long)]
    fleet: String,
    #[command(flatten)]
    node: NodeArgs,
}

async fn run(cli: Cli) -> Result<()> {
    let drive =
        DriveSpec::parse(&cli.node.drive).and_then(|d| d.with_faults(&cli.node.sim_fault)).map_err(|e| anyhow!(e))?;
    mprd_node::keys::check_fleet(&cli.fleet).map_err(|e| anyhow!("--fleet: {e}"))?;
    let model = match (&cli.model, &cli.cells) {
        (Some(path), _) => mprd_node::files::load_model(path).map_err(|e| anyhow!(e))?,
        (None, Some(path)) => {
            let text = mprd_node::files::read_text(path).map_err(|e| anyhow!(e))?;
            let file = mprd_common::geometry::table::CellsFile::from_toml_str(&text, &path.display().to_string())
                .map_err(|e| anyhow!(e))?;
            // The cells' geometry protocol (SPEC §4) finds the model, as the master's does from
            // the same tables in the fleet.
            mprd_common::geometry::agent::model_of(&file).map_err(|e| anyhow!("{}: {e}", path.display()))?
        }
        (None, None) => return Err(anyhow!("give --model or --cells")),
    };
    let robot = cli.robot.clone().unwrap_or_else(|| model.name.clone());
    mprd_node::keys::check_robot(&robot).map_err(|e| anyhow!("--robot: {e}"))?;
    let args = &cli.node;
    let clock = args.clock().map_err(|e| anyhow!(e))?;
    let impairment = args.impairment().map_err(|e| anyhow!(e))?;
    let can_log = args.can_log().map_err(|e| anyhow!(e))?;
    // Everything a start checks, short of connecting: the credentials against the role, fleet
    // and robot, and every endpoint against what the security allows.
    let security = args.security(&cli.fleet, Role::Slave, &robot, &[]).map_err(|e| anyhow!(e))?;
    session::node_config(args.zenoh_config.as_deref(), &args.endpoints(), &security)?;
    if cli.node.check {
        println!("mprd-slave: robot '{robot}' ({} wheels) for fleet '{}' is valid", model.wheels.len(), cli.fleet);
        return Ok(());
    }
    let session = session::open_secured(args.zenoh_config.as_deref(), &args.endpoints(), &security).await?;
    let cfg = NodeConfig {
        fleet: cli.fleet.clone(),
        robot,
        role: Role::Slave,
        model,
        drive,
        clock,
        fleet_def: None,
        impairment,
        rt_priority: args.rt_priority,
        json_mirror: args.json_mirror,
        data_dir: None,
        can_log,
    };
    eprintln!("mprd-slave: robot '{}' of fleet '{}' ready", cfg.robot, cfg.fleet);
    runtime::run(session, cfg).await?;
    Ok(())
}

fn main() -> ExitCode {
    mprd_node::cli::node_main("mprd-slave", || run(Cli::parse()))
}
