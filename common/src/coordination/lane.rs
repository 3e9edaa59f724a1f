//! One robot's path for the coordinator: its poses on a grid of arc length, the speed its own
//! limits allow there, and the time of a move from rest at one grid point to rest at another.

use super::footprint::Footprint;
use super::CoordinationError;
use crate::path::{rest_to_rest, DriveMode, Path, SpeedProfile};
use crate::twist::{wrap_angle, Pose2};

/// Arc-length step of a lane's grid (m).
pub const STEP: f64 = 0.05;

/// A robot on its path: poses at grid points 0..=n (every [`STEP`] or a little less), Σ_I.
#[derive(Debug, Clone)]
pub struct Lane {
    /// The robot's name.
    pub name: String,
    footprint: Footprint,
    poses: Vec<Pose2>,
    /// The fastest speed at each grid point on a drive from the start to the end without a stop
    /// (m/s): the path's own profile, 0 at both ends.
    free: Vec<f64>,
    /// `prefix[k]`: time from point 0 to point k at the `free` speeds (s).
    prefix: Vec<f64>,
    /// Grid step (m).
    step: f64,
    accel: f64,
    decel: f64,
    /// Grid cells it takes to reach the top speed from rest, and to stop from it.
    head: usize,
    tail: usize,
    /// The most a footprint corner moves between two neighbouring grid points (m).
    sweep: f64,
    /// Contact zones (grid positions): up to `contact.0` from the start (robots that part), and
    /// from `contact.1` to the end (robots that join); see [`Lane::with_contact`].
    contact: (f64, f64),
}

impl Lane {
    /// The lane of robot `name` with `footprint` along `path` (Σ_I), θ by `mode`.
    pub fn new(name: &str, footprint: Footprint, path: &Path, mode: DriveMode) -> Result<Lane, CoordinationError> {
        let length = path.length();
        if !(length.is_finite() && length > 0.0) {
            return Err(CoordinationError::Input(format!("robot '{name}': its path has no length")));
        }
        let profile = SpeedProfile::new(path, mode);
        let cells = ((length / STEP).ceil() as usize).max(2);
        let step = length / cells as f64;
        let poses: Vec<Pose2> = (0..=cells)
            .map(|k| {
                let p = path.pose_at(k as f64 * step);
                Pose2::new(p.x, p.y, mode.theta(p))
            })
            .collect();
        let mut free: Vec<f64> = (0..=cells).map(|k| profile.speed_at(k as f64 * step).max(1e-3)).collect();
        rest_to_rest(&mut free, step, path.accel, path.decel);
        let v_max = free.iter().copied().fold(0.0, f64::max);
        let cells_to = |a: f64| ((v_max * v_max / (2.0 * a * step)).ceil() as usize + 1).min(cells);
        let radius = footprint.radius();
        let sweep = poses
            .windows(2)
            .map(|w| (w[1].x - w[0].x).hypot(w[1].y - w[0].y) + radius * wrap_angle(w[1].theta - w[0].theta).abs())
            .fold(0.0, f64::max);
        let mut lane = Lane {
            name: name.to_string(),
            footprint,
            poses,
            free,
            prefix: Vec::new(),
            step,
            accel: path.accel,
            decel: path.decel,
            head: cells_to(path.accel),
            tail: cells_to(path.decel),
            sweep,
            contact: (-1.0, f64::INFINITY),
        };
        let mut prefix = Vec::with_capacity(cells + 1);
        let mut t = 0.0;
        prefix.push(t);
        for k in 0..cells {
            t += lane.segment(lane.free[k], lane.free[k + 1]);
            prefix.push(t);
        }
        lane.prefix = prefix;
        Ok(lane)
    }

    /// This lane with contact zones: within `head` (m along the path) of its start, and within
    /// `tail` of its end, its robot may come closer than the clearance to another robot in the
    /// same zone of its own lane (robots that part after a coupled phase, robots that join
    /// for the next; `None`: no such zone).
    pub fn with_contact(mut self, head: Option<f64>, tail: Option<f64>) -> Lane {
        let last = self.last() as f64;
        self.contact = (
            head.map_or(-1.0, |h| (h.max(0.0) / self.step).min(last)),
            tail.map_or(f64::INFINITY, |t| (last - t.max(0.0) / self.step).max(0.0)),
        );
        self
    }

