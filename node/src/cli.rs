//! Command-line options shared by the node binaries.

use crate::clock::NodeClock;
use crate::impair::Impairment;
use crate::secure;
use crate::session::{Endpoints, Security};

/// Zenoh, drive and clock options common to every node (flattened into each binary's CLI).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct NodeArgs {
    /// Zenoh configuration file (default: a peer if the node listens, else a client of the node
    /// or router it connects to; multicast scouting off).
    #[arg(long)]
    pub zenoh_config: Option<std::path::PathBuf>,
    /// Zenoh endpoint to listen on (repeatable), e.g. tcp/127.0.0.1:7447.
    #[arg(long)]
    pub listen: Vec<String>,
    /// Zenoh endpoint to connect to (repeatable).
    #[arg(long)]
    pub connect: Vec<String>,
    /// Drive backend: `sim` (simulated drives), `socketcan:IFACE`, or
    /// `socketcand:HOST:PORT:CHANNEL` (a bus on a socketcand server such as `mprd-can-hub`).
    #[arg(long, default_value = "sim")]
    pub drive: String,
    /// Injected offset of this node's clock (ms), for simulation.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub clock_offset_ms: f64,
    /// Injected drift of this node's clock (ppm), for simulation.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub clock_drift_ppm: f64,
    /// Simulated network: delay (ms) added to every real-time message this node receives.
    #[arg(long, default_value_t = 0.0)]
    pub sim_delay_ms: f64,
    /// Simulated network: extra delay, uniform in [0, J] ms.
    #[arg(long, default_value_t = 0.0)]
    pub sim_jitter_ms: f64,
    /// Simulated network: probability that a received real-time message is lost.
    #[arg(long, default_value_t = 0.0)]
    pub sim_loss: f64,
    /// Simulated drive fault `WHEEL:AT_S:KIND` (repeatable): at AT_S seconds after the drive's
    /// start, wheel WHEEL's steering blocks (`steer_blocked`), its wheel axis locks
    /// (`wheel_blocked`) or both amplifiers go off (`free`). Simulated drives only.
    #[arg(long = "sim-fault", value_name = "WHEEL:AT_S:KIND")]
    pub sim_fault: Vec<String>,
    /// Seed of the simulated network's random draws.
    #[arg(long, default_value_t = 1)]
    pub sim_seed: u64,
    /// `SCHED_FIFO` priority of the cycle thread (1–99; 0: normal scheduling). Where real-time
    /// scheduling or locking memory is not permitted, the node warns once and runs normally.
    #[arg(long, default_value_t = 50, value_parser = clap::value_parser!(i32).range(0..=99))]
    pub rt_priority: i32,
    /// Secure the node: `DIR/NAME` names its certificate `DIR/NAME.pem`, key `DIR/NAME.key`, the
    /// fleet's CA `DIR/ca.pem` and roster `DIR/roster.toml` (from `mprd-host pki`; DIR is any
    /// directory, relative to where the node starts, or absolute). Endpoints must then be
    /// `quic/HOST:PORT`; Zenoh refuses peers without a certificate of the fleet's CA, revoked
    /// names, and what each role may not send.
    #[arg(long, value_name = "DIR/NAME")]
    pub tls: Option<String>,
    /// Allow plain TCP endpoints beyond loopback (unauthenticated: only on a network you trust).
    #[arg(long)]
    pub allow_plain_tcp: bool,
    /// Also publish every topic as JSON (`application/json`) under `mprd/<fleet>/json/<suffix>`
    /// (e.g. `mprd/trio/json/xi`), for Zenoh tools and zenohd's REST plugin.
    #[arg(long)]
    pub json_mirror: bool,
    /// Write the drives' CAN traffic, every frame sent and received, to FILE in can-utils'
    /// `candump -l` format, time-stamped in master time (created or truncated at start; python-can,
    /// SavvyCAN and cantools read it).
    #[arg(long, value_name = "FILE")]
    pub can_log: Option<std::path::PathBuf>,
    /// Only check the arguments and the definitions, then exit.
    #[arg(long)]
    pub check: bool,
}

