//! `bus-budget`: prints the CAN bus budget of the control cycle for 1 to 12 wheel cells at
//! 1 Mbit/s and 500 kbit/s: frames and worst-case bits per cycle, and the shortest cycle time
//! T_d at 50 % and 100 % bus load.

use mprd_drive::budget::{csp_cycle_budget, cycle_budget, MAX_CYCLE_US};

fn main() {
    let mut args = std::env::args().skip(1);
    let mut rows = 2u32;
    let mut csp = false;
    while let Some(a) = args.next() {
        match a.as_str() {
            "--rows-per-axis" => match args.next().and_then(|v| v.parse::<u32>().ok()) {
                Some(v) if (1..=4).contains(&v) => rows = v,
                _ => {
                    eprintln!("bus-budget: error: --rows-per-axis takes 1 to 4");
                    std::process::exit(2);
                }
            },
            "--profile" => match args.next().as_deref() {
                Some("elmo_pt") => csp = false,
                Some("cia402_csp") => csp = true,
                other => {
                    eprintln!("bus-budget: error: --profile takes elmo_pt or cia402_csp (got {other:?})");
                    std::process::exit(2);
                }
            },
            "-h" | "--help" => {
                println!("usage: bus-budget [--rows-per-axis N] [--profile elmo_pt|cia402_csp]\n\nPrints frames and worst-case bits per cycle and the shortest T_d at 50 % and 100 % bus load\nfor 1 to 12 wheel cells at 1 Mbit/s and 500 kbit/s. N: PT rows written per axis and cycle (default 2:\nsetpoint and guard row). cia402_csp: one TPDO1 and one RPDO1 per axis instead.");
                return;
            }
            other => {
                eprintln!("bus-budget: error: unknown argument '{other}' (try --help)");
                std::process::exit(2);
            }
        }
    }
    println!("| wheels | frames/cycle | bits/cycle | 1 Mbit/s: bus time | T_d min @50 % | T_d min @100 % | 500 kbit/s: bus time | T_d min @50 % | T_d min @100 % |");
    println!("|---|---|---|---|---|---|---|---|---|");
    for wheels in 1..=12 {
        let of = |bitrate| if csp { csp_cycle_budget(wheels, bitrate) } else { cycle_budget(wheels, bitrate, rows) };
        let (fast, slow) = (of(1_000_000), of(500_000));
        let ms = |us: f64| {
            if us > MAX_CYCLE_US {
                format!("{:.1} ms (> 102.4)", us / 1000.0)
            } else {
                format!("{:.1} ms", us / 1000.0)
            }
        };
        println!(
            "| {wheels} | {} | {} | {:.2} ms | {} | {} | {:.2} ms | {} | {} |",
            fast.frames,
            fast.bits,
            fast.bus_time_us / 1000.0,
            ms(fast.min_cycle_50_us),
            ms(fast.min_cycle_100_us),
            slow.bus_time_us / 1000.0,
            ms(slow.min_cycle_50_us),
            ms(slow.min_cycle_100_us)
        );
    }
}
