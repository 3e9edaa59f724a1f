//! Where a robot is on its lane when: the time scaling the coordinator gives a path.

use super::Lane;

/// A robot's position along its lane over time: knots (time in s, grid position), monotone in
/// both, linear between them; standing at the first before it and at the last after it.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    knots: Vec<(f64, f64)>,
}

impl Trajectory {
    /// A trajectory through `knots` (time in s, grid position), both non-decreasing; `None` if
    /// they are empty, not finite or not monotone.
    pub fn from_knots(knots: Vec<(f64, f64)>) -> Option<Trajectory> {
        let finite = knots.iter().all(|k| k.0.is_finite() && k.1.is_finite());
        let monotone = knots.windows(2).all(|w| w[1].0 >= w[0].0 && w[1].1 >= w[0].1);
        (!knots.is_empty() && finite && monotone).then_some(Trajectory { knots })
    }

    /// Standing at grid position `g` all the time.
    pub fn standing(g: f64) -> Trajectory {
        Trajectory { knots: vec![(0.0, g)] }
    }

    /// The knots (time in s, grid position).
    pub fn knots(&self) -> &[(f64, f64)] {
        &self.knots
    }

    /// The grid position at time `t` (s).
    pub fn at(&self, t: f64) -> f64 {
        let i = self.knots.partition_point(|k| k.0 <= t);
        if i == 0 {
            return self.knots[0].1;
        }
        if i == self.knots.len() {
            return self.knots[i - 1].1;
        }
        let (a, b) = (self.knots[i - 1], self.knots[i]);
        a.1 + (b.1 - a.1) * (t - a.0) / (b.0 - a.0)
    }

    /// The grid position at time `t` (s), for times that never decrease: `cursor` keeps the
    /// knot reached (start it at 0).
    pub fn at_from(&self, t: f64, cursor: &mut usize) -> f64 {
        while *cursor + 1 < self.knots.len() && self.knots[*cursor + 1].0 <= t {
            *cursor += 1;
        }
        let a = self.knots[*cursor];
        if t <= a.0 || *cursor + 1 == self.knots.len() {
            return a.1;
        }
        let b = self.knots[*cursor + 1];
        a.1 + (b.1 - a.1) * (t - a.0) / (b.0 - a.0)
    }

    /// The grid position every `dt` seconds from time 0, `samples` of them, moving as the
    /// lanes move: with constant acceleration across every grid cell, from rest after every
    /// stand (speeds continuous), where the knots' straight lines would jump in speed at every
    /// knot. What a robot's tracker follows.
    pub fn sampled(&self, dt: f64, samples: usize) -> Vec<f64> {
        let k = &self.knots;
        // Speed (grid points/s) at every knot: a cell of length l crossed in time t at constant
        // acceleration from speed v ends at 2l/t − v. A rest-to-rest move within one cell has
        // no such speed (it accelerates and brakes in the cell): it moves as a smooth step.
        let mut speed = vec![0.0; k.len()];
        let mut smooth = vec![false; k.len()];
        for i in 0..k.len().saturating_sub(1) {
            let (length, time) = (k[i + 1].1 - k[i].1, k[i + 1].0 - k[i].0);
            if length <= 0.0 || time <= 0.0 {
                continue;
            }
            let next = 2.0 * length / time - speed[i];
            if next >= -1e-6 * length / time {
                speed[i + 1] = next.max(0.0);
            } else {
                smooth[i] = true;
            }
        }
        let mut cursor = 0;
        (0..samples)
            .map(|n| {
                let t = n as f64 * dt;
                while cursor + 1 < k.len() && k[cursor + 1].0 <= t {
                    cursor += 1;
                }
                let a = k[cursor];
                if t <= a.0 || cursor + 1 == k.len() {
                    return a.1;
                }
                let b = k[cursor + 1];
                let (length, time, tau) = (b.1 - a.1, b.0 - a.0, t - a.0);
                let moved = if smooth[cursor] {
                    let u = tau / time;
                    length * u * u * (3.0 - 2.0 * u)
                } else {
                    let (va, vb) = (speed[cursor], speed[cursor + 1]);
                    va * tau + (vb - va) * tau * tau / (2.0 * time)
                };
                a.1 + moved.clamp(0.0, length)
            })
            .collect()
    }

    /// When the robot first is at or beyond grid position `g` (s; 0 if it starts there,
    /// infinite if it never gets there).
    pub fn reaches(&self, g: f64) -> f64 {
        let i = self.knots.partition_point(|k| k.1 < g);
        if i == 0 {
            return 0.0;
        }
        if i == self.knots.len() {
            return f64::INFINITY;
        }
        let (a, b) = (self.knots[i - 1], self.knots[i]);
        a.0 + (b.0 - a.0) * (g - a.1) / (b.1 - a.1)
    }

