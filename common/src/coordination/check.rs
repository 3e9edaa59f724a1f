//! The independent check of a schedule: every pair of footprints at every sampled instant, by
//! their exact gap, with no use of the planner's conflict boxes.

use super::{Conflict, Lane, Trajectory};
use crate::twist::Pose2;
use std::collections::HashSet;

/// The farthest any robot moves between two sampled instants of the check (m).
pub const CHECK_MOTION: f64 = 0.005;

/// What driving all `trajectories` at once amounts to.
#[derive(Debug, Clone, PartialEq)]
pub struct Survey {
    /// The smallest gap between two footprints (m), exact where it is within 0.25 m of the
    /// clearance; infinite if no two came that near.
    pub min_gap: f64,
    /// Pairs of robots that came closer than the clearance somewhere.
    pub pairs_too_close: usize,
    /// The first time two robots came closer than the clearance.
    pub first: Option<Conflict>,
}

/// The instants the check samples: every [`CHECK_MOTION`] of the fastest robot, at most every
/// 10 ms, from 0 to the last arrival.
fn instants(lanes: &[Lane], trajectories: &[Trajectory]) -> impl Iterator<Item = f64> {
    let end = trajectories.iter().map(Trajectory::arrival).fold(0.0, f64::max);
    let v_max = lanes.iter().map(Lane::top_speed).fold(0.0, f64::max);
    let dt = if v_max > 0.0 { (CHECK_MOTION / v_max).min(0.01) } else { 0.01 };
    let steps = (end / dt).ceil() as usize;
    (0..=steps).map(move |k| (k as f64 * dt).min(end))
}

/// How much closer than the clearance pairs are looked at for the smallest gap (m).
const WATCH: f64 = 0.25;
/// The most cells the check's grid has (a bigger area gets bigger cells).
const MAX_CELLS: usize = 1 << 22;

/// A uniform grid of robot centres for the broad phase: a list per cell, linked through the
/// robots.
struct Buckets {
    origin: [f64; 2],
    cell: f64,
    width: usize,
    height: usize,
    head: Vec<u32>,
    next: Vec<u32>,
    at: Vec<usize>,
}

const NONE: u32 = u32::MAX;

impl Buckets {
    fn new(lanes: &[Lane], reach: f64) -> Buckets {
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for lane in lanes {
            for k in 0..=lane.last() {
                let p = lane.pose_at_point(k);
                lo = [lo[0].min(p.x), lo[1].min(p.y)];
                hi = [hi[0].max(p.x), hi[1].max(p.y)];
            }
        }
        let span = [(hi[0] - lo[0]).max(0.0), (hi[1] - lo[1]).max(0.0)];
        let mut cell = reach.max(1e-3);
        while ((span[0] / cell) as usize + 1) * ((span[1] / cell) as usize + 1) > MAX_CELLS {
            cell *= 2.0;
        }
        let (width, height) = ((span[0] / cell) as usize + 1, (span[1] / cell) as usize + 1);
        Buckets {
            origin: lo,
            cell,
            width,
            height,
            head: vec![NONE; width * height],
            next: vec![NONE; lanes.len()],
            at: vec![0; lanes.len()],
        }
    }

    fn cell_of(&self, x: f64, y: f64) -> (usize, usize) {
        let cx = (((x - self.origin[0]) / self.cell).max(0.0) as usize).min(self.width - 1);
        let cy = (((y - self.origin[1]) / self.cell).max(0.0) as usize).min(self.height - 1);
        (cx, cy)
    }

    fn fill(&mut self, poses: &[Pose2]) {
        for (i, p) in poses.iter().enumerate() {
            let (cx, cy) = self.cell_of(p.x, p.y);
            let c = cy * self.width + cx;
            self.at[i] = c;
            self.next[i] = self.head[c];
            self.head[c] = i as u32;
        }
    }

    fn clear(&mut self) {
        for &c in &self.at {
            self.head[c] = NONE;
        }
    }

