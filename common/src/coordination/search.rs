//! The fastest time scaling of one lane past the robots planned before it: a safe-interval
//! search (A*, arrival time as cost) over stop points, with exact departure windows.
//!
//! Every conflict box against a planned robot becomes an [`Obstacle`]: a stretch of this lane
//! that is taken while the other robot is inside its own part of the box. A robot may stand at
//! its start, at its end and just before every other robot's zone (where the first of that
//! robot's boxes begins); it moves between two stops from rest to rest on its own speed
//! profile, to one of the next few stops or to the end. For a move departing at t_d the times
//! it enters and leaves each obstacle on the way are known, so the departures that would meet
//! the other robot are closed intervals, and the earliest departure that avoids them all and
//! arrives in a safe interval of the next stop is found exactly, without a time grid.

use super::{Lane, Trajectory};
use std::collections::BinaryHeap;

/// A stretch of this lane taken for a while: grid positions `from..=to` during `busy` (s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obstacle {
    /// First grid position of the stretch (fractional).
    pub from: f64,
    /// Last grid position of the stretch (fractional).
    pub to: f64,
    /// From when to when it is taken (s; the end may be infinite).
    pub busy: (f64, f64),
    /// Whose it is (lane index).
    pub by: u32,
}

/// Where a lane's search got stuck.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stuck {
    /// The robot in its way (lane index).
    pub by: u32,
    /// The grid position it got no further than.
    pub at: f64,
    /// When the other robot is in the way there (s).
    pub t: f64,
}

/// The most states one search expands before it gives up.
const MAX_EXPANSIONS: usize = 400_000;
/// The stops a move from a stop may go to: the next ones, and the end (the end directly: the
/// drive on when the way is clear; tried, farther jumps made it slower and no better).
const NEAR_TARGETS: usize = 6;

#[derive(Debug, PartialEq)]
struct Node {
    f: f64,
    g: f64,
    id: usize,
}

impl Eq for Node {}

impl Ord for Node {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        other.f.total_cmp(&self.f).then(other.g.total_cmp(&self.g)).then(other.id.cmp(&self.id))
    }
}

