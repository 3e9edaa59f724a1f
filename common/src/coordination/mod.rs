//! Coordination in time of robots that drive on their own paths (SPEC §1, §2: robots that move
//! independently). Every robot keeps its path as written; the coordinator gives it a time
//! scaling of it (where along it to stand, for how long, and how to move between such points
//! within its own speed, acceleration and steering limits) so that every pair of footprints
//! stays at least `clearance` apart at every instant, and the last robot arrives early.
//!
//! The method is prioritised planning with safe intervals along each path:
//! - [`conflicts`]: for every pair of lanes, the pairs of grid points at which their footprints
//!   would be too close, cut into boxes of the coordination diagram;
//! - robots are planned one after another: a robot whose start is in another's way before it,
//!   a robot whose end is in another's way after it, and otherwise the longest drive first
//!   ([`conflicts::Conflicts::precedences`]); each box against a robot
//!   planned before becomes a stretch of the lane that is taken while that robot is in its
//!   part of the box ([`search`]), and the robot's fastest time scaling past them is found by a
//!   safe-interval search with exact departure windows;
//! - a robot that cannot be planned is moved to the front and everything replanned, a few
//!   times; then the coordinator refuses, naming the robot, the one in its way, the place and
//!   the time;
//! - every schedule is checked again, independently ([`check`]: exact gaps of the footprints
//!   at instants every 5 mm of motion), before it is returned: a colliding schedule is never
//!   returned.
//!
//! What it gives away: a pair of grid points counts as too close where their gap is less than the
//! clearance plus half of each lane's sweep between grid points (so that every position between
//! grid points is covered): two robots on straight lanes at the 5 cm grid stay 5 cm more than the
//! clearance apart where they would pass side by side. Robots stand only at their start, their
//! end and before other robots' zones, and move between such stops from rest to rest.
//!
//! Pure: no I/O, no clock; allocation at planning time only.

pub mod check;
pub mod conflicts;
pub mod footprint;
pub mod lane;
pub mod search;
pub mod trajectory;

pub use check::{check, survey, Survey};
pub use footprint::{Footprint, Posed};
pub use lane::Lane;
pub use trajectory::Trajectory;

use conflicts::{ConflictBox, Conflicts};
use search::Obstacle;
use std::collections::BinaryHeap;

/// How often an unplannable robot is moved to the front and everything replanned.
pub const MAX_RESTARTS: usize = 8;
/// Time (s) added before and after every stretch another robot takes.
pub const TIME_MARGIN: f64 = 1e-3;

/// A coordinated schedule: one trajectory per lane, in the lanes' order.
#[derive(Debug, Clone)]
pub struct Schedule {
    /// Per robot, in the order of the lanes given.
    pub trajectories: Vec<Trajectory>,
    /// When the last robot arrives (s).
    pub makespan: f64,
    /// The smallest gap between two footprints over the schedule, as checked (m; infinite if no
    /// two came within 0.25 m of the clearance).
    pub min_gap: f64,
    /// Restarts with another order it took.
    pub restarts: usize,
}

/// Two robots too close: who, where and when.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("robots '{a}' and '{b}' come {gap:.3} m close near ({x:.2}, {y:.2}) at t = {t:.2} s")]
pub struct Conflict {
    /// One robot.
    pub a: String,
    /// The other.
    pub b: String,
    /// Their gap (m).
    pub gap: f64,
    /// Where (Σ_I, m): midway between them.
    pub x: f64,
    /// Where (Σ_I, m).
    pub y: f64,
    /// When (s).
    pub t: f64,
}

/// Why no schedule was found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CoordinationError {
    /// Bad input.
    #[error("{0}")]
    Input(String),
    /// A robot found no way past another.
    #[error(
        "robot '{robot}' cannot get past robot '{by}' on its path: it gets no further than \
         ({x:.2}, {y:.2}), where '{by}' is in its way from t = {t:.2} s (clearance {clearance} m)"
    )]
    Blocked {
        /// The robot that could not be planned.
        robot: String,
        /// The robot in its way.
        by: String,
        /// The farthest point it reached (Σ_I, m).
        x: f64,
        /// The farthest point it reached (Σ_I, m).
        y: f64,
        /// From when the other robot is in the way there (s).
        t: f64,
        /// The clearance asked for (m).
        clearance: f64,
    },
    /// Two robots' start or end poses are too close for any schedule.
    #[error("robots '{a}' and '{b}': their {what} are only {gap:.3} m apart (clearance {clearance} m)")]
    TooClose {
        /// One robot.
        a: String,
        /// The other.
        b: String,
        /// "start poses" or "end poses".
        what: &'static str,
        /// Their gap (m).
        gap: f64,
        /// The clearance asked for (m).
        clearance: f64,
    },
    /// The independent check found a collision in a schedule the search produced (never
    /// returned as a schedule).
    #[error("the coordinated schedule failed its check: {0}")]
    Check(Conflict),
}

/// A time scaling for every lane that keeps every pair of footprints `clearance` (m) apart,
/// checked by [`check`] before it is returned.
pub fn coordinate(lanes: &[Lane], clearance: f64) -> Result<Schedule, CoordinationError> {
    coordinate_with(lanes, clearance, search::plan)
}

