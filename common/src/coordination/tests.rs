use super::*;
use crate::path::{DriveMode, Path, Piece};
use crate::twist::Pose2;
use proptest::prelude::*;

fn line(name: &str, from: [f64; 2], to: [f64; 2]) -> Lane {
    let (dx, dy) = (to[0] - from[0], to[1] - from[1]);
    let path = Path::new(
        Pose2::new(from[0], from[1], dy.atan2(dx)),
        vec![Piece::Line { length: dx.hypot(dy) }],
        0.5,
        0.5,
        0.5,
    )
    .expect("path");
    let cell = Footprint::of_cells(&[[0.0, 0.0]]).expect("one cell");
    Lane::new(name, cell, &path, DriveMode::FixedTheta(0.0)).expect("lane")
}

#[test]
fn two_robots_that_would_meet_at_a_crossing_are_kept_apart() {
    let lanes = [line("a", [-2.0, 0.0], [2.0, 0.0]), line("b", [0.0, -2.0], [0.0, 2.0])];
    let unhindered: Vec<Trajectory> = lanes.iter().map(Trajectory::unhindered).collect();
    let e = check(&lanes, &unhindered, 0.1).expect_err("they collide driving unhindered");
    assert!(e.gap < 0.1 && e.x.abs() < 0.3 && e.y.abs() < 0.3, "{e}");
    let s = coordinate(&lanes, 0.1).expect("a schedule");
    assert!(s.min_gap >= 0.1, "{s:?}");
    assert_eq!(check(&lanes, &s.trajectories, 0.1).expect("checked"), s.min_gap);
    // One of them waits or slows down; the other drives as it would alone.
    let alone = lanes[0].duration();
    assert!(s.makespan > alone && s.makespan < 2.0 * alone + 1.0, "makespan {} vs {alone}", s.makespan);
    let first = s.trajectories.iter().map(Trajectory::arrival).fold(f64::INFINITY, f64::min);
    assert!((first - alone).abs() < 0.05, "{first} vs {alone}");
}

#[test]
fn robots_head_on_in_one_corridor_are_refused_naming_both() {
    let lanes = [line("left", [0.0, 0.0], [3.0, 0.0]), line("right", [3.6, 0.05], [-0.6, 0.05])];
    let e = coordinate(&lanes, 0.1).expect_err("no way past each other");
    let text = e.to_string();
    assert!(text.contains("'left'") && text.contains("'right'"), "{text}");
    assert!(matches!(e, CoordinationError::Blocked { .. }), "{e:?}");
}

#[test]
fn starts_too_close_are_refused_and_parallel_lanes_far_enough_drive_at_once() {
    let lanes = [line("a", [0.0, 0.0], [2.0, 0.0]), line("b", [0.0, 0.33], [2.0, 0.33])];
    let e = coordinate(&lanes, 0.1).expect_err("starts 0.03 m apart");
    assert!(matches!(e, CoordinationError::TooClose { what: "start poses", .. }), "{e}");
    // 0.16 m apart side by side all the way: neither waits for the other (the planner keeps
    // half a grid step per robot more than the clearance: 0.15 m here).
    let lanes = [line("a", [0.0, 0.0], [2.0, 0.0]), line("b", [0.0, 0.46], [2.0, 0.46])];
    let s = coordinate(&lanes, 0.1).expect("parallel lanes 0.16 m apart");
    assert!((s.makespan - lanes[0].duration()).abs() < 1e-9, "{s:?}");
    assert!((s.min_gap - 0.16).abs() < 1e-6, "{s:?}");
}

#[test]
fn the_checker_finds_a_collision_anywhere_in_time() {
    // b stands in a's way from the start: a collides when it gets there, late in its drive.
    let lanes = [line("a", [0.0, 0.0], [4.0, 0.0]), line("b", [3.0, 0.0], [3.0, 2.0])];
    let parked = Trajectory::standing(0.0);
    let e = check(&lanes, &[Trajectory::unhindered(&lanes[0]), parked], 0.1).expect_err("a runs into b");
    assert!(e.t > 4.0 && (e.x - 2.7).abs() < 0.4, "{e}");
}

#[test]
fn a_schedule_the_checker_finds_colliding_is_never_returned() {
    let lanes = [line("a", [-2.0, 0.0], [2.0, 0.0]), line("b", [0.0, -2.0], [0.0, 2.0])];
    // A search that ignores every obstacle: both drive through the crossing at once.
    let blind = |lane: &Lane, _: &mut [search::Obstacle]| Ok(Trajectory::unhindered(lane));
    let e = coordinate_with(&lanes, 0.1, blind).expect_err("a colliding schedule");
    let CoordinationError::Check(c) = &e else { panic!("not the check: {e}") };
    assert!(c.gap < 0.1 && c.x.abs() < 0.3 && c.y.abs() < 0.3, "{e}");
    assert!(e.to_string().contains("failed its check") && e.to_string().contains("'a'"), "{e}");
    // A search that leaves a robot short of its end is caught as well.
    let short = |lane: &Lane, _: &mut [search::Obstacle]| Ok(Trajectory::standing(lane.last() as f64 / 2.0));
    assert!(matches!(coordinate_with(&lanes, 0.1, short), Err(CoordinationError::Check(_))));
}

