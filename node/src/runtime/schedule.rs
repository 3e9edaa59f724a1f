//! When time-triggered commands run (SPEC §2, §9): the master's choice of the align and start
//! instants, and every node's check that an instant is safe to accept. Plain functions of master
//! times in µs, unit-tested; the actor only supplies the clock.

use mprd_common::messages::{Refusal, Settings};
use mprd_common::timing::PT_TICK_US;

/// The master's schedule of one drive: how far ahead it schedules (µs) and the cycle (µs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Schedule {
    /// How far ahead of now a time-triggered command is scheduled (µs).
    pub lead_us: u64,
    /// The cycle time T_d (µs).
    pub cycle_us: u64,
}

impl Schedule {
    /// The schedule of `settings` (or of the defaults, before any).
    pub fn of(settings: Option<&Settings>) -> Self {
        let s = settings.cloned().unwrap_or_default();
        Schedule { lead_us: s.schedule_lead_us as u64, cycle_us: s.cycle_us as u64 }
    }

    /// The align instant for a command given at master time `now_us`: at least the lead ahead,
    /// midway between two ticks of the drives' 0.4 ms position loop (their clocks are locked to
    /// master time), so that clock errors below 200 µs cannot split the robots over two ticks.
    /// The cycle grid (T_d a multiple of 0.4 ms) keeps that phase.
    pub fn align_at(&self, now_us: u64) -> u64 {
        let tick = PT_TICK_US as u64;
        now_us.saturating_add(self.lead_us).div_ceil(tick) * tick + tick / 2
    }

    /// The start instant for a command given at `now_us` after align at `align_at_us`: on the
    /// cycle grid of align, at least the lead ahead, and not before `min_cycles` align cycles
    /// (the formation must have turned and pre-steered).
    pub fn start_at(&self, now_us: u64, align_at_us: u64, min_cycles: u64) -> u64 {
        let td = self.cycle_us.max(1);
        let earliest = now_us.saturating_add(self.lead_us);
        let k = earliest.saturating_sub(align_at_us).div_ceil(td).max(min_cycles);
        align_at_us.saturating_add(k.saturating_mul(td))
    }

    /// The first drive cycle (counted from align at `align_at_us`) of a start at `at_us`; a
    /// start off the cycle grid of align is refused.
    pub fn start_cycle(&self, at_us: u64, align_at_us: u64) -> Result<u64, Refusal> {
        let td = self.cycle_us.max(1);
        if at_us < align_at_us || !(at_us - align_at_us).is_multiple_of(td) {
            return Err(Refusal::Deadline("start time is not on the cycle grid of align".into()));
        }
        Ok((at_us - align_at_us) / td)
    }
}

/// Whether a node may accept a time-triggered command at master time `at_us`, with master time
/// now `now_us` known to ± `uncertainty_us`: the uncertainty within `settings`' bound, and the
/// instant at least two cycles plus the uncertainty ahead.
pub fn deadline_ok(at_us: u64, now_us: f64, uncertainty_us: f64, settings: &Settings) -> Result<(), Refusal> {
    if uncertainty_us.is_nan() || uncertainty_us > settings.max_uncertainty_us {
        return Err(Refusal::Deadline(format!(
            "clock uncertainty {uncertainty_us:.0} µs exceeds the allowed {:.0} µs",
            settings.max_uncertainty_us
        )));
    }
    let margin = 2.0 * settings.cycle_us as f64 + uncertainty_us;
    if (at_us as f64) < now_us + margin {
        return Err(Refusal::Deadline(format!(
            "deadline {at_us} µs is only {:.1} ms ahead",
            (at_us as f64 - now_us) / 1000.0
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: Schedule = Schedule { lead_us: 300_000, cycle_us: 20_000 };

    #[test]
    fn align_lies_midway_between_position_loop_ticks_and_a_lead_ahead() {
        let at = S.align_at(1_000_123);
        assert_eq!(at % 400, 200);
        assert!((1_300_123..1_300_123 + 600).contains(&at), "{at}");
    }

    #[test]
    fn start_is_on_the_align_grid_a_lead_ahead_and_after_the_align_cycles() {
        let align = 1_000_200;
        // Asked right after align: the align cycles decide.
        assert_eq!(S.start_at(1_000_300, align, 50), align + 50 * 20_000);
        // Asked late: the lead decides, rounded up to the grid.
        let at = S.start_at(3_000_000, align, 50);
        assert!((at - align).is_multiple_of(20_000) && (3_300_000..3_320_000).contains(&at), "{at}");
        assert_eq!(S.start_cycle(at, align), Ok((at - align) / 20_000));
        assert!(S.start_cycle(at + 1, align).is_err());
        assert!(S.start_cycle(align - 20_000, align).is_err());
    }

    #[test]
    fn a_deadline_needs_a_good_clock_and_two_cycles_of_margin() {
        let s = Settings::default();
        assert!(deadline_ok(2_000_000, 1_000_000.0, 100.0, &s).is_ok());
        assert!(deadline_ok(1_030_000, 1_000_000.0, 100.0, &s).is_err(), "less than two cycles ahead");
        assert!(deadline_ok(2_000_000, 1_000_000.0, 5000.0, &s).is_err(), "clock too uncertain");
        assert!(deadline_ok(2_000_000, 1_000_000.0, f64::NAN, &s).is_err(), "no usable estimate");
    }
}
