//! `mprd-geometry-bench`: how long the cell agents (SPEC §4) take to find a robot's geometry,
//! and how many messages and rounds they need: in memory (concurrent tasks and channels) for
//! 10, 100 and 1000 cells (or the sizes given: `mprd-geometry-bench 2000 4000`; the lock-step
//! run only up to 1000), and over Zenoh in one process for 50 cells. Prints a table, with the
//! position entries every cell ends up holding (n per cell, n² in all: SPEC §4 has every cell
//! learn every position).
//!
//! Rounds: the longest causal chain of position messages in a lock-step (first-in, first-out)
//! run, next to the hop diameter of the cell graph; the concurrent run's own causal depth is
//! longer, since a far path may deliver first.

use mprd_common::geometry::agent::simulate;
use mprd_common::geometry::shapes::random_shape;
use mprd_common::geometry::table::CellsFile;
use mprd_node::cells::{run_in_memory, ZenohCells};
use mprd_node::session::{self, Endpoints};
use std::time::{Duration, Instant};

fn diameter(file: &CellsFile) -> usize {
    mprd_common::geometry::shapes::hop_diameter(file)
}

fn shape(n: usize) -> CellsFile {
    // A seed whose cockpit does not land on the centroid.
    (1..100u64).map(|s| random_shape(n, s).0).find(|f| simulate(f, 0).is_ok()).unwrap_or_else(|| random_shape(n, 1).0)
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
        sizes = vec![10, 100, 1000];
    }
    println!("| transport | cells | links | diameter | time to result | messages | messages / (cells × links) | position entries held | lock-step rounds | concurrent causal depth |");
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for n in sizes {
        let file = shape(n);
        let links: usize = file.cells.iter().map(|c| c.contacts.len()).sum::<usize>() / 2;
        let held = n * n;
        let lockstep = if n <= 1000 {
            let start = Instant::now();
            let lockstep = simulate(&file, 0);
            let lockstep_time = start.elapsed();
            if let Ok(ls) = &lockstep {
                println!(
                    "| lock-step (one thread) | {n} | {links} | {} | {:.1} ms | {} | {:.3} | {held} | {} | — |",
                    diameter(&file),
                    lockstep_time.as_secs_f64() * 1e3,
                    ls.messages,
                    ls.messages as f64 / (n * links) as f64,
                    ls.rounds
                );
            }
            lockstep.map(|ls| Some(ls.rounds))
        } else {
            Ok(None)
        };
        let start = Instant::now();
        let out = runtime.block_on(run_in_memory(&file, None));
        let elapsed = start.elapsed();
        match (out, lockstep) {
            (Ok(out), Ok(rounds)) => println!(
                "| memory | {n} | {links} | {} | {:.1} ms | {} | {:.3} | {held} | {} | {} |",
                diameter(&file),
                elapsed.as_secs_f64() * 1e3,
                out.messages,
                out.messages as f64 / (n * links) as f64,
                rounds.map_or("—".to_string(), |r| r.to_string()),
                out.rounds
            ),
            (Err(e), _) | (_, Err(e)) => println!("| memory | {n} | {links} | - | failed: {e} | | | | | |"),
        }
    }
    let file = shape(50);
    let links: usize = file.cells.iter().map(|c| c.contacts.len()).sum::<usize>() / 2;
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
    match (result, simulate(&file, 0)) {
        (Ok((elapsed, out)), Ok(ls)) => println!(
            "| zenoh (one session) | 50 | {links} | {} | {:.1} ms | {} | {:.3} | 2500 | {} | {} |",
            diameter(&file),
            elapsed.as_secs_f64() * 1e3,
            out.messages,
            out.messages as f64 / (50 * links) as f64,
            ls.rounds,
            out.rounds
        ),
        (Err(e), _) => println!("| zenoh | 50 | {links} | - | failed: {e} | | | | | |"),
        (_, Err(e)) => println!("| zenoh | 50 | {links} | - | failed: {e} | | | | | |"),
    }
}
