//! The row accounting of one axis's cyclic position table (SPEC §8), as a pure value: which
//! absolute rows (1-based, growing; the drive's row is `(row − 1) mod 10 + 1`) have been
//! written, which of them hold a setpoint of their own, and how many rows the drive has read.
//! From that it decides which rows a cycle must write — the next row, any a late writer
//! skipped, and the guard copy behind it — and detects rows the drive read before they were
//! written (replayed from the previous lap) or that were only guard copies (held).
//!
//! No I/O and no clock: the driver feeds it the drive's table read pointer (TPDO1) and the rows
//! due by master time since the armed begin, and sends the rows it returns.

/// Rows of the cyclic PT table (MP[1] = 1 … MP[2] = 10).
pub const TABLE_ROWS: u64 = 10;

/// Rows the drive reads when it begins (the segment 1→2 and its look-ahead row 3).
pub const ROWS_AT_BEGIN: u64 = 3;

/// Values kept per row for the following check and for rewrites (a power of two above the
/// table's ten rows plus the lead).
const HISTORY: usize = 16;

/// What a cycle asks of one axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RowCommand {
    /// No setpoint this cycle: the rows repeat the last value (the axis holds).
    Hold,
    /// A position (counts) for the row: steering.
    Position(f64),
    /// A step (counts) added to the row before: wheel speed integrated over one cycle.
    Step(f64),
}

/// Rows the drive read without a setpoint of their own, found by one observation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Missed {
    /// Rows read that were never written: the drive replayed rows of the previous lap.
    Replayed(u64),
    /// Rows read that held only guard copies: the axis stood still for them.
    Held(u64),
}

impl Missed {
    /// The number of rows.
    pub fn rows(self) -> u64 {
        match self {
            Missed::Replayed(n) | Missed::Held(n) => n,
        }
    }
}

/// What [`RowLedger::write`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct WriteReport {
    /// Rows filled that a late writer had skipped.
    pub filled: u64,
    /// Whether the ledger resynchronised to the drive (it had read unwritten rows) and held.
    pub resynchronised: bool,
}

/// The row accounting of one axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RowLedger {
    written: u64,
    setpoint_row: u64,
    consumed: u64,
    last_head: Option<u16>,
    /// The value (counts, unrounded) of each absolute row, by row number modulo [`HISTORY`].
    history: [f64; HISTORY],
    /// The value of the last row written.
    last_value: f64,
}

impl Default for RowLedger {
    fn default() -> Self {
        RowLedger {
            written: 0,
            setpoint_row: 0,
            consumed: 0,
            last_head: None,
            history: [0.0; HISTORY],
            last_value: 0.0,
        }
    }
}

/// The drive's row number (1 to 10) of absolute row `row` (≥ 1).
pub fn row_index(row: u64) -> u16 {
    ((row.max(1) - 1) % TABLE_ROWS + 1) as u16
}

impl RowLedger {
    /// Rows written so far (absolute).
    pub fn written(&self) -> u64 {
        self.written
    }

    /// Rows the drive has read (absolute).
    pub fn consumed(&self) -> u64 {
        self.consumed
    }

    /// The last row holding a setpoint of its own.
    pub fn setpoint_row(&self) -> u64 {
        self.setpoint_row
    }

    /// The table was prefilled with `prefill` rows of `position` (counts) before the begin.
    pub fn arm(&mut self, prefill: u64, position: f64) {
        *self = RowLedger {
            written: prefill,
            setpoint_row: prefill,
            consumed: 0,
            last_head: None,
            history: [position; HISTORY],
            last_value: position,
        };
    }

    /// A fresh read pointer `head` (1–10, from the TPDO1 of this cycle's SYNC), with the rows
    /// the drive has read by now according to the time since the begin, `rows_by_time`: the
    /// pointer alone cannot tell laps of the table apart, so a writer held for a lap or more is
    /// corrected by whole laps. Returns the rows read without a setpoint, if any.
    pub fn observe_head(&mut self, head: u16, rows_by_time: Option<u64>) -> Option<Missed> {
        match self.last_head {
            Some(last) => {
                self.consumed += (head as i64 - last as i64).rem_euclid(TABLE_ROWS as i64) as u64;
                if let Some(by_time) = rows_by_time {
                    let laps = (by_time as f64 - self.consumed as f64) / TABLE_ROWS as f64;
                    if laps >= 0.5 {
                        self.consumed += laps.round() as u64 * TABLE_ROWS;
                    }
                }
            }
            // The head leaves row 1 when the drive begins and has read rows 1 to 3.
            None if head != 1 => {
                self.consumed = ROWS_AT_BEGIN + (head as u64 + TABLE_ROWS - 1 - ROWS_AT_BEGIN) % TABLE_ROWS
            }
            // Still on row 1: the drive has not begun yet by its own clock (a few hundred µs of
            // clock error can put this cycle's SYNC just before the begin). With the begin armed
            // it reads rows 1 to 3 the moment it begins, so they are spent already: this cycle's
            // setpoint goes after them, not into the rows the drive interpolates first.
            None => {
                if rows_by_time.is_some() {
                    self.consumed = self.consumed.max(ROWS_AT_BEGIN);
                }
                return None;
            }
        }
        if self.consumed > 0 {
            self.last_head = Some(head);
        }
        if self.consumed > self.written {
            Some(Missed::Replayed(self.consumed - self.written))
        } else if self.consumed > self.setpoint_row {
            // The drive reached guard copies: it held position for those rows (no old row was
            // replayed, but the axis stood still).
            let held = self.consumed - self.setpoint_row;
            self.setpoint_row = self.consumed;
            Some(Missed::Held(held))
        } else {
            None
        }
    }

