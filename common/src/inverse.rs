//! Inverse kinematics (SPEC §6): from a chassis twist ξ_R (at p0 in Σ_R) to a steering angle and
//! a wheel speed for every wheel of one robot.
//!
//! For a wheel at (x, y) the contact point moves with v = (ẋ − θ̇·y, ẏ + θ̇·x); a working steered
//! wheel turns its rolling direction u = (sin(α+β), −cos(α+β)) along v, so
//! β = atan2(v_y, v_x) − (α − π/2) and ω = |v| / r. On top of that formula this module does what
//! the predecessor did not:
//! - standstill and the ICR never make a wheel snap: when every contact point of the robot moves
//!   slower than ε the robot stands (every wheel holds its angle, none is driven); otherwise a
//!   working wheel holds its angle only where it sits at the ICR, judged with the same relative
//!   tolerance as the rank decisions of the motion spaces (SPEC §3), so that a command in B never
//!   makes a wheel slide by more than that tolerance allows;
//! - optional flip (β ± π with −ω), decided once per robot with hysteresis so that all wheels agree;
//! - a configured steering range, and steering rate and acceleration limits;
//! - cosine scaling while the wheels are still steering towards their targets — applied to the
//!   whole robot (the smallest factor of any wheel), like desaturation, so wheels never fight;
//! - desaturation: if any wheel would exceed its speed limit the whole twist is scaled;
//! - fixed, blocked and swedish wheels get their speed from the rolling row and report the
//!   sliding residual the command forces on them.
//!
//! The solver has no hidden state: [`InverseKinematics::solve`] maps (previous state, twist, Δt) to
//! the next state, written into a caller-owned buffer. It does not allocate.

use crate::constraints::{rolling_row, sliding_row};
use crate::model::{MotionLimits, RobotModel, WheelKind, WheelMode};
use crate::subspace::DEFAULT_TOLERANCE;
use crate::twist::Twist;
use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// Settings of the inverse kinematics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkConfig {
    /// Standstill speed ε (m/s): when no contact point of the robot moves faster, the robot
    /// stands still (every wheel holds its angle and stops).
    pub epsilon: f64,
    /// Relative tolerance (SPEC §3) below which a moving robot's working wheel counts as sitting
    /// at the ICR and holds its angle: its contact speed at most this times the robot's fastest
    /// contact speed. The same tolerance as the motion spaces' rank decisions
    /// ([`DEFAULT_TOLERANCE`]), so that the IK and B agree on what slides.
    pub icr_tolerance: f64,
    /// Allow β ± π with −ω when that turns the steering less.
    pub flip: bool,
    /// The robot flips only when that saves more than this much steering (rad).
    pub flip_hysteresis: f64,
    /// Apply the model's steering rate and acceleration limits (needs Δt > 0).
    pub rate_limits: bool,
    /// Scale wheel speeds by cos(steering error) while wheels are still steering.
    pub cosine_scaling: bool,
}

impl Default for IkConfig {
    fn default() -> Self {
        IkConfig {
            epsilon: 1e-4,
            icr_tolerance: DEFAULT_TOLERANCE,
            flip: true,
            flip_hysteresis: 0.1,
            rate_limits: true,
            cosine_scaling: true,
        }
    }
}

impl IkConfig {
    /// Static targets only: no rate limits and no cosine scaling (for one-shot answers and tests).
    pub fn targets_only() -> Self {
        IkConfig { rate_limits: false, cosine_scaling: false, ..IkConfig::default() }
    }
}

/// The commanded state of one wheel after a solve.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WheelSetpoint {
    /// Cell id of the wheel.
    pub id: u32,
    /// Commanded steering angle β (rad, from the wheel's zero position; not wrapped, so that
    /// endless steering stays continuous).
    pub beta: f64,
    /// Steering rate β̇ (rad/s) of the command.
    pub beta_rate: f64,
    /// Where the steering is heading (rad): β once the rate limits allow.
    pub beta_target: f64,
    /// Commanded wheel speed ω (rad/s; positive moves the wheel along u(β)).
    pub omega: f64,
    /// Angle to command to the drive: β + β_os (rad).
    pub drive_angle: f64,
    /// Sliding speed (m/s) of the wheel across its axle under the commanded β.
    pub sliding: f64,
    /// Whether the drive motor is commanded (false for passive, free and blocked wheels).
    pub driven: bool,
}

