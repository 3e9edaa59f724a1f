//! `mprd-host`: the operator's command line. Offline analysis of robot models and fleets
//! (`model`, `fleet`, `geometry`), commands to a running fleet, and whole simulated test drives
//! (`launch`).

#[macro_use]
mod out;
mod analysis;
mod coordinate;
mod fleet_cmd;
mod footprint;
mod geometry;
mod launch;
mod own_paths;
mod pki;
mod report;
mod ros;
mod scenario;
mod schemas;
mod settings_file;
mod svg;
mod teleop;
mod text;

use analysis::{analyse_fleet, analyse_model, AnalysisSettings};
use anyhow::{anyhow, Context, Result};
use clap::{Args, Parser, Subcommand};
use mprd_common::fleet::Fleet;
use mprd_common::geometry::table::CellsFile;
use mprd_common::subspace::DEFAULT_TOLERANCE;
use mprd_common::{RobotModel, Twist};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// mprd host: configure, analyse and command modular mobile robots.
#[derive(Debug, Parser)]
#[command(name = "mprd-host", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Show what one robot can do: wheel coordinates, J_q, C_q, motion spaces, Campion class.
    Model {
        /// Robot model definition (TOML).
        robot: PathBuf,
        /// Odometry from measured wheels: "β1,ω1;β2,ω2;…" (rad, rad/s; one pair per wheel, in
        /// the model's order), e.g. from a drive's log: the least-squares twist at p0 and the
        /// directions the wheels cannot observe.
        #[arg(long, value_name = "B1,W1;B2,W2;…", allow_hyphen_values = true)]
        measured: Option<String>,
        /// Print the robot's URDF instead (cells as hexagonal prisms, each wheel a steering and a
        /// drive joint named as in its joint states), e.g. for robot_state_publisher.
        #[arg(long, conflicts_with_all = ["measured", "json"])]
        urdf: bool,
        #[command(flatten)]
        common: AnalysisArgs,
    },
    /// Show what a formation can do and, with --command, how it executes one command.
    Fleet {
        /// Fleet definition (TOML).
        fleet: PathBuf,
        /// A formation command ξ_m = VX,VY,W at p0,m in Σ_R,m (m/s, m/s, rad/s).
        #[arg(long, value_name = "VX,VY,W", value_parser = parse_twist, allow_hyphen_values = true)]
        command: Option<Twist>,
        #[command(flatten)]
        common: AnalysisArgs,
    },
    /// Plan robots on their own paths (a settings file with coupled = false and a [[robot]] per
    /// robot): check every robot's path as the nodes would, give each a time scaling that keeps
    /// the footprints clearance_m apart, and print what every robot does (or refuse, naming
    /// both robots, the place and the time).
    Coordinate {
        /// Settings file (TOML) with coupled = false and a [[robot]] per robot.
        settings: PathBuf,
        /// The fleet (TOML): the robots' models and footprints.
        #[arg(long)]
        fleet: PathBuf,
        /// Print exactly one JSON document instead of the readable report.
        #[arg(long)]
        json: bool,
        /// Write the paths with time marks as an SVG here.
        #[arg(long, value_name = "OUT.svg")]
        svg: Option<PathBuf>,
    },
    /// Work out the robot's geometry from the cells' contact tables (SPEC §4) by running one
    /// agent per cell, and print every cell's view and the wheel coordinates.
    Geometry {
        /// Contact tables (TOML).
        cells: PathBuf,
        /// Print exactly one JSON document instead of the readable report.
        #[arg(long)]
        json: bool,
        /// Write the assembled robot model here (loadable by `mprd-host model`).
        #[arg(long, value_name = "OUT.toml")]
        emit_model: Option<PathBuf>,
        /// Run the agents over Zenoh (one session in this process) instead of in-memory channels.
        #[arg(long)]
        zenoh: bool,
        /// Zenoh configuration file (default: peer mode, multicast scouting off).
        #[arg(long, requires = "zenoh")]
        zenoh_config: Option<PathBuf>,
        /// Run the aggregating echo wave from the master cell instead of SPEC §4's flood: every
        /// cell learns p0 and the cockpit, only the master every position (for large robots:
        /// messages grow with the links, not with cells × links).
        #[arg(long, conflicts_with = "zenoh")]
        wave: bool,
    },
    /// Run a simulated test drive end to end: start the master and slave processes with
    /// simulated drives, run settings → init → reference → align → start, wait for the end,
    /// load the drive data, stop the nodes, write drive.csv, path.svg, steering.svg, speeds.svg
    /// and summary.json to DIR and print a summary.
    Launch {
        /// Scenario file (TOML), e.g. deploy/scenarios/drive2-pair.toml.
        scenario: PathBuf,
        /// Directory for the results.
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Override the scenario's tracking law: mprd or predecessor.
        #[arg(long, value_parser = ["mprd", "predecessor"])]
        tracking: Option<String>,
        /// `SCHED_FIFO` priority of every node's cycle thread (1–99; 0: normal scheduling; the
        /// nodes' default is 50), as `--rt-priority` of mprd-master and mprd-slave.
        #[arg(long, value_parser = clap::value_parser!(i32).range(0..=99))]
        rt_priority: Option<i32>,
        /// Serve the drive live to Foxglove while it runs (`mprd-host view`), on 127.0.0.1:PORT
        /// (default 8765).
        #[arg(long, value_name = "PORT", num_args = 0..=1, default_missing_value = "8765")]
        view: Option<u16>,
    },
    /// Drive a formation by hand: the keyboard (or a gamepad, or a script) sets ξ_m; the fleet
    /// must be driving with teleop settings (`teleop = {…}` in the settings file).
    Teleop(teleop::TeleopArgs),
    /// Every robot's state, clock offset and counters (via the master).
    Status {
        #[command(flatten)]
        fleet: fleet_cmd::FleetArgs,
        /// Print JSON.
        #[arg(long)]
        json: bool,
        /// Ask every node's status queryable directly instead of the master (prints JSON).
        #[arg(long)]
        direct: bool,
    },
    /// Save settings (cycle time, lookahead, trajectory) on every node.
    Settings {
        /// Settings file (TOML).
        file: PathBuf,
        #[command(flatten)]
        fleet: fleet_cmd::FleetArgs,
    },
    /// Parameterise the drives, lock the clocks, compute B_m.
    Init {
        #[command(flatten)]
        fleet: fleet_cmd::FleetArgs,
    },
    /// Reference every steering axis.
    Reference {
        #[command(flatten)]
        fleet: fleet_cmd::FleetArgs,
    },
    /// Pre-steer every wheel, time-triggered.
    Align {
        #[command(flatten)]
        fleet: fleet_cmd::FleetArgs,
    },
    /// Start the drive, time-triggered: all robots at one instant.
    Start {
        #[command(flatten)]
        fleet: fleet_cmd::FleetArgs,
    },
    /// Stop every motion.
    Stop {
        #[command(flatten)]
        fleet: fleet_cmd::FleetArgs,
    },
    /// Load the recorded drive data from the master.
    Data {
        #[command(flatten)]
        fleet: fleet_cmd::FleetArgs,
        /// Write the data as JSON to this file.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Read a drive the master recorded on disk (`drive-NNN.mprd` in its --data-dir), also after
    /// a crash: everything up to its last second.
    Recording {
        /// The recording file.
        file: PathBuf,
        /// Write the data as JSON to this file.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Print every sample of an mprd topic as a JSON line (like `ros2 topic echo`).
    Echo(EchoArgs),
    /// The fleet's certificates for a secured fleet (mutual TLS, access control by role).
    Pki {
        #[command(subcommand)]
        action: PkiAction,
    },
    /// Record a running fleet live into an MCAP file in ROS 2 types (ξ_m, odometry, plan, every
    /// robot's wheels, transforms), for Foxglove, PlotJuggler, `ros2 bag` and the mcap readers.
    Record(ros::record::RecordArgs),
    /// Be a ROS 2 node (rmw_zenoh's protocol, no ROS 2 needed): `<ns>/cmd_vel` drives the
    /// formation as teleop input; `<ns>/odom` and `/tf` show where it is.
    Ros2(ros::bridge::Ros2Args),
    /// Serve a live view of a running fleet to Foxglove (Foxglove WebSocket protocol, the
    /// channels and ROS 2 types of `drive.mcap`): Open connection → `ws://HOST:8765`.
    View(ros::view::ViewArgs),
    /// Write the JSON Schema of every message on the wire to DIR (`deploy/schemas`).
    Schemas {
        /// The directory.
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Compare with DIR instead of writing; fail if any schema differs.
        #[arg(long)]
        check: bool,
    },
    /// Print a shell's completion script for mprd-host, e.g.
    /// `mprd-host completions bash > /etc/bash_completion.d/mprd-host`.
    Completions {
        /// The shell.
        shell: clap_complete::Shell,
    },
    /// Write mprd-host's manual pages (mprd-host.1 and one per command) to DIR, e.g.
    /// `mprd-host man --out /usr/local/share/man/man1`.
    Man {
        /// The directory.
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
    },
    /// The fleet's topics, like `ros2 topic`: list, info, hz, echo.
    Topic {
        #[command(subcommand)]
        action: TopicAction,
    },
    /// Print the rate of an mprd topic once a second (like `ros2 topic hz`).
    Hz(HzArgs),
}

/// `mprd-host echo` and `topic echo`.
#[derive(Debug, Args)]
struct EchoArgs {
    /// Key expression, e.g. mprd/pair/xi or mprd/pair/state/*.
    key: String,
    #[command(flatten)]
    fleet: fleet_cmd::FleetArgs,
    /// Stop after this many samples (at least 1).
    #[arg(long)]
    count: Option<u64>,
    /// Stop after this many seconds.
    #[arg(long, allow_hyphen_values = true)]
    duration: Option<f64>,
}

/// `mprd-host hz` and `topic hz`.
#[derive(Debug, Args)]
struct HzArgs {
    /// Key expression.
    key: String,
    #[command(flatten)]
    fleet: fleet_cmd::FleetArgs,
    /// Seconds to measure (a whole number, at least 1).
    #[arg(long, default_value_t = 5, allow_hyphen_values = true, value_parser = fleet_cmd::whole_seconds)]
    seconds: u64,
}

/// `mprd-host topic …`.
#[derive(Debug, Subcommand)]
enum TopicAction {
    /// Every key of the fleet that publishes, with its encoding (the mprd type) and rate.
    List {
        #[command(flatten)]
        fleet: fleet_cmd::FleetArgs,
        /// Seconds to listen (a whole number, at least 1).
        #[arg(long, default_value_t = 2, allow_hyphen_values = true, value_parser = fleet_cmd::whole_seconds)]
        seconds: u64,
    },
    /// Each key matching KEY: encoding, samples, rate, mean size.
    Info {
        /// Key expression, e.g. mprd/pair/state/*.
        key: String,
        #[command(flatten)]
        fleet: fleet_cmd::FleetArgs,
        /// Seconds to listen (a whole number, at least 1).
        #[arg(long, default_value_t = 2, allow_hyphen_values = true, value_parser = fleet_cmd::whole_seconds)]
        seconds: u64,
    },
    /// The rate of KEY once a second (as `mprd-host hz`).
    Hz(HzArgs),
    /// Every sample of KEY as a JSON line (as `mprd-host echo`).
    Echo(EchoArgs),
}

/// `mprd-host pki …`.
#[derive(Debug, Subcommand)]
enum PkiAction {
    /// Create the fleet's certificate authority in DIR (ca.pem, and ca.key: keep it safe).
    Init {
        /// The PKI directory.
        dir: PathBuf,
        /// The fleet the CA is for.
        #[arg(long)]
        fleet: String,
    },
    /// Issue DIR/NAME.pem and DIR/NAME.key: a certificate for robot or operator NAME in ROLE.
    Issue {
        /// The PKI directory (holding the CA).
        dir: PathBuf,
        /// The holder: the robot's name for master and slave, any name for an operator.
        name: String,
        /// master, slave or host.
        #[arg(long, value_parser = parse_role)]
        role: mprd_node::secure::Role,
    },
    /// Revoke NAME's certificate: NAME goes on DIR/roster.toml's revoked list, and every node
    /// refuses it once that roster reaches it (copy it to every machine, restart the nodes).
    Revoke {
        /// The PKI directory (holding the CA).
        dir: PathBuf,
        /// The holder whose certificate is revoked.
        name: String,
    },
    /// Print the Zenoh json5 configuration that `--tls DIR/NAME` amounts to (absolute paths).
    Config {
        /// The PKI directory.
        dir: PathBuf,
        /// The holder.
        name: String,
        /// Endpoint to listen on (repeatable), e.g. quic/0.0.0.0:7447.
        #[arg(long)]
        listen: Vec<String>,
        /// Endpoint to connect to (repeatable), e.g. quic/10.0.0.1:7447.
        #[arg(long)]
        connect: Vec<String>,
        /// The fleet definition (a master's rules name every robot of the fleet).
        #[arg(long, value_name = "FLEET.toml")]
        fleet_file: Option<PathBuf>,
    },
}

fn parse_role(s: &str) -> Result<mprd_node::secure::Role, String> {
    mprd_node::secure::Role::parse(s)
}

fn pki(action: PkiAction) -> Result<()> {
    match action {
        PkiAction::Init { dir, fleet } => {
            for p in pki::init(&dir, &fleet)? {
                outln!("wrote {}", p.display());
            }
            outln!(
                "keep {} on this machine only; issue certificates with `mprd-host pki issue`",
                dir.join("ca.key").display()
            );
        }
        PkiAction::Issue { dir, name, role } => {
            for p in pki::issue(&dir, &name, role)? {
                outln!("wrote {}", p.display());
            }
            outln!(
                "copy ca.pem, roster.toml, {name}.pem and {name}.key to one directory DIR on {name}'s machine; \
                 pass --tls DIR/{name}"
            );
            if role == mprd_node::secure::Role::Host {
                outln!(
                    "the nodes admit operator {name} once this roster.toml reaches them (copy it, restart the nodes)"
                );
            }
        }
        PkiAction::Revoke { dir, name } => {
            let roster = pki::revoke(&dir, &name)?;
            outln!("revoked '{name}' in {}", roster.display());
            outln!(
                "copy it to every machine of the fleet (beside ca.pem) and restart the nodes: each refuses '{name}' \
                 from its start on"
            );
        }
        PkiAction::Config { dir, name, listen, connect, fleet_file } => {
            let robots = match fleet_file {
                Some(p) => mprd_node::files::load_fleet(&p)
                    .map_err(|e| anyhow!(e))?
                    .robots
                    .iter()
                    .map(|r| r.name.clone())
                    .collect(),
                None => Vec::new(),
            };
            out!("{}", pki::config(&dir, &name, &listen, &connect, &robots)?);
        }
    }
    Ok(())
}

fn block_on<T>(f: impl std::future::Future<Output = Result<T>>) -> Result<T> {
    tokio::runtime::Builder::new_multi_thread().enable_all().build()?.block_on(f)
}

#[derive(Debug, Args)]
struct AnalysisArgs {
    /// Print exactly one JSON document instead of the readable report.
    #[arg(long)]
    json: bool,
    /// Relative rank tolerance for motion spaces and feasibility.
    #[arg(long, default_value_t = DEFAULT_TOLERANCE, value_parser = parse_positive)]
    tolerance: f64,
    /// Characteristic length (m) that weights rotation when a command is projected onto B.
    #[arg(long, default_value_t = 0.5, value_parser = parse_positive)]
    length: f64,
}

fn parse_positive(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        Ok(v) => Err(format!("must be a positive finite number, got {v}")),
        Err(e) => Err(format!("'{s}' is not a number: {e}")),
    }
}