    /// No fresh read pointer this cycle (a late TPDO1): the rows the drive has read follow from
    /// the time-triggered schedule, and the pointer it would have reported goes with them.
    pub fn observe_late(&mut self, rows_by_time: Option<u64>) {
        if let (Some(by_time), Some(_)) = (rows_by_time, self.last_head) {
            if by_time > self.consumed {
                self.consumed = by_time;
                self.last_head = Some((by_time % TABLE_ROWS + 1) as u16);
            }
        }
    }

    /// The value (counts) of the row the drive is interpolating from, once it runs and while
    /// that row is known: what the axis should be near (the following check).
    pub fn interpolating_from(&self) -> Option<f64> {
        (self.consumed >= ROWS_AT_BEGIN && self.consumed <= self.written + 1)
            .then(|| self.history[((self.consumed - 2) % HISTORY as u64) as usize])
    }

    /// Whether this cycle sets the next row (`lead` rows ahead) for the first time — not again,
    /// as a cycle repeated before the drive moved on does: only then is a late write an underrun.
    pub fn first_setting(&self, lead: u64) -> bool {
        self.consumed + 1 + lead > self.setpoint_row
    }

    /// The absolute row this cycle's setpoint goes to, `lead` rows ahead of the next one read.
    pub fn next_row(&self, lead: u64) -> u64 {
        self.consumed + 1 + lead
    }

