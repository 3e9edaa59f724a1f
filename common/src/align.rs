//! The *align* sequence (SPEC §2, §7): turn the formation about p0,m from the heading it stands
//! at to the start heading the drive mode needs, then pre-steer every wheel for the first motion
//! of the drive, so that rolling starts at once when the drive starts.
//!
//! Three phases, one command per cycle of T_d:
//! 1. steer for the turn (wheels tangent to circles about p0,m; no rolling),
//! 2. the turn: a trapezoidal profile in θ whose per-cycle steps sum exactly to the turn angle,
//! 3. pre-steer for the start direction (no rolling) until the drive starts.
//!
//! Without a turn (the formation already stands at the start heading) only phase 3 remains.

use crate::twist::{wrap_angle, Twist};

/// Turns smaller than this (rad) are skipped.
pub const MIN_TURN: f64 = 1e-3;

/// Limits of the align turn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AlignLimits {
    /// Largest turn rate |θ̇| of the formation (rad/s).
    pub turn_rate: f64,
    /// Largest turn acceleration |θ̈| (rad/s²).
    pub turn_accel: f64,
    /// Time (s) the slowest wheel needs to steer through any angle the sequence asks for.
    pub steer_time: f64,
}

impl Default for AlignLimits {
    fn default() -> Self {
        AlignLimits { turn_rate: 0.5, turn_accel: 1.0, steer_time: 0.8 }
    }
}

/// One align cycle's command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AlignStep {
    /// ξ_m (at p0,m in Σ_R,m): the motion to steer for, or to execute.
    pub xi: Twist,
    /// Whether the wheels roll (the turn) or only steer.
    pub roll: bool,
}

/// The align sequence of one drive.
#[derive(Debug, Clone, PartialEq)]
pub struct AlignPlan {
    steer_cycles: usize,
    turn: Vec<f64>,
    start: Twist,
}

impl AlignPlan {
    /// The sequence that turns from heading `from` to `to` (rad, Σ_I) and then pre-steers for
    /// `start` (the first motion of the drive, in Σ_R,m), with cycles of `dt` s.
    pub fn new(from: f64, to: f64, start: Twist, dt: f64, limits: AlignLimits) -> Self {
        let steer_cycles = (limits.steer_time.max(0.0) / dt).ceil() as usize;
        let angle = wrap_angle(to - from);
        let turn = if angle.abs() < MIN_TURN || dt.is_nan() || dt <= 0.0 {
            Vec::new()
        } else {
            turn_profile(angle, limits.turn_rate, limits.turn_accel, dt)
        };
        AlignPlan { steer_cycles, turn, start }
    }

    /// Whether the sequence turns the formation.
    pub fn turns(&self) -> bool {
        !self.turn.is_empty()
    }

    /// The fewest align cycles before the drive may start: the wheels must be steered for it.
    pub fn cycles(&self) -> usize {
        if self.turns() {
            2 * self.steer_cycles + self.turn.len()
        } else {
            self.steer_cycles
        }
    }

    /// The command of align cycle `k` (counted from the align instant); after the sequence,
    /// pre-steering for the start continues.
    pub fn step(&self, k: usize) -> AlignStep {
        let pre_steer = AlignStep { xi: self.start, roll: false };
        if !self.turns() {
            return pre_steer;
        }
        let sign = self.turn.iter().sum::<f64>().signum();
        if k < self.steer_cycles {
            AlignStep { xi: Twist::new(0.0, 0.0, sign), roll: false }
        } else if let Some(&omega) = self.turn.get(k - self.steer_cycles) {
            AlignStep { xi: Twist::new(0.0, 0.0, omega), roll: true }
        } else {
            pre_steer
        }
    }
}

/// Per-cycle turn rates (rad/s) of a trapezoidal (or triangular) profile through `angle` rad:
/// each is the mean rate over its cycle, so that Σ ω_k·dt = angle exactly.
fn turn_profile(angle: f64, rate: f64, accel: f64, dt: f64) -> Vec<f64> {
    let (rate, accel) = (rate.abs().max(1e-6), accel.abs().max(1e-6));
    let d = angle.abs();
    // Ramp time and peak rate: a triangle when the angle is too small to reach `rate`.
    let (t_ramp, peak) =
        if d < rate * rate / accel { ((d / accel).sqrt(), (d * accel).sqrt()) } else { (rate / accel, rate) };
    let t_cruise = (d - peak * t_ramp) / peak;
    let total = 2.0 * t_ramp + t_cruise.max(0.0);
    let position = |t: f64| -> f64 {
        let t = t.clamp(0.0, total);
        if t < t_ramp {
            0.5 * accel * t * t
        } else if t < t_ramp + t_cruise {
            0.5 * peak * t_ramp + peak * (t - t_ramp)
        } else {
            let left = total - t;
            d - 0.5 * accel * left * left
        }
    };
    let n = (total / dt).ceil().max(1.0) as usize;
    (0..n).map(|k| angle.signum() * (position((k + 1) as f64 * dt) - position(k as f64 * dt)) / dt).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_turn_sums_to_the_angle_within_the_limits() {
        let limits = AlignLimits { turn_rate: 0.5, turn_accel: 1.0, steer_time: 0.5 };
        for angle in [0.3, -0.4636, 2.0, -3.0] {
            let plan = AlignPlan::new(0.2, 0.2 + angle, Twist::new(0.3, 0.0, 0.0), 0.01, limits);
            assert!(plan.turns());
            let steps: Vec<AlignStep> = (0..plan.cycles()).map(|k| plan.step(k)).collect();
            let turned: f64 = steps.iter().filter(|s| s.roll).map(|s| s.xi.omega * 0.01).sum();
            assert!((turned - wrap_angle(angle)).abs() < 1e-9, "{turned} vs {angle}");
            assert!(steps.iter().filter(|s| s.roll).all(|s| s.xi.vx == 0.0 && s.xi.vy == 0.0), "a turn in place");
            let rates: Vec<f64> = steps.iter().filter(|s| s.roll).map(|s| s.xi.omega).collect();
            assert!(rates.iter().all(|w| w.abs() <= 0.5 + 1e-9), "rate limit");
            assert!(rates.windows(2).all(|w| (w[1] - w[0]).abs() <= 1.0 * 0.01 + 1e-9), "accel limit");
            // The wheels steer before and after the turn, and the sequence ends pre-steered.
            assert!(!steps[0].roll && !steps[steps.len() - 1].roll);
            assert_eq!(plan.step(plan.cycles() + 10), AlignStep { xi: Twist::new(0.3, 0.0, 0.0), roll: false });
        }
    }

    #[test]
    fn no_turn_means_pre_steering_only() {
        let plan = AlignPlan::new(1.0, 1.0 + 1e-4, Twist::new(0.0, 0.2, 0.0), 0.02, AlignLimits::default());
        assert!(!plan.turns());
        assert_eq!(plan.cycles(), 40);
        assert!((0..100).all(|k| plan.step(k) == AlignStep { xi: Twist::new(0.0, 0.2, 0.0), roll: false }));
    }

    #[test]
    fn the_turn_goes_the_short_way_round() {
        let plan = AlignPlan::new(3.0, -3.0, Twist::ZERO, 0.01, AlignLimits::default());
        let turned: f64 = (0..plan.cycles()).map(|k| plan.step(k)).filter(|s| s.roll).map(|s| s.xi.omega * 0.01).sum();
        assert!((turned - (2.0 * std::f64::consts::PI - 6.0)).abs() < 1e-9);
    }
}
