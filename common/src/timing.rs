//! The drives' time grid (SPEC §8): the one source of truth for the position loop's 0.4 ms tick,
//! the 256-step limit of a position-table row (so T_d ≤ 102.4 ms), and the delay between a row
//! written and the drive standing at it.

/// The drive's position loop period (µs): every cycle time is a whole number of these ticks.
pub const PT_TICK_US: u32 = 400;
/// The most interpolation steps (ticks) of one position-table row (MP[4] ≤ 256).
pub const MAX_STEPS_PER_ROW: u32 = 256;
/// The longest cycle time (µs): 256 × 0.4 ms = 102.4 ms.
pub const MAX_CYCLE_US: u32 = PT_TICK_US * MAX_STEPS_PER_ROW;
/// Cycles between a row written just in time and the drive standing at it: the drive's
/// third-order interpolation reaches a row about three cycles after it is written.
pub const INTERPOLATION_LAG_CYCLES: u32 = 3;

/// Why a cycle time cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("cycle time {cycle_us} µs must be a whole number of 0.4 ms steps, from 0.4 ms to 102.4 ms")]
pub struct CycleTimeError {
    /// The refused cycle time (µs).
    pub cycle_us: u64,
}

/// Interpolation steps per row (MP[4] = N with T_d = N × 0.4 ms) for a cycle time of
/// `cycle_us` µs.
pub fn steps_per_row(cycle_us: u64) -> Result<u32, CycleTimeError> {
    if cycle_us == 0 || !cycle_us.is_multiple_of(PT_TICK_US as u64) || cycle_us > MAX_CYCLE_US as u64 {
        return Err(CycleTimeError { cycle_us });
    }
    Ok((cycle_us / PT_TICK_US as u64) as u32)
}

/// Cycles between a CiA 402 CSP target written and the drive standing at it: it takes effect at
/// the next SYNC and is reached, interpolated across one communication cycle, at the one after.
pub const CSP_LAG_CYCLES: u32 = 2;

/// Cycles from the cycle a command is issued for to its effect in the measured wheel motion,
/// for a driver that writes `lead_rows` rows ahead of the one the drive reads next.
pub fn drive_lag_cycles(lead_rows: u64) -> usize {
    INTERPOLATION_LAG_CYCLES as usize + lead_rows as usize
}

/// Cycles from the cycle a command is issued for to its effect in the measured motion of an
/// axis of profile `profile`: position-time tables lag by their interpolation and the lead rows
/// ([`drive_lag_cycles`]); a CSP target has no rows to lead by ([`CSP_LAG_CYCLES`]).
pub fn profile_lag_cycles(profile: crate::model::DriveProfile, lead_rows: u64) -> usize {
    match profile {
        crate::model::DriveProfile::ElmoPt => drive_lag_cycles(lead_rows),
        crate::model::DriveProfile::Cia402Csp => CSP_LAG_CYCLES as usize,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cycle_times_on_the_grid() {
        assert_eq!(steps_per_row(400), Ok(1));
        assert_eq!(steps_per_row(100_000), Ok(250));
        assert_eq!(steps_per_row(102_400), Ok(256));
        for bad in [0, 399, 1000, 102_800, u64::MAX] {
            assert_eq!(steps_per_row(bad), Err(CycleTimeError { cycle_us: bad }));
        }
        assert_eq!(drive_lag_cycles(3), 6);
        assert_eq!(drive_lag_cycles(1), 4);
    }
}
