//! `mprd-plan-bench`: coordinates N robots on random crossing straight paths in a shared square
//! (in memory, `mprd_common::coordination`), for N = 8, 32, 128 and 512 (`--robots 8,32`), a
//! few seeds each (`--seeds K`). Prints per N the planning time (median and worst), how many
//! seeds found a schedule, the makespan against the longest drive alone, the smallest gap, and
//! the same robots driving uncoordinated: how many pairs collide and their smallest gap.
//!
//! Robots are single wheel cells (a hexagon of 0.15 m to its corners) at 0.5 m/s with 0.5 m/s²,
//! clearance 0.1 m, each crossing the square on a straight line from a random start on one side
//! to a random end on the opposite side ([`lanes`]).

use mprd_common::coordination::{coordinate, survey, CoordinationError, Footprint, Lane, Trajectory};
use mprd_common::path::{DriveMode, Path, Piece};
use mprd_common::Pose2;
use std::time::Instant;

const CLEARANCE: f64 = 0.10;

/// `n` robots crossing a square from its boundary to the opposite side. Along every side,
/// 1 m apart, starts and ends alternate; each robot goes from a random start to a random end on
/// the opposite side. So every start and end is clear of every other robot's path (the set is
/// "well formed": a robot can always wait at its start, and none parks in another's way), and a
/// schedule exists; the side is 2·⌈N/4⌉ + 1 m.
fn lanes(n: usize, seed: u64) -> Result<Vec<Lane>, String> {
    let k = n.div_ceil(4);
    let side = (2 * k + 1) as f64;
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let mut shuffled = |len: usize| -> Vec<usize> {
        let mut v: Vec<usize> = (0..len).collect();
        for i in (1..len).rev() {
            v.swap(i, (next() % (i as u64 + 1)) as usize);
        }
        v
    };
    // Position `i` (1 ..= 2k) along side `s`, counter-clockwise from its first corner.
    let at = |s: usize, i: usize| -> [f64; 2] {
        let i = i as f64;
        match s % 4 {
            0 => [i, 0.0],
            1 => [side, i],
            2 => [side - i, side],
            _ => [0.0, side - i],
        }
    };
    let starts: Vec<Vec<usize>> = (0..4).map(|_| shuffled(k)).collect();
    let ends: Vec<Vec<usize>> = (0..4).map(|_| shuffled(k)).collect();
    let cell = Footprint::of_cells(&[[0.0, 0.0]])?;
    let mut out = Vec::with_capacity(n);
    for r in 0..n {
        let (s, m) = (r % 4, r / 4);
        // Starts at odd positions, ends at even ones.
        let a = at(s, 2 * starts[s][m] + 1);
        let b = at(s + 2, 2 * ends[s][m] + 2);
        let length = (b[0] - a[0]).hypot(b[1] - a[1]);
        let heading = (b[1] - a[1]).atan2(b[0] - a[0]);
        let path = Path::new(Pose2::new(a[0], a[1], heading), vec![Piece::Line { length }], 0.5, 0.5, 0.5)?;
        let name = format!("r{r}");
        out.push(Lane::new(&name, cell.clone(), &path, DriveMode::FixedTheta(0.0)).map_err(|e| e.to_string())?);
    }
    Ok(out)
}

fn main() {
    let mut robots = vec![8usize, 32, 128, 512];
    let mut seeds = 5u64;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--robots" => {
                match args.next().map(|v| v.split(',').map(str::parse::<usize>).collect::<Result<Vec<_>, _>>()) {
                    Some(Ok(v)) if !v.is_empty() && v.iter().all(|&n| (2..=4096).contains(&n)) => robots = v,
                    _ => fail("--robots takes a comma-separated list of 2 to 4096"),
                }
            }
            "--seeds" => match args.next().and_then(|v| v.parse::<u64>().ok()) {
                Some(v) if (1..=100).contains(&v) => seeds = v,
                _ => fail("--seeds takes 1 to 100"),
            },
            "-h" | "--help" => {
                println!("usage: mprd-plan-bench [--robots 8,32,128,512] [--seeds 5]");
                return;
            }
            other => fail(&format!("unknown argument '{other}' (try --help)")),
        }
    }
    println!("| robots | plan median / worst | schedules | makespan / longest alone | smallest gap | uncoordinated: colliding pairs, smallest gap |");
    println!("|---|---|---|---|---|---|");
    for &n in &robots {
        let (mut times, mut found, mut ratio, mut gap) = (Vec::new(), 0, Vec::new(), f64::INFINITY);
        let (mut colliding, mut raw_gap) = (Vec::new(), f64::INFINITY);
        for seed in 1..=seeds {
            let lanes = match lanes(n, seed) {
                Ok(l) => l,
                Err(e) => fail(&e),
            };
            let unhindered: Vec<Trajectory> = lanes.iter().map(Trajectory::unhindered).collect();
            let raw = survey(&lanes, &unhindered, CLEARANCE, false);
            let (pairs, smallest) = (raw.pairs_too_close, raw.min_gap);
            colliding.push(pairs);
            raw_gap = raw_gap.min(smallest);
            let began = Instant::now();
            let result = coordinate(&lanes, CLEARANCE);
            times.push(began.elapsed().as_secs_f64() * 1e3);
            match result {
                Ok(s) => {
                    found += 1;
                    let longest = lanes.iter().map(Lane::duration).fold(0.0, f64::max);
                    ratio.push(s.makespan / longest);
                    gap = gap.min(s.min_gap);
                }
                Err(CoordinationError::Check(c)) => fail(&format!("a schedule failed its check: {c}")),
                Err(e) => eprintln!("N = {n}, seed {seed}: {e}"),
            }
        }
        times.sort_by(f64::total_cmp);
        ratio.sort_by(f64::total_cmp);
        let median = |v: &[f64]| if v.is_empty() { f64::NAN } else { v[v.len() / 2] };
        colliding.sort_unstable();
        println!(
            "| {n} | {:.0} / {:.0} ms | {found} of {seeds} | {:.2} (median) | {:.3} m | {} (median), {:.3} m |",
            median(&times),
            times.last().copied().unwrap_or(f64::NAN),
            median(&ratio),
            gap,
            colliding[colliding.len() / 2],
            raw_gap
        );
    }
}

fn fail(message: &str) -> ! {
    eprintln!("mprd-plan-bench: error: {message}");
    std::process::exit(2);
}
