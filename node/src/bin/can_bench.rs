//! `mprd-can-bench`: what the CAN transports cost, side by side in one run.
//!
//! 1. **Frame latency**: 8-byte frames, one per millisecond, from one bus endpoint to another,
//!    from the sender's `send` call to the receiver's wake-up with the frame, on the in-process
//!    virtual bus and through `mprd-can-hub` (socketcand over loopback TCP, another process).
//!    Both run the bus at 1 Mbit/s (a frame's bit time is 111 µs here); the virtual bus's own
//!    timeline runs up to 1 ms ahead of real time, so in process a frame can arrive sooner.
//! 2. **The shortest T_d**: the pair drive (`deploy/scenarios/ci/drive2-pair.toml`, without its
//!    simulated network delay, so that only the drives' transport differs) through
//!    `mprd-host launch` at decreasing cycle times, with the drives in the nodes' processes and
//!    in processes of their own (`drives = "process"`): late and missing commands and table
//!    underruns of each run, and the shortest T_d with none.
//!
//! ```sh
//! cargo build --release && target/release/mprd-can-bench [--frames N] [--cycles-ms 20,10,8,6,4.8,4] [--no-drives]
//! ```
//!
//! Run from the workspace root (the scenario and `mprd-host` are found from there and beside this
//! binary). Prints Markdown tables.

use clap::Parser;
use mprd_drive::socketcand::{SocketcandAddress, SocketcandBus};
use mprd_drive::virtual_bus::VirtualBus;
use mprd_drive::{CanBus, CanFrame};
use mprd_node::bench::percentiles;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};
use std::time::{Duration, Instant};

/// What the CAN transports cost: frame latency, and the shortest cycle time of the pair drive.
#[derive(Parser, Debug)]
#[command(name = "mprd-can-bench", version)]
struct Cli {
    /// Frames per transport for the latency (one per millisecond).
    #[arg(long, default_value_t = 3000, value_parser = clap::value_parser!(u32).range(10..=1_000_000))]
    frames: u32,
    /// The cycle times (ms) to drive the pair at, comma-separated, each a multiple of 0.4 ms.
    #[arg(long, value_delimiter = ',', default_value = "20,10,8,6,4.8,4")]
    cycles_ms: Vec<f64>,
    /// The scenario to drive (its cycle time, network delay and drives are replaced).
    #[arg(long, default_value = "deploy/scenarios/ci/drive2-pair.toml")]
    scenario: PathBuf,
    /// Only the frame latency; no drives.
    #[arg(long)]
    no_drives: bool,
}

/// The binary `name` beside this one.
fn sibling(name: &str) -> Result<PathBuf, String> {
    let me = std::env::current_exe().map_err(|e| format!("cannot find this binary: {e}"))?;
    let path = me.with_file_name(name);
    if path.is_file() {
        Ok(path)
    } else {
        Err(format!("{} not found: build the workspace's binaries first", path.display()))
    }
}

/// Latencies (µs) of `frames` frames from `tx` to `rx`, one per millisecond.
async fn latencies<T: CanBus + 'static, R: CanBus + 'static>(
    tx: T,
    mut rx: R,
    frames: u32,
) -> Result<Vec<f64>, String> {
    let (sent_tx, mut sent_rx) = tokio::sync::mpsc::unbounded_channel::<(u32, Instant)>();
    let receiver = tokio::spawn(async move {
        let mut got = Vec::with_capacity(frames as usize);
        let mut sent = std::collections::HashMap::new();
        while got.len() < frames as usize {
            let tf = match tokio::time::timeout(Duration::from_secs(5), rx.recv()).await {
                Ok(Ok(tf)) => tf,
                Ok(Err(e)) => return Err(format!("receiving: {e}")),
                Err(_) => return Err(format!("{} of {frames} frames arrived", got.len())),
            };
            let at = Instant::now();
            let d = tf.frame.data();
            let Some(seq) = d.get(..4).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]])) else {
                continue;
            };
            while let Ok((s, t)) = sent_rx.try_recv() {
                sent.insert(s, t);
            }
            // The sender notes the time before it sends; its note may still be on the way.
            let t = match sent.remove(&seq) {
                Some(t) => t,
                None => match sent_rx.recv().await {
                    Some((s, t)) if s == seq => t,
                    _ => return Err(format!("frame {seq}: no send time")),
                },
            };
            got.push(at.duration_since(t).as_secs_f64() * 1e6);
        }
        Ok(got)
    });
    let mut tick = tokio::time::interval(Duration::from_millis(1));
    for seq in 0..frames {
        tick.tick().await;
        let mut data = [0u8; 8];
        data[..4].copy_from_slice(&seq.to_le_bytes());
        let frame = CanFrame::new(0x181, &data).map_err(|e| e.to_string())?;
        let _ = sent_tx.send((seq, Instant::now()));
        tx.send(frame).await.map_err(|e| format!("sending: {e}"))?;
    }
    receiver.await.map_err(|e| format!("the receiver failed: {e}"))?
}