impl NodeArgs {
    /// How the session of robot `robot` in `fleet` is secured: with `--tls`, its credentials
    /// (checked to be for this role, fleet and robot) and the access-control rules of its role
    /// (`slaves`: the fleet's robots, known to the master).
    pub fn security(
        &self,
        fleet: &str,
        role: mprd_common::messages::Role,
        robot: &str,
        slaves: &[String],
    ) -> Result<Security, String> {
        let role = match role {
            mprd_common::messages::Role::Master => secure::Role::Master,
            mprd_common::messages::Role::Slave => secure::Role::Slave,
        };
        Security::from_flags(self.tls.as_deref(), self.allow_plain_tcp, fleet, role, Some(robot), slaves)
            .map_err(|e| e.to_string())
    }

    /// The endpoints.
    pub fn endpoints(&self) -> Endpoints {
        Endpoints { listen: self.listen.clone(), connect: self.connect.clone() }
    }

    /// The injected network impairment, checked.
    pub fn impairment(&self) -> Result<Impairment, String> {
        let i = Impairment {
            delay_ms: self.sim_delay_ms,
            jitter_ms: self.sim_jitter_ms,
            loss: self.sim_loss,
            seed: self.sim_seed,
        };
        i.check().map_err(|e| format!("--sim-*: {e}"))?;
        Ok(i)
    }

    /// `--can-log`, checked as a start would use it short of creating the file: its directory
    /// exists and it is not a directory itself.
    pub fn can_log(&self) -> Result<Option<std::path::PathBuf>, String> {
        let Some(path) = &self.can_log else { return Ok(None) };
        if path.is_dir() {
            return Err(format!("--can-log {}: is a directory; give a file", path.display()));
        }
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => std::path::Path::new("."),
        };
        if !dir.is_dir() {
            return Err(format!("--can-log {}: no directory {}", path.display(), dir.display()));
        }
        Ok(Some(path.clone()))
    }

    /// The node clock, after checking the injected values.
    pub fn clock(&self) -> Result<NodeClock, String> {
        if !self.clock_offset_ms.is_finite() || self.clock_offset_ms.abs() > 3_600_000.0 {
            return Err(format!("--clock-offset-ms {:e} must be finite and within an hour", self.clock_offset_ms));
        }
        if !self.clock_drift_ppm.is_finite() || self.clock_drift_ppm.abs() > 1000.0 {
            return Err(format!("--clock-drift-ppm {:e} must be within ±1000", self.clock_drift_ppm));
        }
        Ok(NodeClock::new(self.clock_offset_ms, self.clock_drift_ppm))
    }
}

