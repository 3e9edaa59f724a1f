//! `mprd-geometry-bench`: how long the cell agents take to find a robot's geometry, and how many
//! messages and rounds they need, for both protocols:
//! - `flood`, SPEC §4 as written (every cell learns every position: n entries per cell, n² in
//!   all), in memory (concurrent tasks and channels) for 10, 100 and 1000 cells (the lock-step
//!   run only up to 1000), and over Zenoh in one process for 50 cells;
//! - `wave`, the aggregating echo wave from the master cell (`geometry::wave`), in lock-step and
//!   in memory for 10 … 10 000 cells.
//!
//! Sizes can be given: `mprd-geometry-bench 2000 4000` (the flood's in-memory run is skipped
//! above 4000 cells: its n² entries outgrow the machine). Prints a table, with the messages per
//! cell and per link.
//!
//! Rounds: the longest causal chain of messages in a lock-step (first-in, first-out) run, next
//! to the hop diameter of the cell graph; the concurrent run's own causal depth is longer, since
//! a far path may deliver first.

use mprd_common::geometry::agent::{simulate, CellAgent, GeometryOutcome, RunError};
use mprd_common::geometry::protocol::lockstep;
use mprd_common::geometry::shapes::{hop_diameter, random_shape};
use mprd_common::geometry::table::CellsFile;
use mprd_common::geometry::wave::WaveAgent;
use mprd_node::cells::{run_in_memory, ZenohCells};
use mprd_node::session::{self, Endpoints};
use std::time::{Duration, Instant};

/// Largest robot the flood runs in memory; its lock-step run stops at 1000 cells.
const FLOOD_MAX: usize = 4000;

fn shape(n: usize) -> CellsFile {
    // A seed whose cockpit does not land on the centroid.
    (1..100u64)
        .map(|s| random_shape(n, s).0)
        .find(|f| lockstep::<WaveAgent>(f, 0).is_ok())
        .unwrap_or_else(|| random_shape(n, 1).0)
}

struct Row<'a> {
    protocol: &'a str,
    transport: &'a str,
    file: &'a CellsFile,
    diameter: usize,
    elapsed: Duration,
    lockstep_rounds: Option<u32>,
}

fn print_row(row: &Row, out: &Result<GeometryOutcome, RunError>, concurrent: bool) {
    let n = row.file.cells.len();
    let links: usize = row.file.cells.iter().map(|c| c.contacts.len()).sum::<usize>() / 2;
    match out {
        Ok(out) => println!(
            "| {} | {} | {n} | {links} | {} | {} | {} | {:.2} | {:.2} | {} | {} |",
            row.protocol,
            row.transport,
            row.diameter,
            time(row.elapsed),
            out.messages,
            out.messages as f64 / n as f64,
            out.messages as f64 / links.max(1) as f64,
            row.lockstep_rounds.map_or("—".to_string(), |r| r.to_string()),
            if concurrent { out.rounds.to_string() } else { "—".to_string() },
        ),
        Err(e) => println!(
            "| {} | {} | {n} | {links} | {} | failed: {e} | | | | | |",
            row.protocol, row.transport, row.diameter
        ),
    }
}

fn time(d: Duration) -> String {
    let ms = d.as_secs_f64() * 1e3;
    if ms >= 1000.0 {
        format!("{:.2} s", ms / 1e3)
    } else {
        format!("{ms:.1} ms")
    }
}

fn timed<T>(f: impl FnOnce() -> T) -> (T, Duration) {
    let start = Instant::now();
    let out = f();
    (out, start.elapsed())
}

fn main() {
    let runtime = match tokio::runtime::Builder::new_multi_thread().enable_all().build() {
        Ok(r) => r,
        Err(e) => {
            eprintln!("mprd-geometry-bench: error: cannot start tokio: {e}");
            std::process::exit(1);
        }
    };
    let mut sizes = Vec::new();
    for a in std::env::args().skip(1) {
        match a.parse::<usize>() {
            Ok(n) if (2..=100_000).contains(&n) => sizes.push(n),
            _ => {
                eprintln!("mprd-geometry-bench: error: '{a}' is not a number of cells within 2 … 100 000");
                std::process::exit(2);
            }
        }
    }
    if sizes.is_empty() {
        sizes = vec![10, 100, 1000, 10_000];
    }
    println!("| protocol | transport | cells | links | diameter | time to result | messages | per cell | per link | lock-step rounds | concurrent causal depth |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    for n in sizes {
        let file = shape(n);
        let diameter = hop_diameter(&file);
        let row = |protocol, transport, elapsed, lockstep_rounds| Row {
            protocol,
            transport,
            file: &file,
            diameter,
            elapsed,
            lockstep_rounds,
        };
        let mut flood_rounds = None;
        if n <= 1000 {
            let (out, elapsed) = timed(|| simulate(&file, 0));
            flood_rounds = out.as_ref().ok().map(|o| o.rounds);
            print_row(&row("flood", "lock-step (one thread)", elapsed, flood_rounds), &out, false);
        }
        if n <= FLOOD_MAX {
            let (out, elapsed) = timed(|| runtime.block_on(run_in_memory::<CellAgent>(&file, None)));
            print_row(&row("flood", "memory", elapsed, flood_rounds), &out, true);
        }
        let (out, elapsed) = timed(|| lockstep::<WaveAgent>(&file, 0));
        let wave_rounds = out.as_ref().ok().map(|o| o.rounds);
        print_row(&row("wave", "lock-step (one thread)", elapsed, wave_rounds), &out, false);
        let (out, elapsed) = timed(|| runtime.block_on(run_in_memory::<WaveAgent>(&file, None)));
        print_row(&row("wave", "memory", elapsed, wave_rounds), &out, true);
    }
    let file = shape(50);
    let result = runtime.block_on(async {
        let s = session::open(None, &Endpoints::default()).await.map_err(|e| e.to_string())?;
        let start = Instant::now();
        let cells = ZenohCells::spawn(&s, "bench", &file, None).await.map_err(|e| e.to_string())?;
        cells.settle(Duration::from_secs(120)).await.map_err(|e| e.to_string())?;
        let elapsed = start.elapsed();
        let out = cells.outcome().await.map_err(|e| e.to_string())?;
        cells.stop().await;
        let _ = s.close().await;
        Ok::<_, String>((elapsed, out))
    });
    let rounds = simulate(&file, 0).ok().map(|o| o.rounds);
    let diameter = hop_diameter(&file);
    match result {
        Ok((elapsed, out)) => print_row(
            &Row {
                protocol: "flood",
                transport: "zenoh (one session)",
                file: &file,
                diameter,
                elapsed,
                lockstep_rounds: rounds,
            },
            &Ok(out),
            true,
        ),
        Err(e) => println!("| flood | zenoh | 50 | | {diameter} | failed: {e} | | | | | |"),
    }
}
