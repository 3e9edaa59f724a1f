//! The simulated drive's cyclic position-time table: rows, their freshness (a row read again
//! before it was rewritten is stale: replayed), the read pointer, and the begin of the table
//! motion.

use super::{lock, Axis, MAX_ROWS};
use tokio::time::Instant;

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Motion {
    Hold,
    Jog {
        speed: f64,
    },
    PointToPoint {
        target: f64,
        speed: f64,
    },
    Table,
    /// Braking at the largest acceleration to standstill (the heartbeat consumer's quick stop).
    QuickStop,
    /// A CSP drive's move from `from` to `to` (true counts) in `steps` ticks, `step` done.
    Csp {
        from: f64,
        to: f64,
        step: u32,
        steps: u32,
    },
}

#[derive(Debug, Clone, Copy)]
pub(super) struct TableRun {
    pub(super) row: usize,
    pub(super) step: u32,
    pub(super) p: [f64; 4],
}

impl Axis {
    pub(super) fn next_row(&self, r: usize) -> usize {
        let (first, last) = (self.mp[1].max(1) as usize, (self.mp[2].max(1) as usize).min(MAX_ROWS));
        if r >= last || r < first {
            first
        } else {
            r + 1
        }
    }

    pub(super) fn read_row(&mut self, r: usize) -> f64 {
        let mut o = lock(&self.obs);
        o.rows_read += 1;
        if !self.fresh[r] {
            o.stale_rows += 1;
        }
        self.fresh[r] = false;
        self.rows[r] as f64
    }

    pub(super) fn head(&self) -> usize {
        match self.table {
            Some(t) => self.next_row(self.next_row(self.next_row(t.row))),
            None => self.start_row,
        }
    }

    pub(super) fn begin(&mut self, t: Instant) {
        let Some(motion) = self.pending.take() else { return };
        if !self.motor_on {
            return;
        }
        self.motion = motion;
        if motion == Motion::Table {
            let k = self.start_row.clamp(1, MAX_ROWS);
            let p0 = self.read_row(k);
            let k1 = self.next_row(k);
            let p1 = self.read_row(k1);
            let k2 = self.next_row(k1);
            let p2 = self.read_row(k2);
            self.table = Some(TableRun { row: k, step: 0, p: [p0, p0, p1, p2] });
            let mut o = lock(&self.obs);
            o.began_at = Some(t);
            o.pt_running = true;
        }
    }
}