#[test]
fn robots_in_anothers_way_at_start_go_before_it_and_at_their_end_after_it() {
    // b's end is on a's path, c's start is; by duration alone b would go first, then a and c.
    let lanes =
        [line("a", [0.0, 0.0], [4.0, 0.0]), line("b", [2.0, -5.0], [2.0, 0.0]), line("c", [3.0, 0.0], [3.0, -4.2])];
    let conflicts = Conflicts::of(&lanes, 0.1);
    let precedences = conflicts.precedences(&lanes);
    assert_eq!(precedences, vec![(0, 1), (2, 0)]);
    assert_eq!(priorities(&lanes, &precedences), vec![2, 0, 1]);
    let s = coordinate(&lanes, 0.1).expect("a schedule");
    assert_eq!(s.restarts, 0, "{s:?}");
    assert!(s.min_gap >= 0.1);
}

/// Every pair at every 2 ms, by exact gap, all pairs: the smallest gap (m).
fn brute_force_min_gap(lanes: &[Lane], trajectories: &[Trajectory]) -> f64 {
    let end = trajectories.iter().map(Trajectory::arrival).fold(0.0, f64::max);
    let mut min_gap = f64::INFINITY;
    for k in 0..=(end / 0.002).ceil() as usize {
        let t = k as f64 * 0.002;
        let posed: Vec<Posed> =
            lanes.iter().zip(trajectories).map(|(l, tr)| l.footprint().at(l.pose(tr.at(t)))).collect();
        for i in 0..posed.len() {
            for j in i + 1..posed.len() {
                min_gap = min_gap.min(posed[i].gap(&posed[j]));
            }
        }
    }
    min_gap
}

/// `n` robots on straight lines in a 4 m square, starts and ends 0.5 m apart (some of these
/// sets have no schedule: a start or an end in another's way, robots head on).
fn random_lanes(seed: u64, n: usize) -> Vec<Lane> {
    let mut rng = seed;
    let mut next = || {
        rng = rng.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (rng >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut lanes = Vec::new();
    let mut starts: Vec<[f64; 2]> = Vec::new();
    let mut ends: Vec<[f64; 2]> = Vec::new();
    while lanes.len() < n {
        let a = [next() * 4.0, next() * 4.0];
        let b = [next() * 4.0, next() * 4.0];
        let apart = |p: [f64; 2], list: &[[f64; 2]]| list.iter().all(|q| (p[0] - q[0]).hypot(p[1] - q[1]) > 0.5);
        if (a[0] - b[0]).hypot(a[1] - b[1]) < 1.0 || !apart(a, &starts) || !apart(b, &ends) {
            continue;
        }
        starts.push(a);
        ends.push(b);
        lanes.push(line(&format!("r{}", lanes.len()), a, b));
    }
    lanes
}

#[test]
fn most_random_crossings_of_a_few_robots_get_a_schedule() {
    // Not all can (see `random_lanes`); the coordinator must not give up on the many that can.
    let found = (0..40u64).filter(|&seed| coordinate(&random_lanes(seed, 4), 0.1).is_ok()).count();
    assert!(found >= 20, "{found} of 40");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    /// Whatever the crossings, a schedule that is returned keeps the clearance (an all-pairs
    /// check every 2 ms agrees), every robot gets from its start to its end, and none arrives
    /// sooner than alone.
    #[test]
    fn a_returned_schedule_never_collides(seed in any::<u64>(), n in 2usize..7) {
        let lanes = random_lanes(seed, n);
        match coordinate(&lanes, 0.1) {
            Ok(s) => {
                prop_assert!(s.min_gap >= 0.1);
                let brute = brute_force_min_gap(&lanes, &s.trajectories);
                prop_assert!(brute >= 0.1, "all pairs every 2 ms: {brute} m");
                for (lane, t) in lanes.iter().zip(&s.trajectories) {
                    prop_assert_eq!(t.at(0.0), 0.0);
                    prop_assert_eq!(t.at(s.makespan), lane.last() as f64);
                    prop_assert!(t.arrival() >= lane.duration() - 1e-9);
                }
            }
            Err(CoordinationError::Blocked { robot, by, .. }) => prop_assert!(robot != by),
            Err(e) => prop_assert!(false, "{e}"),
        }
    }
}

/// A three-cell robot (the trio's shape) turning with the path's tangent along a line of
/// `first` m, an arc and a line, from `from` heading `heading`.
fn curved(name: &str, from: [f64; 2], heading: f64, first: f64, turn: f64) -> Lane {
    let pieces =
        vec![Piece::Line { length: first }, Piece::Arc { radius: 1.2, angle: turn }, Piece::Line { length: 1.0 }];
    let path = Path::new(Pose2::new(from[0], from[1], heading), pieces, 0.4, 0.3, 0.3).expect("path");
    let trio = Footprint::of_cells(&[[0.0, 0.0], [0.26, 0.0], [0.13, 0.225]]).expect("three cells");
    Lane::new(name, trio, &path, DriveMode::Tangent).expect("lane")
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 16, ..ProptestConfig::default() })]

    /// Robots of three cells that turn as they drive along curves, crossing each other: a
    /// returned schedule keeps the clearance by an all-pairs check every 2 ms, and a refusal
    /// names two different robots.
    #[test]
    fn turning_robots_of_several_cells_on_curves_never_collide(
        turns in proptest::array::uniform3((0.1f64..1.2, any::<bool>())),
        first in 1.0f64..2.6,
        rot in 0.0f64..6.3,
    ) {
        let at = |k: f64| {
            let phi = rot + k * std::f64::consts::FRAC_PI_2 * 1.3;
            ([-2.5 * phi.cos(), -2.5 * phi.sin()], phi)
        };
        let lanes: Vec<Lane> = turns
            .iter()
            .enumerate()
            .map(|(i, &(turn, left))| {
                let (from, heading) = at(i as f64);
                curved(&format!("t{i}"), from, heading, first, if left { turn } else { -turn })
            })
            .collect();
        match coordinate(&lanes, 0.1) {
            Ok(s) => {
                let brute = brute_force_min_gap(&lanes, &s.trajectories);
                prop_assert!(brute >= 0.1, "all pairs every 2 ms: {brute} m");
                // The check reports gaps up to 0.25 m above the clearance.
                if s.min_gap.is_finite() {
                    prop_assert!((brute - s.min_gap).abs() < 0.01, "{brute} vs {}", s.min_gap);
                } else {
                    prop_assert!(brute >= 0.35 - 0.01, "{brute}");
                }
            }
            Err(CoordinationError::Blocked { robot, by, .. }) => prop_assert!(robot != by),
            Err(CoordinationError::TooClose { .. }) => {}
            Err(e) => prop_assert!(false, "{e}"),
        }
    }
}