    /// Every pair (i, j), i < j, in neighbouring cells.
    fn pairs(&self, poses: &[Pose2], mut visit: impl FnMut(usize, usize) -> bool) -> bool {
        for (i, p) in poses.iter().enumerate() {
            let (cx, cy) = self.cell_of(p.x, p.y);
            for y in cy.saturating_sub(1)..=(cy + 1).min(self.height - 1) {
                for x in cx.saturating_sub(1)..=(cx + 1).min(self.width - 1) {
                    let mut j = self.head[y * self.width + x];
                    while j != NONE {
                        if j as usize > i && !visit(i, j as usize) {
                            return false;
                        }
                        j = self.next[j as usize];
                    }
                }
            }
        }
        true
    }
}

/// Drives all `trajectories` of `lanes` at once and looks at every pair; stops at the first
/// pair closer than `clearance` (m) if `stop_at_first`.
pub fn survey(lanes: &[Lane], trajectories: &[Trajectory], clearance: f64, stop_at_first: bool) -> Survey {
    let mut out = Survey { min_gap: f64::INFINITY, pairs_too_close: 0, first: None };
    if lanes.len() != trajectories.len() {
        out.first = Some(Conflict {
            a: format!("{} robots", lanes.len()),
            b: format!("{} trajectories", trajectories.len()),
            gap: 0.0,
            x: 0.0,
            y: 0.0,
            t: 0.0,
        });
        return out;
    }
    let watch = clearance + WATCH;
    let r_max = lanes.iter().map(|l| l.footprint().radius()).fold(0.0, f64::max);
    let mut buckets = Buckets::new(lanes, 2.0 * r_max + watch);
    let mut poses: Vec<Pose2> = Vec::with_capacity(lanes.len());
    let mut at: Vec<f64> = Vec::with_capacity(lanes.len());
    let mut cursors = vec![0usize; lanes.len()];
    let mut too_close: HashSet<(usize, usize)> = HashSet::new();
    for t in instants(lanes, trajectories) {
        poses.clear();
        at.clear();
        for ((lane, tr), cursor) in lanes.iter().zip(trajectories).zip(cursors.iter_mut()) {
            let g = tr.at_from(t, cursor);
            at.push(g);
            poses.push(lane.pose(g));
        }
        buckets.fill(&poses);
        let go_on = buckets.pairs(&poses, |i, j| {
            let (fi, fj) = (lanes[i].footprint(), lanes[j].footprint());
            let (dx, dy) = (poses[i].x - poses[j].x, poses[i].y - poses[j].y);
            let reach = watch + fi.radius() + fj.radius();
            if dx * dx + dy * dy >= reach * reach || lanes[i].in_contact(at[i], &lanes[j], at[j]) {
                return true;
            }
            let gap = fi.at(poses[i]).gap(&fj.at(poses[j]));
            // Only gaps within the watch are exact minima: a larger one is seen only at the
            // instants the centres happen to come within reach, not at every instant.
            if gap <= watch {
                out.min_gap = out.min_gap.min(gap);
            }
            if gap < clearance && too_close.insert((i, j)) {
                out.pairs_too_close += 1;
                if out.first.is_none() {
                    out.first = Some(Conflict {
                        a: lanes[i].name.clone(),
                        b: lanes[j].name.clone(),
                        gap,
                        x: 0.5 * (poses[i].x + poses[j].x),
                        y: 0.5 * (poses[i].y + poses[j].y),
                        t,
                    });
                }
                return !stop_at_first;
            }
            true
        });
        buckets.clear();
        if !go_on {
            break;
        }
    }
    out
}

/// Checks `trajectories` (one per lane) with the exact `clearance` (m): the smallest gap (m),
/// or the first pair too close.
pub fn check(lanes: &[Lane], trajectories: &[Trajectory], clearance: f64) -> Result<f64, Conflict> {
    let s = survey(lanes, trajectories, clearance, true);
    match s.first {
        Some(c) => Err(c),
        None => Ok(s.min_gap),
    }
}