/// The state the solver carries from one cycle to the next.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SteeringState {
    /// Whether the robot drives flipped (all wheels at β + π with −ω).
    pub flipped: bool,
    /// One setpoint per wheel, in model order.
    pub wheels: Vec<WheelSetpoint>,
}

/// Summary of one solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkReport {
    /// Desaturation factor applied to the whole twist (1 when no wheel hit its speed limit).
    pub scale: f64,
    /// Whether the robot stands still: no contact point moved faster than ε (m/s), so every
    /// wheel holds its angle and no wheel is driven ([`IkReport::executed`] is zero).
    pub standstill: bool,
    /// The fastest contact point's speed (m/s) under the desaturated twist, before holds: the
    /// scale against which the ICR (and so a wheel's allowed sliding) is judged.
    pub speed_scale: f64,
    /// Cosine factor applied to all wheel speeds (1 when all wheels are at their targets).
    pub cosine_scale: f64,
    /// Whether the robot is flipped.
    pub flipped: bool,
    /// Largest |sliding| of any wheel (m/s).
    pub max_sliding: f64,
    /// Wheels whose target lay outside the steering range and were clamped.
    pub out_of_range: usize,
}

impl IkReport {
    /// The twist the wheels execute for the command `xi` of this solve: `xi` desaturated, or
    /// zero when the robot stands still (same frame and units as `xi`).
    pub fn executed(&self, xi: Twist) -> Twist {
        if self.standstill {
            Twist::ZERO
        } else {
            xi.scaled(self.scale)
        }
    }
}

/// Bad input to [`InverseKinematics::solve`].
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum IkError {
    /// A state buffer does not have one entry per wheel.
    #[error("steering state has {given} wheels, the model has {expected}")]
    StateSize {
        /// Wheels in the model.
        expected: usize,
        /// Entries in the state.
        given: usize,
    },
    /// The twist has a NaN or infinite component.
    #[error("command twist is not finite")]
    NonFiniteTwist,
    /// Rate limits need a positive, finite time step.
    #[error("time step {0} s must be positive and finite")]
    BadTimeStep(f64),
}

#[derive(Debug, Clone, Copy)]
struct WheelGeometry {
    id: u32,
    kind: WheelKind,
    mode: WheelMode,
    x: f64,
    y: f64,
    l: f64,
    alpha: f64,
    beta: f64,
    offset: f64,
    radius: f64,
    roller_angle: f64,
    rest_beta: f64,
}

/// Inverse kinematics of one robot: precomputed wheel geometry, limits and settings.
#[derive(Debug, Clone)]
pub struct InverseKinematics {
    wheels: Vec<WheelGeometry>,
    limits: MotionLimits,
    config: IkConfig,
}

/// The representative of `angle` (mod 2π) closest to `reference`, inside `range` if given.
/// Returns the clamped value and `false` when no representative lies in the range.
fn nearest_representative(angle: f64, reference: f64, range: Option<(f64, f64)>) -> (f64, bool) {
    let k = ((reference - angle) / TAU).round();
    let best = angle + k * TAU;
    match range {
        None => (best, true),
        Some((lo, hi)) => {
            if (lo..=hi).contains(&best) {
                return (best, true);
            }
            // The nearest one is outside: try the neighbours on either side.
            let candidates = [best - TAU, best + TAU];
            let inside = candidates
                .iter()
                .copied()
                .filter(|c| (lo..=hi).contains(c))
                .min_by(|a, b| (a - reference).abs().total_cmp(&(b - reference).abs()));
            match inside {
                Some(c) => (c, true),
                None => (best.clamp(lo, hi), false),
            }
        }
    }
}

/// One rate- and acceleration-limited step of the steering from (β, β̇) towards `target`.
fn limited_step(beta: f64, rate: f64, target: f64, dt: f64, limits: &MotionLimits) -> (f64, f64) {
    let error = target - beta;
    if error == 0.0 && rate == 0.0 {
        return (beta, 0.0);
    }
    // Fastest rate from which the steering can still brake to a stop at the target.
    let braking = (2.0 * limits.steer_accel * error.abs()).sqrt();
    let wanted = error.signum() * limits.steer_rate.min(braking);
    let dv = (wanted - rate).clamp(-limits.steer_accel * dt, limits.steer_accel * dt);
    let new_rate = rate + dv;
    let step = new_rate * dt;
    if step.abs() >= error.abs() && step.signum() == error.signum() {
        (target, error / dt)
    } else {
        (beta + step, new_rate)
    }
}