/// [`coordinate`] with `plan` as the search of one lane past its obstacles (a test gives it a
/// wrong one: its schedule must not be returned).
fn coordinate_with(
    lanes: &[Lane],
    clearance: f64,
    mut plan: impl FnMut(&Lane, &mut [Obstacle]) -> Result<Trajectory, search::Stuck>,
) -> Result<Schedule, CoordinationError> {
    if !(clearance.is_finite() && clearance >= 0.0) {
        return Err(CoordinationError::Input(format!("clearance {clearance} m: must be finite and not negative")));
    }
    if lanes.is_empty() {
        return Err(CoordinationError::Input("no robots to coordinate".into()));
    }
    if lanes.len() > u32::MAX as usize / 2 {
        return Err(CoordinationError::Input(format!("{} robots: too many", lanes.len())));
    }
    for (what, at) in [("start poses", 0.0), ("end poses", f64::INFINITY)] {
        let standing: Vec<Trajectory> = lanes.iter().map(|l| Trajectory::standing(at.min(l.last() as f64))).collect();
        if let Some(c) = survey(lanes, &standing, clearance, true).first {
            return Err(CoordinationError::TooClose { a: c.a, b: c.b, what, gap: c.gap, clearance });
        }
    }
    let conflicts = Conflicts::of(lanes, clearance);
    let mut order = priorities(lanes, &conflicts.precedences(lanes));
    let mut restarts = 0;
    let mut boxes: Vec<ConflictBox> = Vec::new();
    let mut obstacles: Vec<Obstacle> = Vec::new();
    'restart: loop {
        let mut planned: Vec<Option<Trajectory>> = vec![None; lanes.len()];
        for (rank, &r) in order.iter().enumerate() {
            boxes.clear();
            for &o in conflicts.neighbours(r) {
                if planned[o as usize].is_some() {
                    conflicts.boxes(r, o as usize, &mut boxes);
                }
            }
            obstacles.clear();
            obstacles.extend(boxes.iter().filter_map(|b| {
                let theirs = planned[b.other as usize].as_ref()?;
                let busy = (
                    theirs.reaches(b.theirs.0 as f64 - 0.5) - TIME_MARGIN,
                    theirs.leaves(b.theirs.1 as f64 + 0.5) + TIME_MARGIN,
                );
                (busy.1 >= busy.0 && busy.0 < f64::INFINITY).then_some(Obstacle {
                    from: b.own.0 as f64 - 0.5,
                    to: b.own.1 as f64 + 0.5,
                    busy,
                    by: b.other,
                })
            }));
            match plan(&lanes[r], &mut obstacles) {
                Ok(t) => planned[r] = Some(t),
                Err(stuck) => {
                    if restarts < MAX_RESTARTS && rank > 0 {
                        restarts += 1;
                        order.remove(rank);
                        order.insert(0, r);
                        continue 'restart;
                    }
                    let at = lanes[r].pose(stuck.at);
                    return Err(CoordinationError::Blocked {
                        robot: lanes[r].name.clone(),
                        by: lanes[stuck.by as usize].name.clone(),
                        x: at.x,
                        y: at.y,
                        t: stuck.t,
                        clearance,
                    });
                }
            }
        }
        let trajectories: Vec<Trajectory> = planned.into_iter().flatten().collect();
        let min_gap = check(lanes, &trajectories, clearance).map_err(CoordinationError::Check)?;
        let makespan = trajectories.iter().map(Trajectory::arrival).fold(0.0, f64::max);
        return Ok(Schedule { trajectories, makespan, min_gap, restarts });
    }
}

/// The order robots are planned in: every precedence (earlier, later) kept where they allow it,
/// and among the robots free to go next the longest drive first. Where precedences form a
/// cycle, the longest drive among the robots left goes next.
fn priorities(lanes: &[Lane], precedences: &[(u32, u32)]) -> Vec<usize> {
    let n = lanes.len();
    let mut waiting_for = vec![0usize; n];
    let mut after: Vec<Vec<usize>> = vec![Vec::new(); n];
    for &(a, b) in precedences {
        waiting_for[b as usize] += 1;
        after[a as usize].push(b as usize);
    }
    let mut done = vec![false; n];
    let mut order = Vec::with_capacity(n);
    let mut ready: BinaryHeap<ByDuration> =
        (0..n).filter(|&r| waiting_for[r] == 0).map(|r| ByDuration(r, lanes)).collect();
    while order.len() < n {
        let next = match ready.pop() {
            Some(ByDuration(r, _)) if !done[r] => r,
            Some(_) => continue,
            None => match (0..n).filter(|&r| !done[r]).map(|r| ByDuration(r, lanes)).max() {
                Some(ByDuration(r, _)) => r,
                None => break,
            },
        };
        done[next] = true;
        order.push(next);
        for &b in &after[next] {
            waiting_for[b] = waiting_for[b].saturating_sub(1);
            if waiting_for[b] == 0 && !done[b] {
                ready.push(ByDuration(b, lanes));
            }
        }
    }
    order
}

/// A robot ordered by the duration of its drive alone (longest first, then lowest index).
struct ByDuration<'a>(usize, &'a [Lane]);

impl PartialEq for ByDuration<'_> {
    fn eq(&self, other: &Self) -> bool {
        self.0 == other.0
    }
}

impl Eq for ByDuration<'_> {}

impl Ord for ByDuration<'_> {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.1[self.0].duration().total_cmp(&self.1[other.0].duration()).then(other.0.cmp(&self.0))
    }
}

impl PartialOrd for ByDuration<'_> {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

#[cfg(test)]
mod tests;