    /// Whether robots at grid positions `g` on this lane and `h` on `other` are exempt from the
    /// clearance: both in the contact zone at their start, or both in the one at their end.
    pub fn in_contact(&self, g: f64, other: &Lane, h: f64) -> bool {
        (g <= self.contact.0 && h <= other.contact.0) || (g >= self.contact.1 && h >= other.contact.1)
    }

    /// Whether this lane has a contact zone.
    pub fn has_contact(&self) -> bool {
        self.contact.0 >= 0.0 || self.contact.1.is_finite()
    }

    /// The robot's footprint.
    pub fn footprint(&self) -> &Footprint {
        &self.footprint
    }

    /// The last grid point (the end of the path).
    pub fn last(&self) -> usize {
        self.poses.len() - 1
    }

    /// The grid step (m).
    pub fn step(&self) -> f64 {
        self.step
    }

    /// The most a footprint corner moves between two neighbouring grid points (m).
    pub fn sweep(&self) -> f64 {
        self.sweep
    }

    /// The drive's duration alone on its path, unhindered (s).
    pub fn duration(&self) -> f64 {
        self.prefix[self.last()]
    }

    /// The fastest speed anywhere on the lane (m/s).
    pub fn top_speed(&self) -> f64 {
        self.free.iter().copied().fold(0.0, f64::max)
    }

    /// The pose at grid position `g` (a fractional grid index), Σ_I.
    pub fn pose(&self, g: f64) -> Pose2 {
        let last = self.last();
        let g = g.clamp(0.0, last as f64);
        let i = (g.floor() as usize).min(last - 1);
        let u = g - i as f64;
        let (a, b) = (self.poses[i], self.poses[i + 1]);
        let dt = wrap_angle(b.theta - a.theta);
        Pose2::new(a.x + (b.x - a.x) * u, a.y + (b.y - a.y) * u, a.theta + dt * u)
    }

    /// The pose at grid point `k`, Σ_I.
    pub fn pose_at_point(&self, k: usize) -> Pose2 {
        self.poses[k.min(self.last())]
    }

    /// The start pose, Σ_I.
    pub fn start(&self) -> Pose2 {
        self.poses[0]
    }

    /// The end pose, Σ_I.
    pub fn end(&self) -> Pose2 {
        self.poses[self.last()]
    }

    /// Time to cross one cell between speeds `a` and `b` (m/s) at constant acceleration (s).
    fn segment(&self, a: f64, b: f64) -> f64 {
        if a + b > 1e-12 {
            2.0 * self.step / (a + b)
        } else {
            // From rest to rest within one cell.
            (2.0 * self.step / self.accel).sqrt() + (2.0 * self.step / self.decel).sqrt()
        }
    }

    /// The speed at grid point `k` on a move from rest at `p` to rest at `q` (m/s).
    fn move_speed(&self, p: usize, q: usize, k: usize) -> f64 {
        let up = (2.0 * self.accel * (k - p) as f64 * self.step).sqrt();
        let down = (2.0 * self.decel * (q - k) as f64 * self.step).sqrt();
        self.free[k].min(up).min(down)
    }