#[test]
fn turning_robots_crossing_at_the_centre_get_a_schedule() {
    let lanes: Vec<Lane> = (0..3)
        .map(|i| {
            let phi = i as f64 * 2.1;
            curved(&format!("t{i}"), [-2.5 * phi.cos(), -2.5 * phi.sin()], phi, 2.4, 0.3)
        })
        .collect();
    let s = coordinate(&lanes, 0.1).expect("a schedule");
    assert!(brute_force_min_gap(&lanes, &s.trajectories) >= 0.1);
    let unhindered: Vec<Trajectory> = lanes.iter().map(Trajectory::unhindered).collect();
    assert!(check(&lanes, &unhindered, 0.1).is_err(), "they would collide alone");
}

#[test]
fn robots_that_join_may_touch_only_each_other_and_only_near_their_places() {
    // Two single cells converge side by side to neighbouring places 0.26 m apart (touching
    // hexagons): without contact zones their ends are refused; with them they dock.
    let converging = || [line("a", [0.0, 1.0], [2.0, 0.13]), line("b", [0.0, -1.0], [2.0, -0.13])];
    let e = coordinate(&converging(), 0.1).expect_err("their places touch");
    assert!(matches!(e, CoordinationError::TooClose { what: "end poses", .. }), "{e}");
    let docking = converging().map(|l| l.with_contact(None, Some(0.3)));
    let s = coordinate(&docking, 0.1).expect("they may touch near their places");
    assert_eq!(check(&docking, &s.trajectories, 0.1).map(|_| ()), Ok(()));
    // Closer than the clearance only once both are within 0.3 m of their ends.
    let survey_all = |lanes: &[Lane], dt: f64| {
        let mut closest_outside = f64::INFINITY;
        let end = s.makespan;
        let mut t = 0.0;
        while t <= end {
            let g: Vec<f64> = s.trajectories.iter().map(|tr| tr.at(t)).collect();
            let (pa, pb) = (lanes[0].pose(g[0]), lanes[1].pose(g[1]));
            let gap = lanes[0].footprint().at(pa).gap(&lanes[1].footprint().at(pb));
            if !lanes[0].in_contact(g[0], &lanes[1], g[1]) {
                closest_outside = closest_outside.min(gap);
            }
            t += dt;
        }
        closest_outside
    };
    assert!(survey_all(&docking, 0.01) >= 0.1, "outside the contact zone the clearance holds");
    // A third robot crossing their places keeps the clearance to both, docked or not.
    let crossing = line("c", [2.0, -1.5], [2.0, 1.5]);
    let mut three = docking.to_vec();
    three.push(crossing.with_contact(None, Some(0.3)));
    let s = coordinate(&three, 0.1).expect("c crosses before they dock, or they wait");
    let near = survey(&three[..], &s.trajectories, 0.1, false);
    assert_eq!(near.pairs_too_close, 0, "{near:?}");
    // Parting: the same two from their places outwards, exempt only near their starts.
    let parting = [line("a", [2.0, 0.13], [4.0, 1.0]), line("b", [2.0, -0.13], [4.0, -1.0])]
        .map(|l| l.with_contact(Some(0.3), None));
    let s = coordinate(&parting, 0.1).expect("they part");
    assert!((s.makespan - parting[0].duration()).abs() < 1e-6, "neither waits: {s:?}");
}