    /// The last instant the robot is at or before grid position `g` (s; infinite if it ends
    /// there or before).
    pub fn leaves(&self, g: f64) -> f64 {
        let i = self.knots.partition_point(|k| k.1 <= g);
        if i == self.knots.len() {
            return f64::INFINITY;
        }
        if i == 0 {
            return f64::NEG_INFINITY;
        }
        let (a, b) = (self.knots[i - 1], self.knots[i]);
        a.0 + (b.0 - a.0) * (g - a.1) / (b.1 - a.1)
    }

    /// When the robot stands at its end (s).
    pub fn arrival(&self) -> f64 {
        self.knots.last().map_or(0.0, |k| k.0)
    }

    /// Total time standing between the first and the last knot (s).
    pub fn waiting(&self) -> f64 {
        // A fold from +0: an empty f64 sum is -0.
        self.knots.windows(2).filter(|w| w[1].1 == w[0].1).map(|w| w[1].0 - w[0].0).fold(0.0, |a, b| a + b)
    }

    /// The trajectory of driving `lane` unhindered from time 0.
    pub fn unhindered(lane: &Lane) -> Trajectory {
        let times = lane.move_times(0, lane.last());
        Trajectory { knots: times.into_iter().enumerate().map(|(i, t)| (t, i as f64)).collect() }
    }

    /// Appends a move of `lane` from rest at grid point `p` at time `departure` (s) to rest
    /// at `q`.
    pub(super) fn push_move(&mut self, lane: &Lane, p: usize, q: usize, departure: f64) {
        let times = lane.move_times(p, q);
        self.knots.push((departure, p as f64));
        self.knots.extend(times.into_iter().enumerate().skip(1).map(|(i, t)| (departure + t, (p + i) as f64)));
        self.knots.dedup_by(|b, a| b.0 <= a.0 && b.1 == a.1);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_move_with_continuous_speed_through_the_knots() {
        let lane = {
            use crate::path::{DriveMode, Path, Piece};
            let path = Path::new(crate::Pose2::IDENTITY, vec![Piece::Line { length: 2.0 }], 0.3, 0.3, 0.3)
                .expect("a valid path");
            let footprint = super::super::Footprint::hull(&[[0.1, 0.1], [-0.1, 0.1], [0.0, -0.1]]).expect("a hull");
            Lane::new("a", footprint, &path, DriveMode::FixedTheta(0.0)).expect("a lane")
        };
        let mut t = Trajectory::standing(0.0);
        t.push_move(&lane, 0, 10, 1.0);
        t.push_move(&lane, 10, lane.last(), 4.0);
        let dt = 0.02;
        let g = t.sampled(dt, ((t.arrival() + 1.0) / dt) as usize);
        // It passes every knot (within one cycle's motion), stands before and after, and its
        // speed changes by at most the acceleration limit per cycle (plus rounding).
        for &(tk, gk) in t.knots() {
            let n = ((tk / dt).round() as usize).min(g.len() - 1);
            assert!((g[n] - gk).abs() <= 0.3 * dt / lane.step() + 1e-6, "knot ({tk}, {gk}): {}", g[n]);
        }
        let v: Vec<f64> = g.windows(2).map(|w| (w[1] - w[0]) * lane.step() / dt).collect();
        for w in v.windows(2) {
            assert!((w[1] - w[0]).abs() <= 0.3 * dt * 1.01 + 1e-9, "{w:?}");
        }
        assert!(v.iter().all(|&x| (0.0..=0.3 + 1e-9).contains(&x)));
        assert_eq!(g.last().copied(), Some(lane.last() as f64));
    }

    #[test]
    fn reaches_and_leaves_invert_the_motion() {
        let t = Trajectory::from_knots(vec![(0.0, 0.0), (1.0, 10.0), (3.0, 10.0), (4.0, 20.0)]).expect("monotone");
        assert_eq!(t.at(0.5), 5.0);
        assert_eq!(t.at(2.0), 10.0);
        assert_eq!(t.reaches(5.0), 0.5);
        assert_eq!(t.reaches(10.0), 1.0);
        assert_eq!(t.leaves(10.0), 3.0);
        assert_eq!(t.reaches(25.0), f64::INFINITY);
        assert_eq!(t.leaves(20.0), f64::INFINITY);
        assert_eq!(t.waiting(), 2.0);
        let mut cursor = 0;
        for k in 0..50 {
            let at = k as f64 * 0.1;
            assert_eq!(t.at_from(at, &mut cursor), t.at(at), "at {at}");
        }
        assert!(Trajectory::from_knots(vec![(0.0, 1.0), (1.0, 0.5)]).is_none());
        assert!(Trajectory::from_knots(vec![]).is_none());
    }
}