/// Keeps the node's log writer running; dropping it writes out what is queued. Hold it for the
/// life of `main`.
#[must_use = "logs are written only while the guard lives"]
pub struct LogGuard(#[allow(dead_code)] tracing_appender::non_blocking::WorkerGuard);

/// The `main` of node binary `name` (`mprd-master`, `mprd-slave`): renices the process's first
/// thread to [`crate::realtime::NODE_NICE`] before any other thread exists (so that every thread
/// inherits it and the cycle thread then goes to `SCHED_FIFO`; where not permitted the node runs
/// at normal priority), starts logging and the tokio runtime, runs `run` on it, and turns its
/// error into one line on stderr and a failing exit code.
pub fn node_main<E, F>(name: &str, run: impl FnOnce() -> F) -> std::process::ExitCode
where
    E: std::fmt::Display,
    F: std::future::Future<Output = Result<(), E>>,
{
    let niced = crate::realtime::renice_thread(crate::realtime::NODE_NICE);
    let _logs = init_logging();
    if let Err(why) = niced {
        tracing::debug!("{why}: the network threads run at normal priority");
    }
    let runtime = match tokio::runtime::Builder::new_multi_thread().enable_all().build() {
        Ok(r) => r,
        Err(e) => {
            eprintln!("{name}: error: cannot start the async runtime: {e}");
            return std::process::ExitCode::FAILURE;
        }
    };
    match runtime.block_on(run()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{name}: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// Sets up logging to stderr (`RUST_LOG` selects the level; warnings by default), plain text
/// unless stderr is a terminal.
///
/// Lines are written by a thread of their own: a thread that logs (the real-time cycle thread
/// among them) only queues the line and never waits on the file or pipe behind stderr, which can
/// block for tens of milliseconds (a disk writing back, a reader that stopped reading). When the
/// queue is full, lines are dropped, and the count of dropped lines is written once there is room.
pub fn init_logging() -> LogGuard {
    use std::io::IsTerminal;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn,zenoh=error"));
    let ansi = std::io::stderr().is_terminal();
    let (writer, guard) = tracing_appender::non_blocking::NonBlockingBuilder::default()
        .lossy(true)
        .buffered_lines_limit(LOG_QUEUE_LINES)
        .finish(std::io::stderr());
    use tracing_subscriber::layer::SubscriberExt;
    use tracing_subscriber::util::SubscriberInitExt;
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(ansi)
        .with_writer(writer)
        .finish()
        .with(ForeignLinesLimit::default())
        .try_init();
    LogGuard(guard)
}

/// Lines of other crates (Zenoh, QUIC, TLS) that one place may write per [`crate::quiet::INTERVAL`]:
/// a peer refused again and again (a TLS handshake without the fleet's certificate, every few
/// milliseconds) writes a few lines, then a count, instead of one line each. mprd's own lines
/// are limited where they are written ([`crate::quiet::RateLimited`]).
const FOREIGN_LINES_PER_INTERVAL: u32 = 3;

/// The layer that applies [`FOREIGN_LINES_PER_INTERVAL`] to every place outside mprd's crates.
#[derive(Default)]
struct ForeignLinesLimit {
    /// Per place (its metadata's address): the interval's start, lines written, lines left out.
    places: std::sync::Mutex<std::collections::HashMap<usize, (std::time::Instant, u32, u64)>>,
}

/// At most this many places are tracked (a new place beyond it is written, not tracked).
const FOREIGN_PLACES: usize = 1024;

impl<S: tracing::Subscriber> tracing_subscriber::Layer<S> for ForeignLinesLimit {
    fn event_enabled(&self, event: &tracing::Event<'_>, _: tracing_subscriber::layer::Context<'_, S>) -> bool {
        let meta = event.metadata();
        if meta.target().starts_with("mprd") {
            return true;
        }
        let place = meta as *const _ as usize;
        let now = std::time::Instant::now();
        let left_out = {
            let Ok(mut places) = self.places.lock() else { return true };
            if places.len() >= FOREIGN_PLACES && !places.contains_key(&place) {
                return true;
            }
            let entry = places.entry(place).or_insert((now, 0, 0));
            if now.duration_since(entry.0) >= crate::quiet::INTERVAL {
                let left_out = entry.2;
                *entry = (now, 1, 0);
                left_out
            } else if entry.1 < FOREIGN_LINES_PER_INTERVAL {
                entry.1 += 1;
                0
            } else {
                entry.2 += 1;
                return false;
            }
        };
        if left_out > 0 {
            tracing::warn!(
                target: "mprd_node::quiet",
                "{left_out} more lines of {} ({}) were left out in the last {} s",
                meta.target(),
                meta.file().unwrap_or("?"),
                crate::quiet::INTERVAL.as_secs()
            );
        }
        true
    }
}

/// Log lines queued for the writer thread at most.
const LOG_QUEUE_LINES: usize = 4096;

/// Waits for SIGTERM (what `systemctl stop` sends) or SIGINT (ctrl-c): how every mprd process
/// is told to end.
pub async fn shutdown_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = term.recv() => {},
                    _ = tokio::signal::ctrl_c() => {},
                }
            }
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}