fn parse_twist(s: &str) -> Result<Twist, String> {
    let parts: Vec<&str> = s.split(',').collect();
    if parts.len() != 3 {
        return Err(format!("expected three comma-separated numbers VX,VY,W, got '{s}'"));
    }
    let mut v = [0.0; 3];
    for (slot, (name, part)) in v.iter_mut().zip(["VX", "VY", "W"].iter().zip(&parts)) {
        *slot = part.trim().parse::<f64>().map_err(|e| format!("{name} '{}' is not a number: {e}", part.trim()))?;
        if !slot.is_finite() {
            return Err(format!("{name} must be finite, got {}", part.trim()));
        }
    }
    Ok(Twist::new(v[0], v[1], v[2]))
}

fn read(path: &Path) -> Result<String> {
    mprd_node::files::read_text(path).map_err(|e| anyhow!(e))
}

fn load_model(path: &Path) -> Result<RobotModel> {
    mprd_node::files::load_model(path).map_err(|e| anyhow!(e))
}

fn load_fleet(path: &Path) -> Result<Fleet> {
    mprd_node::files::load_fleet(path).map_err(|e| anyhow!(e))
}

/// A drive's data in a line per event, and as JSON to `out`.
fn print_drive_data(what: &str, data: &mprd_common::messages::DriveData, out: Option<&Path>) -> Result<()> {
    outln!(
        "{what}: {} cycles of {} robots ({} ms cycle), {} events",
        data.cycles.len(),
        data.robots.len(),
        data.cycle_us as f64 / 1000.0,
        data.events.len()
    );
    for e in &data.events {
        outln!("  event: {e}");
    }
    if let Some(out) = out {
        std::fs::write(out, serde_json::to_string(data)?).with_context(|| format!("cannot write {}", out.display()))?;
        outln!("written to {}", out.display());
    }
    Ok(())
}