impl PartialOrd for Node {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

/// A search state: standing at stop `stop` in its safe interval `interval`, reached by a move
/// from state `parent` that departed at the time given.
#[derive(Debug, Clone, Copy)]
struct State {
    stop: usize,
    interval: usize,
    parent: Option<(usize, f64)>,
}

/// The safe intervals (s; the last one may end at infinity) of standing where `busy` (sorted by
/// start) are the times it is taken.
fn safe_intervals(busy: &mut [(f64, f64)]) -> Vec<(f64, f64)> {
    busy.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut safe = Vec::new();
    let mut free_from = 0.0f64;
    for &(a, b) in busy.iter() {
        if a > free_from {
            safe.push((free_from, a));
        }
        free_from = free_from.max(b);
        if free_from == f64::INFINITY {
            return safe;
        }
    }
    safe.push((free_from, f64::INFINITY));
    safe
}

/// The earliest time in `lo..=hi` outside every interval of `forbidden` (sorted by start).
fn earliest_free(forbidden: &[(f64, f64)], lo: f64, hi: f64) -> Option<f64> {
    let mut t = lo;
    for &(a, b) in forbidden {
        if b < t {
            continue;
        }
        if a > t {
            break;
        }
        t = b;
        if t > hi {
            return None;
        }
    }
    (t <= hi).then_some(t)
}

/// The fastest trajectory of `lane` past `obstacles`, or where it got stuck.
pub fn plan(lane: &Lane, obstacles: &mut [Obstacle]) -> Result<Trajectory, Stuck> {
    let last = lane.last();
    obstacles.sort_by(|a, b| a.from.total_cmp(&b.from));
    let longest = obstacles.iter().map(|o| o.to - o.from).fold(0.0, f64::max);
    // Stops: the start, the end, and the grid point before every other robot's zone.
    let mut stops: Vec<usize> = vec![0, last];
    let mut reach_of: rustc_hash::FxHashMap<u32, f64> = Default::default();
    for o in obstacles.iter() {
        let reach = reach_of.entry(o.by).or_insert(f64::NEG_INFINITY);
        // A zone's first box only: the robot stops before another robot's zone, not in it.
        if o.from > *reach + 1.0 && o.from >= 1.0 {
            stops.push((o.from.ceil() as usize - 1).min(last));
        }
        *reach = reach.max(o.to);
    }
    stops.sort_unstable();
    stops.dedup();
    let mut busy_at: Vec<Vec<(f64, f64)>> = vec![Vec::new(); stops.len()];
    for o in obstacles.iter() {
        let first = stops.partition_point(|&s| (s as f64) < o.from);
        for (i, &s) in stops.iter().enumerate().skip(first) {
            if s as f64 > o.to {
                break;
            }
            busy_at[i].push(o.busy);
        }
    }
    let safe: Vec<Vec<(f64, f64)>> = busy_at.iter_mut().map(|b| safe_intervals(b)).collect();
    let end = stops.len() - 1;
    let in_the_way = |at: usize, t: f64| -> Stuck {
        let g = stops[at] as f64;
        let ahead = obstacles.iter().filter(|o| o.to > g && o.busy.1 > t).min_by(|a, b| a.from.total_cmp(&b.from));
        match ahead {
            Some(o) => Stuck { by: o.by, at: o.from.max(g), t: o.busy.0.max(t) },
            None => Stuck { by: obstacles.first().map_or(0, |o| o.by), at: g, t },
        }
    };
    if safe[0].first().is_none_or(|s| s.0 > 0.0) {
        return Err(in_the_way(0, 0.0));
    }
    let h: Vec<f64> =
        stops.iter().map(|&s| if s == last { 0.0 } else { lane.move_time(s, last, last as f64) }).collect();
    let mut best: Vec<Vec<f64>> = safe.iter().map(|s| vec![f64::INFINITY; s.len()]).collect();
    let mut states = vec![State { stop: 0, interval: 0, parent: None }];
    best[0][0] = 0.0;
    let mut heap = BinaryHeap::new();
    heap.push(Node { f: h[0], g: 0.0, id: 0 });
    let mut farthest = (0usize, 0.0f64);
    let mut forbidden: Vec<(f64, f64)> = Vec::new();
    let mut expansions = 0;
    while let Some(Node { g: arrived, id, .. }) = heap.pop() {
        let State { stop, interval, .. } = states[id];
        if best[stop][interval] < arrived {
            continue;
        }
        if stop == end {
            return Ok(trajectory_of(lane, &stops, &states, id));
        }
        expansions += 1;
        if expansions > MAX_EXPANSIONS {
            break;
        }
        if stop > farthest.0 || (stop == farthest.0 && arrived > farthest.1) {
            farthest = (stop, arrived);
        }
        let leave_by = safe[stop][interval].1;
        let sp = stops[stop];
        for target in (stop + 1..(stop + 1 + NEAR_TARGETS).min(end)).chain(std::iter::once(end)) {
            let sq = stops[target];
            let moving = lane.moving(sp, sq);
            let duration = moving.duration();
            forbidden.clear();
            let first = obstacles.partition_point(|o| o.from < sp as f64 - longest - 1.0);
            for o in &obstacles[first..] {
                if o.from > sq as f64 {
                    break;
                }
                if o.to < sp as f64 {
                    continue;
                }
                let t_in = moving.time_at(o.from);
                let t_out = moving.time_at(o.to);
                forbidden.push((o.busy.0 - t_out, o.busy.1 - t_in));
            }
            forbidden.sort_by(|a, b| a.0.total_cmp(&b.0));
            for (j, &(open, close)) in safe[target].iter().enumerate() {
                // At the end it stands for good: only the last interval, if it has no end.
                if target == end && close != f64::INFINITY {
                    continue;
                }
                let lo = arrived.max(open - duration);
                let hi = leave_by.min(close - duration);
                if lo > hi {
                    continue;
                }
                let Some(departure) = earliest_free(&forbidden, lo, hi) else { continue };
                let arrival = departure + duration;
                if arrival < best[target][j] {
                    best[target][j] = arrival;
                    states.push(State { stop: target, interval: j, parent: Some((id, departure)) });
                    heap.push(Node { f: arrival + h[target], g: arrival, id: states.len() - 1 });
                }
            }
        }
    }
    Err(in_the_way(farthest.0, farthest.1))
}

fn trajectory_of(lane: &Lane, stops: &[usize], states: &[State], mut id: usize) -> Trajectory {
    let mut moves = Vec::new();
    while let Some((parent, departure)) = states[id].parent {
        moves.push((stops[states[parent].stop], stops[states[id].stop], departure));
        id = parent;
    }
    let mut trajectory = Trajectory::standing(0.0);
    for &(p, q, departure) in moves.iter().rev() {
        trajectory.push_move(lane, p, q, departure);
    }
    trajectory
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn safe_intervals_are_the_gaps_between_busy_times() {
        let mut busy = vec![(5.0, 6.0), (1.0, 2.0), (1.5, 3.0)];
        assert_eq!(safe_intervals(&mut busy), vec![(0.0, 1.0), (3.0, 5.0), (6.0, f64::INFINITY)]);
        let mut parked = vec![(0.0, 1.0), (4.0, f64::INFINITY)];
        assert_eq!(safe_intervals(&mut parked), vec![(1.0, 4.0)]);
        assert_eq!(earliest_free(&[(1.0, 2.0), (2.0, 3.0), (5.0, 6.0)], 1.5, 10.0), Some(3.0));
        assert_eq!(earliest_free(&[(1.0, 2.0)], 0.5, 10.0), Some(0.5));
        assert_eq!(earliest_free(&[(0.0, 20.0)], 0.5, 10.0), None);
    }
}
