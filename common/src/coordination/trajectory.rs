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