impl InverseKinematics {
    /// The solver for `model` with `config`.
    pub fn new(model: &RobotModel, config: IkConfig) -> Self {
        let wheels = model
            .wheels
            .iter()
            .map(|w| WheelGeometry {
                id: w.id,
                kind: w.kind,
                mode: w.mode,
                x: w.x,
                y: w.y,
                l: w.l(),
                alpha: w.alpha(),
                beta: w.beta,
                offset: w.offset,
                radius: w.radius,
                roller_angle: w.roller_angle,
                rest_beta: w.rest_beta(),
            })
            .collect();
        InverseKinematics { wheels, limits: model.limits, config }
    }

    /// Treats wheel `index` (model order) as `wheel` from now on: a fault its robot classified
    /// during a drive ([`crate::model::Wheel::with_fault`]). False if there is no such wheel.
    /// Does not allocate.
    pub fn set_wheel(&mut self, index: usize, wheel: &crate::model::Wheel) -> bool {
        let Some(w) = self.wheels.get_mut(index) else { return false };
        w.kind = wheel.kind;
        w.mode = wheel.mode;
        w.beta = wheel.beta;
        w.rest_beta = wheel.rest_beta();
        true
    }

    /// Number of wheels.
    pub fn wheel_count(&self) -> usize {
        self.wheels.len()
    }

    /// The state at rest ([`crate::model::Wheel::rest_beta`]): every steerable wheel at β = 0, fixed
    /// and blocked ones at their angle.
    pub fn initial_state(&self) -> SteeringState {
        let wheels = self
            .wheels
            .iter()
            .map(|w| {
                let beta = w.rest_beta;
                WheelSetpoint {
                    id: w.id,
                    beta,
                    beta_target: beta,
                    drive_angle: beta + w.offset,
                    ..WheelSetpoint::default()
                }
            })
            .collect();
        SteeringState { flipped: false, wheels }
    }

    /// The speed (m/s) of the wheel's contact point under `xi`.
    fn contact_speed(w: &WheelGeometry, xi: Twist) -> f64 {
        let (vx, vy) = xi.point_velocity(w.x, w.y);
        vx.hypot(vy)
    }

    /// The wheel speed (rad/s) a driven wheel needs for `xi`, before flip and scaling.
    fn needed_speed(w: &WheelGeometry, xi: Twist) -> f64 {
        let v = xi.to_vector();
        match (w.kind, w.mode) {
            (WheelKind::Steered, WheelMode::Ok) => Self::contact_speed(w, xi) / w.radius,
            (WheelKind::Steered, WheelMode::SteerBlocked) | (WheelKind::Fixed, _) => {
                (rolling_row(w.l, w.alpha, w.beta) * v)[0] / w.radius
            }
            (WheelKind::Swedish, _) => {
                (rolling_row(w.l, w.alpha, w.beta + w.roller_angle) * v)[0] / (w.radius * w.roller_angle.cos())
            }
            _ => 0.0,
        }
    }

