//! `mprd-slave`: a slave node (SPEC §2). This version parses and validates its arguments and
//! its robot model; the Zenoh runtime comes with the distributed-runtime issue.

use anyhow::{anyhow, Context, Result};
use clap::Parser;
use mprd_common::RobotModel;
use std::path::PathBuf;
use std::process::ExitCode;

/// mprd slave node: drives one robot of a formation.
#[derive(Debug, Parser)]
#[command(name = "mprd-slave", version, about)]
struct Cli {
    /// Robot model definition (TOML).
    #[arg(long)]
    model: PathBuf,
    /// Fleet name (the key space prefix `mprd/<fleet>/`).
    #[arg(long)]
    fleet: String,
    /// Zenoh configuration file.
    #[arg(long)]
    zenoh_config: Option<PathBuf>,
    /// Drive backend: `sim` (simulated drives) or `socketcan:IFACE`.
    #[arg(long, default_value = "sim")]
    drive: String,
}

fn run(cli: &Cli) -> Result<()> {
    match cli.drive.split_once(':') {
        None if cli.drive == "sim" => {}
        Some(("socketcan", iface)) if !iface.is_empty() => {}
        _ => return Err(anyhow!("--drive '{}': expected 'sim' or 'socketcan:IFACE'", cli.drive)),
    }
    if cli.fleet.is_empty() || cli.fleet.contains(['/', '*', '$', '?', '#']) {
        return Err(anyhow!("--fleet '{}' must be a non-empty name without / * $ ? #", cli.fleet));
    }
    let text = std::fs::read_to_string(&cli.model).with_context(|| format!("cannot read {}", cli.model.display()))?;
    let model = RobotModel::from_toml_str(&text, &cli.model.display().to_string()).map_err(|e| anyhow!(e))?;
    println!(
        "mprd-slave: robot '{}' ({} wheels) for fleet '{}' is valid; the networked runtime is not built yet",
        model.name,
        model.wheels.len(),
        cli.fleet
    );
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mprd-slave: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