fn settings(args: &AnalysisArgs) -> AnalysisSettings {
    AnalysisSettings { tolerance: args.tolerance, characteristic_length: args.length }
}

fn print_json(value: &impl serde::Serialize) -> Result<()> {
    outln!("{}", serde_json::to_string_pretty(value)?);
    Ok(())
}

fn run(cli: Cli) -> Result<()> {
    use mprd_common::messages::Command as C;
    match cli.command {
        Command::Launch { scenario, out, tracking, rt_priority, view } => {
            let options = launch::LaunchOptions { tracking, rt_priority, view };
            block_on(launch::launch(&scenario, &out, &options)).map(|_| ())
        }
        Command::Teleop(args) => block_on(teleop::teleop(&args)),
        Command::Record(args) => block_on(ros::record::record_live(&args)),
        Command::Ros2(args) => block_on(ros::bridge::run(&args)),
        Command::View(args) => block_on(ros::view::run(&args)),
        Command::Schemas { out, check } => schemas::write(&out, check),
        Command::Completions { shell } => {
            let mut cli = <Cli as clap::CommandFactory>::command();
            clap_complete::generate(shell, &mut cli, "mprd-host", &mut std::io::stdout());
            Ok(())
        }
        Command::Man { out } => {
            std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
            clap_mangen::generate_to(<Cli as clap::CommandFactory>::command(), &out)
                .with_context(|| format!("cannot write the manual pages to {}", out.display()))?;
            outln!("manual pages written to {}", out.display());
            Ok(())
        }
        Command::Pki { action } => pki(action),
        Command::Status { fleet, direct: true, .. } => block_on(fleet_cmd::status_direct(&fleet)).map(|_| ()),
        Command::Status { fleet, json, direct: false } => block_on(fleet_cmd::status(&fleet, json)).map(|_| ()),
        Command::Settings { file, fleet } => {
            let settings = settings_file::load_settings(&file)?;
            block_on(fleet_cmd::command(&fleet, C::Settings { settings, pose: [0.0; 3] }))
        }
        Command::Init { fleet } => block_on(fleet_cmd::command(&fleet, C::Init)),
        Command::Reference { fleet } => block_on(fleet_cmd::command(&fleet, C::Reference)),
        Command::Align { fleet } => block_on(fleet_cmd::command(&fleet, C::Align { at_us: 0 })),
        Command::Start { fleet } => block_on(fleet_cmd::command(&fleet, C::Start { at_us: 0 })),
        Command::Stop { fleet } => block_on(fleet_cmd::command(&fleet, C::Stop)),
        Command::Data { fleet, out } => {
            let data = block_on(fleet_cmd::data(&fleet))?;
            print_drive_data(&format!("fleet '{}'", fleet.fleet), &data, out.as_deref())
        }
        Command::Recording { file, out } => {
            let data = mprd_node::runtime::drive_log::read(&file).map_err(|e| anyhow!(e))?;
            print_drive_data(&file.display().to_string(), &data, out.as_deref())
        }
        Command::Echo(a) | Command::Topic { action: TopicAction::Echo(a) } => {
            block_on(fleet_cmd::echo(&a.fleet, &a.key, a.count, a.duration))
        }
        Command::Hz(a) | Command::Topic { action: TopicAction::Hz(a) } => {
            block_on(fleet_cmd::hz(&a.fleet, &a.key, a.seconds))
        }
        Command::Topic { action: TopicAction::List { fleet, seconds } } => {
            block_on(fleet_cmd::topic_list(&fleet, seconds))
        }
        Command::Topic { action: TopicAction::Info { key, fleet, seconds } } => {
            block_on(fleet_cmd::topic_info(&fleet, &key, seconds))
        }
        Command::Coordinate { settings, fleet, json, svg } => {
            let (report, lanes, schedule) = coordinate::plan(&settings, &load_fleet(&fleet)?)?;
            if let Some(out) = svg {
                std::fs::write(&out, coordinate::svg(&lanes, &schedule))
                    .with_context(|| format!("cannot write {}", out.display()))?;
            }
            if json {
                print_json(&report)
            } else {
                out!("{}", coordinate::text(&report));
                Ok(())
            }
        }
        Command::Geometry { cells, json, emit_model, zenoh, zenoh_config, wave } => {
            let text = read(&cells)?;
            let file = CellsFile::from_toml_str(&text, &cells.display().to_string()).map_err(|e| anyhow!(e))?;
            let transport = match (zenoh, wave) {
                (true, _) => geometry::Transport::Zenoh(zenoh_config.as_deref()),
                (false, false) => geometry::Transport::Memory,
                (false, true) => geometry::Transport::Wave,
            };
            let outcome = geometry::run(&file, transport)?;
            if let Some(out) = emit_model {
                std::fs::write(&out, outcome.model.to_toml())
                    .with_context(|| format!("cannot write {}", out.display()))?;
            }
            if json {
                print_json(&geometry::json(&outcome, &file, transport))
            } else {
                out!("{}", geometry::text(&outcome, &file, transport));
                Ok(())
            }
        }
        Command::Model { robot, measured, urdf, common } => {
            let model = load_model(&robot)?;
            if urdf {
                out!("{}", mprd_common::urdf::urdf(&model, &[]));
                return Ok(());
            }
            let mut report = analyse_model(&model, &settings(&common));
            if let Some(text) = measured {
                let m = analysis::parse_measured(&text, &model).map_err(|e| anyhow!(e))?;
                report.measured = Some(analysis::odometry(&model, &m).map_err(|e| anyhow!(e))?);
            }
            if common.json {
                print_json(&report)
            } else {
                out!("{}", text::model(&report));
                Ok(())
            }
        }
        Command::Fleet { fleet, command, common } => {
            let report = analyse_fleet(&load_fleet(&fleet)?, command, &settings(&common));
            if common.json {
                print_json(&report)
            } else {
                out!("{}", text::fleet(&report));
                Ok(())
            }
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // Logs to stderr (`RUST_LOG`, default warnings), plain text unless stderr is a terminal.
    let _log = mprd_node::cli::init_logging();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mprd-host: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