    /// Solves one cycle: from the previous state `prev`, the twist `xi` (at p0 in Σ_R) and the
    /// cycle time `dt` (s), writes the next state into `next` (which must have one entry per
    /// wheel, e.g. a clone of [`InverseKinematics::initial_state`]). Does not allocate.
    pub fn solve(
        &self,
        prev: &SteeringState,
        xi: Twist,
        dt: f64,
        next: &mut SteeringState,
    ) -> Result<IkReport, IkError> {
        let n = self.wheels.len();
        for given in [prev.wheels.len(), next.wheels.len()] {
            if given != n {
                return Err(IkError::StateSize { expected: n, given });
            }
        }
        if !xi.is_finite() {
            return Err(IkError::NonFiniteTwist);
        }
        if self.config.rate_limits && !(dt.is_finite() && dt > 0.0) {
            return Err(IkError::BadTimeStep(dt));
        }
        let cfg = &self.config;
        let range = self.limits.steer_range;

        // Desaturation: scale the whole twist so that no driven wheel exceeds its limit.
        let worst = self.wheels.iter().map(|w| Self::needed_speed(w, xi).abs()).fold(0.0, f64::max);
        let scale = if worst > self.limits.wheel_speed { self.limits.wheel_speed / worst } else { 1.0 };
        let xi = xi.scaled(scale);

        // Standstill and the ICR, judged once for the whole robot.
        let speed_scale = self.wheels.iter().map(|w| Self::contact_speed(w, xi)).fold(0.0, f64::max);
        let standstill = speed_scale < cfg.epsilon;
        let at_icr = |speed: f64| standstill || speed <= cfg.icr_tolerance * speed_scale;

        // Robot-level flip decision: the largest steering move of any moving wheel, both ways.
        let mut flipped = false;
        if cfg.flip {
            let mut cost = [0.0_f64; 2];
            for (w, p) in self.wheels.iter().zip(&prev.wheels) {
                if !(w.kind == WheelKind::Steered && w.mode == WheelMode::Ok) {
                    continue;
                }
                let (vx, vy) = xi.point_velocity(w.x, w.y);
                if at_icr(vx.hypot(vy)) {
                    continue;
                }
                let heading = vy.atan2(vx) - (w.alpha - FRAC_PI_2);
                for (side, c) in cost.iter_mut().enumerate() {
                    let (target, inside) = nearest_representative(heading + side as f64 * PI, p.beta, range);
                    let move_by = if inside { (target - p.beta).abs() } else { f64::INFINITY };
                    *c = c.max(move_by);
                }
            }
            let keep = usize::from(prev.flipped);
            let other = 1 - keep;
            flipped = if cost[other] + cfg.flip_hysteresis < cost[keep] { other == 1 } else { prev.flipped };
        }
        let sign = if flipped { -1.0 } else { 1.0 };

        // Steering of every wheel, and the speeds before cosine scaling.
        let mut out_of_range = 0;
        let mut cosine_scale: f64 = 1.0;
        let v = xi.to_vector();
        for ((w, p), s) in self.wheels.iter().zip(&prev.wheels).zip(next.wheels.iter_mut()) {
            let (vx, vy) = xi.point_velocity(w.x, w.y);
            let speed = vx.hypot(vy);
            let (target, omega, driven) = match (w.kind, w.mode) {
                (WheelKind::Steered, WheelMode::Ok) => {
                    if at_icr(speed) {
                        (p.beta_target, 0.0, true)
                    } else {
                        let heading = vy.atan2(vx) - (w.alpha - FRAC_PI_2) + if flipped { PI } else { 0.0 };
                        let (t, inside) = nearest_representative(heading, p.beta, range);
                        out_of_range += usize::from(!inside);
                        (t, sign * speed / w.radius, true)
                    }
                }
                (WheelKind::Steered, WheelMode::SteerBlocked) | (WheelKind::Fixed, _) => {
                    (w.beta, Self::needed_speed(w, xi), true)
                }
                (WheelKind::Steered, WheelMode::FreeSteerBlocked) => {
                    (w.beta, (rolling_row(w.l, w.alpha, w.beta) * v)[0] / w.radius, false)
                }
                (WheelKind::Swedish, _) => (w.beta, Self::needed_speed(w, xi), true),
                (WheelKind::Steered, WheelMode::WheelBlocked | WheelMode::Free) | (WheelKind::Castor, _) => {
                    (p.beta, 0.0, false)
                }
            };
            // A robot that stands still drives no wheel (every steered one holds: `at_icr`).
            let omega = if standstill { 0.0 } else { omega };
            let steerable = w.kind == WheelKind::Steered && w.mode == WheelMode::Ok;
            let (beta, beta_rate) = if steerable && cfg.rate_limits {
                limited_step(p.beta, p.beta_rate, target, dt, &self.limits)
            } else {
                (target, 0.0)
            };
            if steerable && cfg.cosine_scaling && omega != 0.0 {
                cosine_scale = cosine_scale.min((target - beta).cos().max(0.0));
            }
            let sliding = match (w.kind, w.mode) {
                _ if standstill => 0.0,
                (WheelKind::Swedish, _) | (WheelKind::Castor, _) | (WheelKind::Steered, WheelMode::Free) => 0.0,
                (WheelKind::Steered, WheelMode::WheelBlocked) => speed,
                _ => (sliding_row(w.l, w.alpha, beta) * v)[0],
            };
            *s = WheelSetpoint {
                id: w.id,
                beta,
                beta_rate,
                beta_target: target,
                omega,
                drive_angle: beta + w.offset,
                sliding,
                driven,
            };
        }
        let mut max_sliding: f64 = 0.0;
        for s in next.wheels.iter_mut() {
            if s.driven {
                s.omega *= cosine_scale;
            }
            max_sliding = max_sliding.max(s.sliding.abs());
        }
        next.flipped = flipped;
        Ok(IkReport { scale, standstill, speed_scale, cosine_scale, flipped, max_sliding, out_of_range })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model(text: &str) -> RobotModel {
        RobotModel::from_toml_str(text, "test").expect("valid test model")
    }

    fn single_wheel() -> RobotModel {
        model("name = \"w\"\n[[wheel]]\nid = 1\nkind = \"steered\"\nx = 0.0\ny = 0.0\noffset = -1.25\nradius = 0.05\n")
    }

    #[test]
    fn single_wheel_at_centre_matches_spec_formula() {
        // l = 0, α = 0: β = atan2(ẏ, ẋ) + π/2.
        let ik = InverseKinematics::new(&single_wheel(), IkConfig { flip: false, ..IkConfig::targets_only() });
        let prev = ik.initial_state();
        let mut next = prev.clone();
        ik.solve(&prev, Twist::new(0.3, 0.4, 0.0), 0.01, &mut next).expect("solves");
        let s = next.wheels[0];
        assert!((s.beta - (0.4f64.atan2(0.3) + FRAC_PI_2)).abs() < 1e-12);
        assert!((s.omega - 0.5 / 0.05).abs() < 1e-12);
        assert!((s.drive_angle - (s.beta - 1.25)).abs() < 1e-12);
    }

    #[test]
    fn zero_speed_holds_the_angle() {
        let ik = InverseKinematics::new(&single_wheel(), IkConfig::targets_only());
        let prev = ik.initial_state();
        let mut moving = prev.clone();
        ik.solve(&prev, Twist::new(0.0, 0.5, 0.0), 0.01, &mut moving).expect("solves");
        let mut stopped = moving.clone();
        ik.solve(&moving, Twist::ZERO, 0.01, &mut stopped).expect("solves");
        assert_eq!(stopped.wheels[0].beta, moving.wheels[0].beta);
        assert_eq!(stopped.wheels[0].omega, 0.0);
    }

    #[test]
    fn flip_turns_less_and_has_hysteresis() {
        let ik = InverseKinematics::new(&single_wheel(), IkConfig::targets_only());
        let prev = ik.initial_state(); // β = 0: rolling along −y
        let mut next = prev.clone();
        // Driving along +y needs β = π unflipped, or β = 0 flipped with −ω.
        ik.solve(&prev, Twist::new(0.0, 0.5, 0.0), 0.01, &mut next).expect("solves");
        assert!(next.flipped);
        assert!(next.wheels[0].beta.abs() < 1e-12 && next.wheels[0].omega < 0.0);
        // From β = 0 flipped, a direction just past the 90° boundary (unflipped would save
        // 0.06 rad of steering) does not flip back: hysteresis 0.1 rad.
        let mut again = next.clone();
        let phi: f64 = -0.03;
        ik.solve(&next, Twist::new(phi.cos(), phi.sin(), 0.0), 0.01, &mut again).expect("solves");
        assert!(again.flipped, "stays flipped within the hysteresis");
        // Further past the boundary (saves 0.4 rad) it flips back.
        let phi: f64 = -0.2;
        ik.solve(&next, Twist::new(phi.cos(), phi.sin(), 0.0), 0.01, &mut again).expect("solves");
        assert!(!again.flipped && again.wheels[0].omega > 0.0);
    }

    #[test]
    fn steering_range_is_respected() {
        let text = "name = \"w\"\n[limits]\nsteer_range = [-1.7, 1.7]\n[[wheel]]\nid = 1\nkind = \"steered\"\nx = 0.0\ny = 0.0\nradius = 0.05\n";
        let ik = InverseKinematics::new(&model(text), IkConfig { flip_hysteresis: 0.0, ..IkConfig::targets_only() });
        let mut state = ik.initial_state();
        // Sweep the direction around a full turn: β must stay within the range.
        for k in 0..=72 {
            let phi = k as f64 * TAU / 72.0;
            let mut next = state.clone();
            let r = ik.solve(&state, Twist::new(phi.cos(), phi.sin(), 0.0), 0.01, &mut next).expect("solves");
            assert_eq!(r.out_of_range, 0);
            assert!((-1.7..=1.7).contains(&next.wheels[0].beta), "β = {}", next.wheels[0].beta);
            state = next;
        }
    }

    #[test]
    fn rate_and_acceleration_limits_hold() {
        let ik = InverseKinematics::new(&single_wheel(), IkConfig { flip: false, ..IkConfig::default() });
        let limits = MotionLimits::default();
        let mut state = ik.initial_state();
        let dt = 0.01;
        let mut last_rate = 0.0;
        for _ in 0..200 {
            let mut next = state.clone();
            ik.solve(&state, Twist::new(-0.5, 0.0, 0.0), dt, &mut next).expect("solves");
            let w = next.wheels[0];
            assert!(w.beta_rate.abs() <= limits.steer_rate + 1e-9);
            assert!((w.beta_rate - last_rate).abs() <= limits.steer_accel * dt + 1e-9 || w.beta == w.beta_target);
            last_rate = w.beta_rate;
            state = next;
        }
        let w = state.wheels[0];
        assert!((w.beta - w.beta_target).abs() < 1e-12, "reaches the target");
    }

    #[test]
    fn cosine_scaling_slows_all_wheels_while_steering() {
        let ik = InverseKinematics::new(&single_wheel(), IkConfig { flip: false, ..IkConfig::default() });
        let prev = ik.initial_state();
        let mut next = prev.clone();
        let r = ik.solve(&prev, Twist::new(1.0, 0.0, 0.0), 0.01, &mut next).expect("solves");
        // Target β = π/2, one step of at most 0.4 rad/s² × … gets nowhere near: cos < 1.
        assert!(r.cosine_scale < 1.0);
        assert!(next.wheels[0].omega < 1.0 / 0.05);
    }

    #[test]
    fn desaturation_scales_the_whole_twist() {
        let text = "name = \"two\"\n[limits]\nwheel_speed = 10.0\n[[wheel]]\nid = 1\nkind = \"steered\"\nx = 0.5\ny = 0.0\nradius = 0.05\n[[wheel]]\nid = 2\nkind = \"steered\"\nx = -0.1\ny = 0.0\nradius = 0.05\n";
        let ik = InverseKinematics::new(&model(text), IkConfig::targets_only());
        let prev = ik.initial_state();
        let mut next = prev.clone();
        // Rotation about p0 at 2 rad/s: wheel 1 needs 20 rad/s, wheel 2 needs 4 rad/s.
        let r = ik.solve(&prev, Twist::new(0.0, 0.0, 2.0), 0.01, &mut next).expect("solves");
        assert!((r.scale - 0.5).abs() < 1e-12);
        let ratio = next.wheels[0].omega / next.wheels[1].omega;
        assert!((ratio - 5.0).abs() < 1e-9, "the ratio between wheels is kept: {ratio}");
        assert!(next.wheels[0].omega.abs() <= 10.0 + 1e-9);
    }

    #[test]
    fn fixed_wheel_reports_sliding() {
        let text = "name = \"f\"\n[[wheel]]\nid = 1\nkind = \"fixed\"\nx = 0.0\ny = 0.2\nbeta = 0.0\nradius = 0.05\n";
        let ik = InverseKinematics::new(&model(text), IkConfig::targets_only());
        let prev = ik.initial_state();
        let mut next = prev.clone();
        // α = 90°, β = 0: rolls along (1, 0); a sideways command slides.
        ik.solve(&prev, Twist::new(0.5, 0.0, 0.0), 0.01, &mut next).expect("solves");
        assert!((next.wheels[0].omega - 10.0).abs() < 1e-9 && next.wheels[0].sliding.abs() < 1e-12);
        let r = ik.solve(&prev, Twist::new(0.0, 0.5, 0.0), 0.01, &mut next).expect("solves");
        assert!((r.max_sliding - 0.5).abs() < 1e-12);
    }

    /// A robot of one working wheel at (−0.26, 0) and two wheels blocked at the angles that make
    /// their axles meet at (−1.97, −1.35) m (the first counterexample of issue 18).
    fn two_blocked_one_free() -> RobotModel {
        model(concat!(
            "name = \"blocked\"\n",
            "[[wheel]]\nid = 1\nkind = \"fixed\"\nx = -1.17\ny = -0.6754998149518622\nbeta = 0.17582235107256527\nradius = 0.05\n",
            "[[wheel]]\nid = 2\nkind = \"steered\"\nx = -0.26\ny = 0.0\nradius = 0.05\n",
            "[[wheel]]\nid = 3\nkind = \"fixed\"\nx = 0.65\ny = 0.22516660498395405\nbeta = 0.20716852990278178\nradius = 0.05\n",
        ))
    }

    /// The one motion the two fixed wheels admit: rotation about their axles' intersection.
    fn admitted(model: &RobotModel, size: f64) -> Twist {
        let b = crate::motion::MotionSpaces::of(model, DEFAULT_TOLERANCE).b;
        assert_eq!(b.dim(), 1);
        Twist::from_vector(b.basis()[0] * size)
    }

    #[test]
    fn a_slow_wheel_of_a_moving_robot_steers_instead_of_sliding() {
        // Wheel speeds around 1e-4 m/s, the slowest working wheel below ε: it must still steer.
        let model = two_blocked_one_free();
        let xi = admitted(&model, 1.1e-4);
        let ik = InverseKinematics::new(&model, IkConfig::targets_only());
        let prev = ik.initial_state();
        let mut next = prev.clone();
        let r = ik.solve(&prev, xi, 0.01, &mut next).expect("solves");
        let (vx, vy) = xi.point_velocity(-0.26, 0.0);
        assert!(vx.hypot(vy) < IkConfig::default().epsilon, "the case needs a wheel slower than ε");
        assert!(!r.standstill);
        assert!(r.max_sliding <= 1e-18, "a command in B slides by {}", r.max_sliding);
        assert!(next.wheels[1].omega != 0.0);
    }

    #[test]
    fn a_robot_slower_than_epsilon_everywhere_stands_still() {
        let model = two_blocked_one_free();
        let xi = admitted(&model, 1e-6);
        let ik = InverseKinematics::new(&model, IkConfig::targets_only());
        let prev = ik.initial_state();
        let mut next = prev.clone();
        let r = ik.solve(&prev, xi, 0.01, &mut next).expect("solves");
        assert!(r.standstill && r.speed_scale < IkConfig::default().epsilon);
        assert_eq!(r.executed(xi), Twist::ZERO);
        assert_eq!(r.max_sliding, 0.0);
        for (w, s) in model.wheels.iter().zip(&next.wheels) {
            assert_eq!(s.omega, 0.0, "wheel {} is driven at standstill", w.id);
            assert_eq!(s.beta, w.rest_beta(), "wheel {} moved its steering at standstill", w.id);
        }
    }

    #[test]
    fn a_wheel_at_the_icr_holds_its_angle() {
        // Rotation about wheel 2 of a two-wheel robot: wheel 2 holds, wheel 1 steers.
        let text = "name = \"two\"\n[[wheel]]\nid = 1\nkind = \"steered\"\nx = 0.3\ny = 0.0\nradius = 0.05\n[[wheel]]\nid = 2\nkind = \"steered\"\nx = -0.3\ny = 0.0\nradius = 0.05\n";
        let ik = InverseKinematics::new(&model(text), IkConfig::targets_only());
        let prev = ik.initial_state();
        let mut next = prev.clone();
        let r = ik.solve(&prev, Twist::new(0.0, 0.3 * 0.5, 0.5), 0.01, &mut next).expect("solves");
        assert!(!r.standstill);
        assert_eq!(next.wheels[1].beta, prev.wheels[1].beta);
        assert_eq!(next.wheels[1].omega, 0.0);
        assert!(next.wheels[0].omega.abs() > 1.0);
        assert!(r.max_sliding <= DEFAULT_TOLERANCE * r.speed_scale);
    }

    #[test]
    fn bad_input_is_an_error() {
        let ik = InverseKinematics::new(&single_wheel(), IkConfig::default());
        let prev = ik.initial_state();
        let mut next = SteeringState::default();
        assert!(matches!(ik.solve(&prev, Twist::ZERO, 0.01, &mut next), Err(IkError::StateSize { .. })));
        let mut next = prev.clone();
        assert_eq!(ik.solve(&prev, Twist::new(f64::NAN, 0.0, 0.0), 0.01, &mut next), Err(IkError::NonFiniteTwist));
        assert_eq!(ik.solve(&prev, Twist::ZERO, 0.0, &mut next), Err(IkError::BadTimeStep(0.0)));
    }
}
