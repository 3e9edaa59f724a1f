//! `mprd-plan-bench` end to end: small fleets get their schedules, driving them uncoordinated
//! collides, and bad arguments are named.

use std::process::Command;

fn bench(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_mprd-plan-bench")).args(args).output().expect("the bench runs")
}

#[test]
fn small_fleets_get_their_schedules_and_uncoordinated_they_collide() {
    let out = bench(&["--robots", "8,16", "--seeds", "2"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}\n{}", String::from_utf8_lossy(&out.stderr));
    for n in ["8", "16"] {
        let row =
            text.lines().find(|l| l.starts_with(&format!("| {n} |"))).unwrap_or_else(|| panic!("no row {n}: {text}"));
        let cells: Vec<&str> = row.split('|').map(str::trim).collect();
        assert_eq!(cells[3], "2 of 2", "{row}");
        let gap: f64 = cells[5].trim_end_matches(" m").parse().expect("smallest gap");
        assert!(gap >= 0.1, "{row}");
        let colliding: usize = cells[6].split(' ').next().and_then(|v| v.parse().ok()).expect("colliding pairs");
        assert!(colliding > 0, "uncoordinated, some collide: {row}");
    }
}

#[test]
fn bad_arguments_are_named() {
    for (args, want) in [
        (&["--robots", "1"][..], "--robots"),
        (&["--robots", "8,x"][..], "--robots"),
        (&["--seeds", "0"][..], "--seeds"),
        (&["--fast"][..], "'--fast'"),
    ] {
        let out = bench(args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
    }
}