/// A running `mprd-can-hub` (its stdout kept open: it may print more).
struct Hub {
    child: std::process::Child,
    _stdout: Option<std::io::BufReader<std::process::ChildStdout>>,
}

impl Drop for Hub {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Starts `mprd-can-hub` on a free loopback port; returns it and its port.
fn start_hub() -> Result<(Hub, u16), String> {
    let mut child = Command::new(sibling("mprd-can-hub")?)
        .args(["--listen", "127.0.0.1:0"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .map_err(|e| format!("cannot start mprd-can-hub: {e}"))?;
    let mut line = String::new();
    let mut stdout = child.stdout.take().map(std::io::BufReader::new);
    if let Some(out) = stdout.as_mut() {
        let _ = std::io::BufRead::read_line(out, &mut line);
    }
    let hub = Hub { child, _stdout: stdout };
    let port = mprd_node::hub_ready::port_of_ready_line(&line)
        .ok_or_else(|| format!("mprd-can-hub said '{}': no port", line.trim()))?;
    Ok((hub, port))
}

/// What one pair drive counted.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Outcome {
    late: u64,
    missing: u64,
    underruns: u64,
}

impl Outcome {
    fn clean(self) -> bool {
        self.late == 0 && self.missing == 0 && self.underruns == 0
    }
}

/// The pair drive at one cycle time, both ways.
#[derive(Debug, Clone, Copy)]
struct SweepRow {
    cycle_ms: f64,
    in_process: Outcome,
    hub: Outcome,
}

/// The shortest cycle time from which on (upwards) every drive of the sweep was clean.
fn shortest_clean(sweep: &[SweepRow], pick: impl Fn(&SweepRow) -> Outcome) -> String {
    let mut sorted = sweep.to_vec();
    sorted.sort_by(|x, y| y.cycle_ms.total_cmp(&x.cycle_ms));
    match sorted.iter().take_while(|r| pick(r).clean()).last() {
        Some(r) => format!("{} ms", r.cycle_ms),
        None => "none of the sweep".into(),
    }
}

/// One pair drive at `cycle_ms` with the drives in process or not.
fn drive(scenario: &Path, cycle_ms: f64, in_process: bool, dir: &Path) -> Result<Outcome, String> {
    let text = std::fs::read_to_string(scenario).map_err(|e| format!("{}: {e}", scenario.display()))?;
    let base = scenario.parent().unwrap_or(Path::new("."));
    let base = std::fs::canonicalize(base).map_err(|e| format!("{}: {e}", base.display()))?;
    let mut out = String::new();
    for line in text.lines() {
        let key = line.split('=').next().unwrap_or("").trim();
        let value = line.split_once('=').map(|(_, v)| v.trim()).unwrap_or("");
        let line = match key {
            "cycle_ms" => format!("cycle_ms = {cycle_ms}"),
            "delay_ms" => "delay_ms = 0.0".into(),
            "jitter_ms" => "jitter_ms = 0.0".into(),
            "can_log" => String::new(),
            // Paths relative to the scenario, which this copy is not beside.
            "fleet" | "path" if value.starts_with('"') => {
                let relative = value.split('"').nth(1).unwrap_or("");
                format!("{key} = \"{}\"", base.join(relative).display())
            }
            _ => line.to_string(),
        };
        out.push_str(&line);
        out.push('\n');
        if line.trim() == "[simulation]" && !in_process {
            out.push_str("drives = \"process\"\n");
        }
    }
    let name = format!("pair-{cycle_ms}ms-{}", if in_process { "in-process" } else { "hub" });
    let file = dir.join(format!("{name}.toml"));
    std::fs::write(&file, out).map_err(|e| format!("{}: {e}", file.display()))?;
    let run_dir = dir.join(&name);
    let status = Command::new(sibling("mprd-host")?)
        .arg("launch")
        .arg(&file)
        .arg("--out")
        .arg(&run_dir)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .map_err(|e| format!("cannot run mprd-host launch: {e}"))?;
    if !in_process {
        // That the drives really crossed processes: launch started a hub for the master.
        let hubs = std::fs::read_dir(run_dir.join("logs"))
            .map(|d| d.flatten().filter(|e| e.file_name().to_string_lossy().ends_with("-hub.log")).count())
            .unwrap_or(0);
        if hubs == 0 {
            return Err(format!("{name}: no CAN hub ran (no logs/*-hub.log in {})", run_dir.display()));
        }
    }
    let summary = run_dir.join("summary.json");
    let text = std::fs::read_to_string(&summary)
        .map_err(|e| format!("{name}: launch {status}, no {}: {e}", summary.display()))?;
    let s: serde_json::Value = serde_json::from_str(&text).map_err(|e| format!("{}: {e}", summary.display()))?;
    let n = |k: &str| s[k].as_u64().ok_or_else(|| format!("{}: no '{k}'", summary.display()));
    Ok(Outcome { late: n("late_commands")?, missing: n("missing_commands")?, underruns: n("pt_underruns")? })
}

fn run(cli: Cli) -> Result<(), String> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the runtime: {e}"))?;
    let in_process = runtime.block_on(async {
        let bus = VirtualBus::new(1_000_000);
        latencies(bus.endpoint(), bus.endpoint(), cli.frames).await
    })?;
    let (hub, port) = start_hub()?;
    let hub_latency = runtime.block_on(async {
        let address = SocketcandAddress { host: "127.0.0.1".into(), port, channel: "can0".into() };
        let tx = SocketcandBus::connect(&address).map_err(|e| e.to_string())?;
        let rx = SocketcandBus::connect(&address).map_err(|e| e.to_string())?;
        latencies(tx, rx, cli.frames).await
    });
    drop(hub);
    let hub_latency = hub_latency?;
    let mut sweep = Vec::new();
    if !cli.no_drives {
        let dir = std::env::temp_dir().join(format!("mprd-can-bench-{}", std::process::id()));
        std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        for &cycle_ms in &cli.cycles_ms {
            let in_process = drive(&cli.scenario, cycle_ms, true, &dir)?;
            let hub = drive(&cli.scenario, cycle_ms, false, &dir)?;
            eprintln!("T_d = {cycle_ms} ms: in process {in_process:?}, hub {hub:?}");
            sweep.push(SweepRow { cycle_ms, in_process, hub });
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
    let (in_process_td, hub_td) = if sweep.is_empty() {
        ("not driven".to_string(), "not driven".to_string())
    } else {
        (shortest_clean(&sweep, |r| r.in_process), shortest_clean(&sweep, |r| r.hub))
    };
    println!(
        "| transport | frame latency p50 | p99 | max | shortest T_d, pair drive with 0 late, missing, underruns |"
    );
    println!("|---|---|---|---|---|");
    for (name, v, shortest) in [
        ("in the node's process (virtual bus)", in_process, in_process_td),
        ("mprd-can-hub (socketcand, TCP)", hub_latency, hub_td),
    ] {
        let (p50, p99, _, max) = percentiles(v);
        println!("| {name} | {p50:.0} µs | {p99:.0} µs | {max:.0} µs | {shortest} |");
    }
    if !sweep.is_empty() {
        println!();
        println!("| T_d | in process: late / missing / underruns | hub: late / missing / underruns |");
        println!("|---|---|---|");
        for r in sweep {
            let (a, b) = (r.in_process, r.hub);
            println!(
                "| {} ms | {} / {} / {} | {} / {} / {} |",
                r.cycle_ms, a.late, a.missing, a.underruns, b.late, b.missing, b.underruns
            );
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mprd-can-bench: error: {e}");
            ExitCode::FAILURE
        }
    }
}
