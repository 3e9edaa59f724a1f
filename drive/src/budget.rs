//! The CAN bus budget of the control cycle: frames and bits per cycle for a number of wheel
//! cells, and the shortest cycle time T_d the bus allows (SPEC §7, §8).
//!
//! Per cycle the bus carries one SYNC (no data), one time stamp (4 bytes) and up to
//! [`HEARTBEATS_PER_CYCLE`] of the node's heartbeats (1 byte), and per wheel cell
//! (two axes) one TPDO1 per axis (8 bytes), and per axis `rows_per_axis` QP writes (8 bytes) each
//! answered by its echo (8 bytes). mprd writes two rows per axis per cycle: the setpoint and a
//! guard copy of it, so that a late cycle holds position instead of replaying an old row.
//! A CiA 402 CSP axis instead carries one TPDO1 (statusword and position, 6 bytes) and one
//! RPDO1 (controlword and target, 6 bytes) per cycle, with no answer ([`csp_cycle_budget`]).
//! Bits are worst case (maximum stuffing); T_d is rounded up to a whole number of 0.4 ms steps.

use crate::frame::CanFrame;

/// Step of the drive's position loop and PT interpolation (µs).
pub const STEP_US: f64 = mprd_common::timing::PT_TICK_US as f64;
/// Largest T_d (µs): 256 interpolation steps.
pub const MAX_CYCLE_US: f64 = mprd_common::timing::MAX_CYCLE_US as f64;

/// The bus load of one cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleBudget {
    /// Wheel cells on the bus.
    pub wheels: usize,
    /// Frames per cycle.
    pub frames: u32,
    /// Worst-case bits per cycle.
    pub bits: u32,
    /// Bus time per cycle at the bit rate (µs).
    pub bus_time_us: f64,
    /// Shortest T_d at 50 % bus load (µs, multiple of 0.4 ms).
    pub min_cycle_50_us: f64,
    /// Shortest T_d at 100 % bus load (µs, multiple of 0.4 ms).
    pub min_cycle_100_us: f64,
}

/// The node's heartbeats per cycle, at most: one per fifth of a consumer time of at least three
/// cycles ([`crate::heartbeat`]) is 5/3 per cycle, rounded up.
pub const HEARTBEATS_PER_CYCLE: u32 = 2;

fn round_up_to_step(us: f64) -> f64 {
    (us / STEP_US).ceil().max(1.0) * STEP_US
}

/// The budget of one cycle for `wheels` wheel cells at `bitrate` bit/s with `rows_per_axis`
/// table rows written per axis and cycle.
pub fn cycle_budget(wheels: usize, bitrate: u32, rows_per_axis: u32) -> CycleBudget {
    let per_axis_frames = 1 + 2 * rows_per_axis;
    budget(wheels, bitrate, per_axis_frames, CanFrame::worst_case_bits(8) * per_axis_frames)
}

/// The budget of one cycle for `wheels` wheel cells of CiA 402 CSP drives at `bitrate` bit/s.
pub fn csp_cycle_budget(wheels: usize, bitrate: u32) -> CycleBudget {
    budget(wheels, bitrate, 2, 2 * CanFrame::worst_case_bits(6))
}

fn budget(wheels: usize, bitrate: u32, per_axis_frames: u32, per_axis_bits: u32) -> CycleBudget {
    let axes = 2 * wheels as u32;
    let shared_frames = 2 + HEARTBEATS_PER_CYCLE;
    let shared_bits = CanFrame::worst_case_bits(0)
        + CanFrame::worst_case_bits(4)
        + HEARTBEATS_PER_CYCLE * CanFrame::worst_case_bits(1);
    let frames = shared_frames + axes * per_axis_frames;
    let bits = shared_bits + axes * per_axis_bits;
    let bus_time_us = bits as f64 * 1e6 / bitrate.max(1) as f64;
    CycleBudget {
        wheels,
        frames,
        bits,
        bus_time_us,
        min_cycle_50_us: round_up_to_step(2.0 * bus_time_us),
        min_cycle_100_us: round_up_to_step(bus_time_us),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_wheel_at_one_megabit() {
        let b = cycle_budget(1, 1_000_000, 2);
        // SYNC 55 + time stamp 95 + two heartbeats of 65 + 2 axes × 5 frames × 135 bits.
        assert_eq!(b.frames, 14);
        assert_eq!(b.bits, 55 + 95 + 2 * 65 + 2 * 5 * 135);
        assert!((b.bus_time_us - 1630.0).abs() < 1e-9);
        assert_eq!(b.min_cycle_100_us, 2000.0);
        assert_eq!(b.min_cycle_50_us, 3600.0);
    }

    #[test]
    fn a_csp_axis_costs_two_six_byte_frames() {
        let b = csp_cycle_budget(1, 1_000_000);
        assert_eq!(b.frames, 4 + 2 * 2);
        assert_eq!(b.bits, 55 + 95 + 2 * 65 + 2 * 2 * CanFrame::worst_case_bits(6));
        assert!(b.bits < cycle_budget(1, 1_000_000, 2).bits / 2);
    }

    #[test]
    fn grows_linearly_with_wheels() {
        let one = cycle_budget(1, 500_000, 1);
        let twelve = cycle_budget(12, 500_000, 1);
        let shared = 55 + 95 + 2 * 65;
        assert_eq!(twelve.bits - shared, 12 * (one.bits - shared));
    }
}