    /// A move from rest at grid point `p` to rest at `q` (`p < q`), for its times.
    pub fn moving(&self, p: usize, q: usize) -> Move<'_> {
        let mid_lo = (p + self.head).min(q);
        let mid_hi = q.saturating_sub(self.tail).max(mid_lo);
        let mut m = Move { lane: self, p, q, mid_lo, mid_hi, head: 0.0, through_mid: 0.0, total: 0.0 };
        m.head = m.explicit(p, mid_lo);
        m.through_mid = m.head + self.prefix[mid_hi] - self.prefix[mid_lo];
        m.total = m.through_mid + m.explicit(mid_hi, q);
        m
    }

    /// Time (s) of a move from rest at `p` to rest at `q` to reach grid position `g` (clamped
    /// to `p..=q`; linear between grid points, as a [`super::Trajectory`] moves).
    pub fn move_time(&self, p: usize, q: usize, g: f64) -> f64 {
        self.moving(p, q).time_at(g)
    }

    /// The times (s, from departure) at grid points `p..=q` of a move from rest to rest.
    pub fn move_times(&self, p: usize, q: usize) -> Vec<f64> {
        let mut t = 0.0;
        let mut out = Vec::with_capacity(q - p + 1);
        out.push(t);
        for i in p..q {
            t += self.segment(self.move_speed(p, q, i), self.move_speed(p, q, i + 1));
            out.push(t);
        }
        out
    }
}

/// A move along a lane from rest at one grid point to rest at another: when it passes where.
/// Constant time per question where the move runs at the lane's `free` speeds (between its
/// acceleration and its braking).
#[derive(Debug, Clone, Copy)]
pub struct Move<'a> {
    lane: &'a Lane,
    p: usize,
    q: usize,
    mid_lo: usize,
    mid_hi: usize,
    /// Time to `mid_lo` (s).
    head: f64,
    /// Time to `mid_hi` (s).
    through_mid: f64,
    /// Time to `q` (s).
    total: f64,
}

impl Move<'_> {
    fn explicit(&self, from: usize, to: usize) -> f64 {
        let l = self.lane;
        (from..to).map(|i| l.segment(l.move_speed(self.p, self.q, i), l.move_speed(self.p, self.q, i + 1))).sum()
    }

    /// The move's duration (s).
    pub fn duration(&self) -> f64 {
        self.total
    }

    /// Time (s) to reach grid point `k` (`p ≤ k ≤ q`).
    fn time_to_point(&self, k: usize) -> f64 {
        if k <= self.mid_lo {
            self.explicit(self.p, k)
        } else if k <= self.mid_hi {
            self.head + self.lane.prefix[k] - self.lane.prefix[self.mid_lo]
        } else {
            self.through_mid + self.explicit(self.mid_hi, k)
        }
    }

    /// Time (s) to reach grid position `g` (clamped to the move; linear between grid points).
    pub fn time_at(&self, g: f64) -> f64 {
        let g = g.clamp(self.p as f64, self.q as f64);
        let k = (g.floor() as usize).min(self.q);
        let t = self.time_to_point(k);
        if k == self.q {
            return t;
        }
        t + (self.time_to_point(k + 1) - t) * (g - k as f64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::path::Piece;

    fn straight(length: f64) -> Lane {
        let path = Path::new(Pose2::new(0.0, 0.0, 0.0), vec![Piece::Line { length }], 0.5, 0.5, 0.5).expect("path");
        let cell = Footprint::of_cells(&[[0.0, 0.0]]).expect("one cell");
        Lane::new("r", cell, &path, DriveMode::FixedTheta(0.0)).expect("lane")
    }

    #[test]
    fn a_move_takes_as_long_as_its_speed_profile_says() {
        let lane = straight(4.0);
        // 0.5 m/s, 0.5 m/s²: 1 s up, 1 s down over 0.25 m each, 3.5 m at 0.5 m/s in 7 s.
        assert!((lane.duration() - 9.0).abs() < 0.01, "{}", lane.duration());
        let last = lane.last();
        for (p, q) in [(0, last), (3, 40), (10, 11), (0, 2), (17, 70)] {
            let times = lane.move_times(p, q);
            for k in p..=q {
                let fast = lane.move_time(p, q, k as f64);
                assert!((fast - times[k - p]).abs() < 1e-9, "{p}→{q} at {k}: {fast} vs {}", times[k - p]);
            }
        }
        // A short move never reaches the top speed: 2·√(d/a).
        let d = 10.0 * lane.step();
        let t = lane.move_time(0, 10, 10.0);
        assert!((t - 2.0 * (d / 0.5f64).sqrt()).abs() < 0.02, "{t}");
    }
}
