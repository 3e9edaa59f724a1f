//! `mprd-master`: the master node (SPEC §2). This version parses and validates its arguments and
//! the fleet definition; the Zenoh runtime comes with the distributed-runtime issue.

use anyhow::{anyhow, Context, Result};
use clap::Parser;
use mprd_common::fleet::Fleet;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// mprd master node: drives its own robot and leads the formation.
#[derive(Debug, Parser)]
#[command(name = "mprd-master", version, about)]
struct Cli {
    /// Fleet definition (TOML); the first robot is the master's own.
    #[arg(long)]
    fleet: PathBuf,
    /// Zenoh configuration file.
    #[arg(long)]
    zenoh_config: Option<PathBuf>,
    /// Drive backend: `sim` (simulated drives) or `socketcan:IFACE`.
    #[arg(long, default_value = "sim")]
    drive: String,
}

fn check_drive(spec: &str) -> Result<()> {
    match spec.split_once(':') {
        None if spec == "sim" => Ok(()),
        Some(("socketcan", iface)) if !iface.is_empty() => Ok(()),
        _ => Err(anyhow!("--drive '{spec}': expected 'sim' or 'socketcan:IFACE'")),
    }
}

fn run(cli: &Cli) -> Result<()> {
    check_drive(&cli.drive)?;
    let text = std::fs::read_to_string(&cli.fleet).with_context(|| format!("cannot read {}", cli.fleet.display()))?;
    let dir = cli.fleet.parent().map(Path::to_path_buf).unwrap_or_default();
    let mut loader = |rel: &str| -> Result<(String, String), String> {
        let p = dir.join(rel);
        std::fs::read_to_string(&p).map(|t| (t, p.display().to_string())).map_err(|e| format!("{}: {e}", p.display()))
    };
    let fleet = Fleet::from_toml_str(&text, &cli.fleet.display().to_string(), &mut loader).map_err(|e| anyhow!(e))?;
    println!(
        "mprd-master: fleet '{}' with {} robots is valid; the networked runtime is not built yet",
        fleet.name,
        fleet.robots.len()
    );
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mprd-master: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