    /// The rows of one cycle for `command`, `lead` rows ahead of the row the drive reads next,
    /// plus a guard copy behind them if `guard`: `emit(row, value)` gets each row (1–10) and
    /// its value (counts). `position` (counts) is where the axis stands, for resynchronising.
    ///
    /// Rows a writer late by two or more cycles left untouched are filled too (one row per
    /// cycle of motion), else the drive would replay them from the previous lap. A step row
    /// continues from the row before it — also when this cycle rewrites a row already set, as
    /// a writer catching up after a stall does: repeating a cycle never adds its step twice.
    pub fn write(
        &mut self,
        command: RowCommand,
        lead: u64,
        guard: bool,
        position: i32,
        mut emit: impl FnMut(u16, f64),
    ) -> WriteReport {
        let resynchronised = self.consumed > self.written;
        if resynchronised {
            // The drive read rows that were never written (it replayed old ones): resynchronise
            // and hold where the axis actually is.
            self.written = self.consumed;
            self.last_value = position as f64;
        }
        let row = self.next_row(lead);
        let first = (self.written + 1).max(self.consumed + 1).min(row);
        let slot = |r: u64| (r % HISTORY as u64) as usize;
        let mut value =
            if !resynchronised && first <= self.setpoint_row { self.history[slot(first - 1)] } else { self.last_value };
        for r in first..=row {
            value = match command {
                RowCommand::Position(p) => p,
                RowCommand::Step(step) => value + step,
                RowCommand::Hold => value,
            };
            self.last_value = value;
            self.history[slot(r)] = value;
            emit(row_index(r), value);
            self.written = self.written.max(r);
            self.setpoint_row = self.setpoint_row.max(r);
        }
        if guard {
            self.history[slot(row + 1)] = value;
            emit(row_index(row + 1), value);
            self.written = self.written.max(row + 1);
        }
        WriteReport { filled: row - first, resynchronised }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Writes one cycle and returns the rows emitted.
    fn cycle(l: &mut RowLedger, command: RowCommand, lead: u64) -> (Vec<(u16, f64)>, WriteReport) {
        let mut rows = Vec::new();
        let r = l.write(command, lead, true, 0, |row, v| rows.push((row, v)));
        (rows, r)
    }

    /// The head pointer after the drive has read `consumed` rows.
    fn head(consumed: u64) -> u16 {
        (consumed % TABLE_ROWS + 1) as u16
    }

    #[test]
    fn a_writer_in_time_writes_one_row_and_its_guard_per_cycle_without_underruns() {
        let mut l = RowLedger::default();
        l.arm(ROWS_AT_BEGIN + 1 + 1, 100.0);
        for k in 0..40u64 {
            let consumed = ROWS_AT_BEGIN + k;
            assert_eq!(l.observe_head(head(consumed), Some(consumed)), None, "cycle {k}");
            let (rows, r) = cycle(&mut l, RowCommand::Step(10.0), 1);
            assert_eq!(r, WriteReport::default());
            // The setpoint row two ahead of the one read next, then its guard copy.
            assert_eq!(rows.len(), 2, "cycle {k}: {rows:?}");
            assert_eq!(rows[0].0, row_index(consumed + 2));
            assert_eq!(rows[0].1, rows[1].1);
            assert_eq!(rows[0].1, 100.0 + 10.0 * (k + 1) as f64);
        }
    }

    #[test]
    fn a_cycle_that_runs_just_before_the_drive_begins_writes_after_the_rows_read_at_begin() {
        let mut l = RowLedger::default();
        l.arm(ROWS_AT_BEGIN + 1 + 2, 100.0);
        // The drive's clock is a little behind: its pointer is still on row 1 at this SYNC.
        assert_eq!(l.observe_head(1, Some(ROWS_AT_BEGIN)), None);
        let (rows, _) = cycle(&mut l, RowCommand::Position(200.0), 2);
        // Not row 3, which the drive interpolates towards the moment it begins.
        assert_eq!(rows.first().map(|r| r.0), Some(row_index(ROWS_AT_BEGIN + 1 + 2)), "{rows:?}");
        // It has begun by the next SYNC: the pointer is counted from the begin, as usual.
        assert_eq!(l.observe_head(head(ROWS_AT_BEGIN + 1), Some(ROWS_AT_BEGIN + 1)), None);
        assert_eq!(l.consumed(), ROWS_AT_BEGIN + 1);
        let (rows, _) = cycle(&mut l, RowCommand::Position(300.0), 2);
        assert_eq!(rows.first().map(|r| r.0), Some(row_index(ROWS_AT_BEGIN + 2 + 2)), "{rows:?}");
    }

    #[test]
    fn rows_a_late_writer_skipped_are_filled_and_a_repeated_cycle_adds_its_step_once() {
        let mut l = RowLedger::default();
        l.arm(5, 0.0);
        assert_eq!(l.observe_head(head(3), Some(3)), None);
        cycle(&mut l, RowCommand::Step(1.0), 1);
        // Two cycles skipped: the drive read on into the guard copy (held one row).
        assert_eq!(l.observe_head(head(6), Some(6)), Some(Missed::Held(1)));
        let (rows, r) = cycle(&mut l, RowCommand::Step(1.0), 1);
        assert_eq!(r.filled, 1, "{rows:?}");
        // Row 6 was the guard copy the axis stood on; rows 7 and 8 continue the motion.
        assert_eq!(rows.iter().map(|r| r.1).collect::<Vec<_>>(), vec![2.0, 3.0, 3.0]);
        // The same cycle run again before the drive moved on (catching up): no double step.
        let (again, r) = cycle(&mut l, RowCommand::Step(1.0), 1);
        assert_eq!(r.filled, 0);
        assert_eq!(again.iter().map(|r| r.1).collect::<Vec<_>>(), vec![3.0, 3.0]);
        assert!(!l.first_setting(1), "a repeated cycle does not set the row for the first time");
    }

    #[test]
    fn a_writer_held_for_laps_is_found_again_by_time_and_the_replay_is_reported() {
        let mut l = RowLedger::default();
        l.arm(5, 50.0);
        assert_eq!(l.observe_head(head(3), Some(3)), None);
        cycle(&mut l, RowCommand::Position(60.0), 1);
        // Held for 25 rows: the pointer moved 25 mod 10 = 5, the time says 28 read.
        let missed = l.observe_head(head(28), Some(28));
        assert_eq!(l.consumed(), 28);
        assert_eq!(missed, Some(Missed::Replayed(28 - 6)));
        let (rows, r) = cycle(&mut l, RowCommand::Position(70.0), 1);
        assert!(r.resynchronised);
        assert_eq!(rows.first().map(|r| r.0), Some(row_index(29)));
        assert_eq!(l.observe_head(head(29), Some(29)), None, "in step again");
    }

    #[test]
    fn a_late_answer_advances_by_the_schedule_and_holds_nothing() {
        let mut l = RowLedger::default();
        l.arm(5, 0.0);
        l.observe_head(head(3), Some(3));
        cycle(&mut l, RowCommand::Hold, 1);
        l.observe_late(Some(4));
        assert_eq!(l.consumed(), 4);
        let (rows, _) = cycle(&mut l, RowCommand::Hold, 1);
        assert_eq!(rows[0].0, row_index(6));
        assert_eq!(l.observe_head(head(5), Some(5)), None);
        assert_eq!(l.interpolating_from(), Some(0.0));
    }
}
