//! The master's view of wheel faults during a drive (SPEC §3 fault modes, online): every robot
//! reports the mode it classified each wheel in (its states' wheel samples); when one changes,
//! the master recomputes the robots' motion spaces and B_m with the wheel in its new mode and
//! decides: if the rest of the plan lies in the new B_m the drive continues inside it, else the
//! formation brakes to a standstill. A plain struct owned by the actor (recomputing B_m
//! allocates; the cycle thread only receives the decision).

use mprd_common::fleet::Fleet;
use mprd_common::formation::Formation;
use mprd_common::messages::{CommandSource, FaultEvent, RobotState, Settings};
use mprd_common::motion::CommandSpace;
use mprd_common::path::ProfiledPath;
use mprd_common::subspace::{Subspace, DEFAULT_TOLERANCE};
use mprd_common::{Twist, WheelMode};

use super::cycle::FaultResponse;

/// One decision: the event for the record and what the planner must do.
pub struct Decision {
    /// For `summary.json` and the drive data.
    pub event: FaultEvent,
    /// For the planner.
    pub response: FaultResponse,
}

/// The wheel modes the master knows and the B_m they give.
pub struct FaultMonitor {
    fleet: Fleet,
    b: Subspace,
    settings: Settings,
    /// The drive's path and its profile (a path drive), built once, before the drive.
    path: Option<ProfiledPath>,
    stopping: bool,
}

impl FaultMonitor {
    /// The monitor of a drive of `settings` with `fleet` (its wheels in the modes its files
    /// give), with a path drive's `path` and profile (built here if not given, before the
    /// drive, so that a decision during it only walks the profile).
    pub fn new(fleet: &Fleet, settings: &Settings, path: Option<ProfiledPath>) -> Result<Self, String> {
        let b = Formation::of_fleet(fleet, DEFAULT_TOLERANCE).spaces.b;
        let path = match (settings.plan(), path) {
            (Some(_), Some(given)) => Some(given),
            (Some(plan), None) => Some(plan.profiled()?),
            (None, _) => None,
        };
        Ok(FaultMonitor { fleet: fleet.clone(), b, settings: settings.clone(), path, stopping: false })
    }

    /// B_m with the wheels in the modes known now.
    pub fn b(&self) -> &Subspace {
        &self.b
    }

    /// Whether a decision has stopped the drive (every later one stops it too).
    pub fn stopping(&self) -> bool {
        self.stopping
    }

    /// Looks at a robot's state of cycle `state.k`; for every wheel whose mode changed, decides
    /// (at the master's cycle `now_k`, `drive_s` seconds into the drive, `None` before its
    /// start) whether the rest of the drive still fits: it must lie in the new B_m, which must
    /// not be empty. Once one decision stopped the drive, every later one stops it too.
    pub fn observe(&mut self, state: &RobotState, now_k: u64, drive_s: Option<f64>) -> Vec<Decision> {
        let Some(r) = self.fleet.robots.iter().position(|r| r.name == state.robot) else { return Vec::new() };
        let mut out = Vec::new();
        for (w, sample) in state.wheels.iter().enumerate() {
            let Some(wheel) = self.fleet.robots[r].model.wheels.get(w) else { break };
            let same_beta = !matches!(sample.mode, WheelMode::SteerBlocked | WheelMode::FreeSteerBlocked)
                || (wheel.beta - sample.mode_beta).abs() < 1e-9;
            if wheel.id != sample.id || (wheel.mode == sample.mode && same_beta) {
                continue;
            }
            let now = wheel.with_fault(sample.mode, sample.mode_beta);
            if now.kind == wheel.kind && now.mode == wheel.mode && same_beta {
                continue; // e.g. a fixed wheel whose clamped steering reports following
            }
            let before = self.b;
            self.fleet.robots[r].model.wheels[w] = now;
            self.b = Formation::of_fleet(&self.fleet, DEFAULT_TOLERANCE).spaces.b;
            let space = CommandSpace::new(self.b, DEFAULT_TOLERANCE, self.settings.characteristic_length);
            let fits = if self.b.dim() == 0 {
                Err("B_m is empty: the formation cannot move at all".to_string())
            } else {
                remaining_fits(&self.settings, self.path.as_ref(), drive_s, &space)
            };
            let stop = self.stopping || fits.is_err();
            self.stopping |= stop;
            let reason = match (&fits, stop) {
                (Ok(()), false) => format!(
                    "robot '{}' wheel {} is {}: B_m {} → {}; the rest of the plan lies in it: continuing",
                    state.robot,
                    sample.id,
                    sample.mode.name(),
                    before.dim(),
                    self.b.dim()
                ),
                (Err(why), _) => format!(
                    "robot '{}' wheel {} is {}: B_m {} → {}; {why}: braking to a stop",
                    state.robot,
                    sample.id,
                    sample.mode.name(),
                    before.dim(),
                    self.b.dim()
                ),
                (Ok(()), true) => format!(
                    "robot '{}' wheel {} is {} while the formation brakes",
                    state.robot,
                    sample.id,
                    sample.mode.name()
                ),
            };
            out.push(Decision {
                event: FaultEvent {
                    cycle: state.k,
                    robot: state.robot.clone(),
                    wheel: sample.id,
                    mode: sample.mode,
                    beta_rad: sample.mode_beta,
                    dim_b_before: before.dim(),
                    dim_b_after: self.b.dim(),
                    decision: if stop { "stop" } else { "continue" }.into(),
                    reaction_cycles: now_k.saturating_sub(state.k),
                    reason,
                },
                response: if stop { FaultResponse::Brake } else { FaultResponse::Continue(Box::new(space)) },
            });
        }
        out
    }
}

/// Whether the drive of `settings` from `drive_s` seconds on (the whole of it before the start)
/// lies in `space`; if not, where it leaves it.
fn remaining_fits(
    settings: &Settings,
    path: Option<&ProfiledPath>,
    drive_s: Option<f64>,
    space: &CommandSpace,
) -> Result<(), String> {
    let t = drive_s.unwrap_or(0.0);
    match &settings.source {
        CommandSource::Independent(_) | CommandSource::Phases(_) => {
            Err("robots on their own paths brake at a wheel fault".into())
        }
        CommandSource::Path(_) => {
            let Some(p) = path else { return Err("the path was not prepared".into()) };
            let path = &p.path;
            let s = p.profile.s_at(t);
            match p.first_infeasible(s, |xi| space.excess(xi)) {
                None => Ok(()),
                Some((s, t, _)) => Err(format!("{} at t = {t:.2} s (s = {s:.2} m) leaves it", path.segment_at(s))),
            }
        }
        CommandSource::Segments(segments) => {
            let mut start = 0.0;
            let dt = settings.cycle_us as f64 * 1e-6;
            for (i, seg) in segments.iter().enumerate() {
                let end = start + seg.cycles as f64 * dt;
                if end > t && !space.is_feasible(Twist::new(seg.xi[0], seg.xi[1], seg.xi[2])) {
                    return Err(format!("segment {} leaves it", i + 1));
                }
                start = end;
            }
            Ok(())
        }
        // Live input: reconfigured onto the new B_m cycle by cycle.
        CommandSource::Teleop(_) => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mprd_common::messages::WheelSample;

    /// Two steered wheels side by side and one behind: omnidirectional until a wheel blocks.
    fn fleet() -> Fleet {
        let text = r#"
name = "tri"
[[robot]]
name = "a"
pose = [0.0, 0.0, 0.0]
[[robot.wheel]]
id = 1
kind = "steered"
x = 0.3
y = 0.2
radius = 0.05
[[robot.wheel]]
id = 2
kind = "steered"
x = 0.3
y = -0.2
radius = 0.05
[[robot.wheel]]
id = 3
kind = "steered"
x = -0.3
y = 0.0
radius = 0.05
"#;
        let mut none = |p: &str| -> Result<(String, String), String> { Err(p.to_string()) };
        Fleet::from_toml_str(text, "tri.toml", &mut none).unwrap_or_else(|e| panic!("{e}"))
    }

    fn state(k: u64, modes: [(WheelMode, f64); 3]) -> RobotState {
        RobotState {
            robot: "a".into(),
            k,
            t_us: 0,
            xi: [0.0; 3],
            held: false,
            wheels: modes
                .iter()
                .enumerate()
                .map(|(i, &(mode, mode_beta))| WheelSample {
                    id: i as u32 + 1,
                    mode,
                    mode_beta,
                    ..WheelSample::default()
                })
                .collect(),
            odometry_twist: [0.0; 3],
            rows_behind: 0,
        }
    }

    fn segments(xi: [f64; 3]) -> Settings {
        Settings {
            align_cycles: 5,
            source: CommandSource::Segments(vec![mprd_common::messages::Segment { xi, cycles: 100 }]),
            ..Settings::default()
        }
    }

    #[test]
    fn a_free_wheel_of_three_leaves_b_m_whole_and_a_blocked_one_stops_a_sideways_drive() {
        let ok = (WheelMode::Ok, 0.0);
        let forward = segments([0.2, 0.0, 0.0]);
        let mut m = FaultMonitor::new(&fleet(), &forward, None).unwrap_or_else(|e| panic!("{e}"));
        assert!(m.observe(&state(10, [ok, ok, ok]), 11, Some(0.1)).is_empty(), "nothing changed");
        let d = m.observe(&state(20, [ok, ok, (WheelMode::Free, 0.0)]), 21, Some(0.3));
        assert_eq!(d.len(), 1);
        let e = &d[0].event;
        assert_eq!((e.cycle, e.wheel, e.mode, e.dim_b_before, e.dim_b_after), (20, 3, WheelMode::Free, 3, 3));
        assert_eq!((e.decision.as_str(), e.reaction_cycles), ("continue", 1));
        assert!(matches!(d[0].response, FaultResponse::Continue(_)));
        // Reported again: nothing new.
        assert!(m.observe(&state(21, [ok, ok, (WheelMode::Free, 0.0)]), 22, Some(0.3)).is_empty());
        // Wheel 1's steering blocks rolling along x: B_m keeps ẋ, loses ẏ; a sideways drive stops.
        let sideways = segments([0.0, 0.2, 0.0]);
        let mut m = FaultMonitor::new(&fleet(), &sideways, None).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(m.observe(&state(20, [ok, ok, (WheelMode::Free, 0.0)]), 21, Some(0.3)).len(), 1);
        let blocked = (WheelMode::SteerBlocked, std::f64::consts::FRAC_PI_2 - 0.2f64.atan2(0.3));
        let d = m.observe(&state(30, [blocked, ok, (WheelMode::Free, 0.0)]), 32, Some(0.5));
        assert_eq!(d.len(), 1);
        let e = &d[0].event;
        assert_eq!((e.dim_b_before, e.dim_b_after, e.decision.as_str(), e.reaction_cycles), (3, 2, "stop", 2));
        assert!(e.reason.contains("segment 1 leaves it"), "{}", e.reason);
        assert!(matches!(d[0].response, FaultResponse::Brake));
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]
        /// No sequence of wheel faults leaves a drive running with a plan outside B_m: every
        /// "continue" has a B_m that is not empty and holds every segment still to come, and
        /// once a decision stopped the drive, every later one stops it too.
        #[test]
        fn no_fault_sequence_leaves_a_drive_outside_b_m(
            xi in proptest::array::uniform3(-0.3f64..0.3),
            faults in proptest::collection::vec((0usize..3, 0usize..5, -1.5f64..1.5), 1..8),
        ) {
            let settings = segments(xi);
            let mut m = FaultMonitor::new(&fleet(), &settings, None).unwrap_or_else(|e| panic!("{e}"));
            let mut modes = [(WheelMode::Ok, 0.0); 3];
            let mut stopped = false;
            for (k, &(wheel, mode, beta)) in faults.iter().enumerate() {
                modes[wheel] = match mode {
                    0 => (WheelMode::Free, 0.0),
                    1 => (WheelMode::SteerBlocked, beta),
                    2 => (WheelMode::FreeSteerBlocked, beta),
                    3 => (WheelMode::WheelBlocked, 0.0),
                    _ => (WheelMode::Ok, 0.0),
                };
                let k = 10 * (k as u64 + 1);
                for d in m.observe(&state(k, modes), k + 1, Some(0.1)) {
                    let continues = matches!(d.response, FaultResponse::Continue(_));
                    proptest::prop_assert_eq!(continues, d.event.decision == "continue");
                    if continues {
                        proptest::prop_assert!(!stopped, "a drive stopped once goes on: {}", d.event.reason);
                        proptest::prop_assert!(m.b().dim() > 0, "continuing with an empty B_m");
                        let space = CommandSpace::new(*m.b(), DEFAULT_TOLERANCE, 0.5);
                        proptest::prop_assert!(
                            space.is_feasible(Twist::new(xi[0], xi[1], xi[2])),
                            "continuing with ξ_m {:?} outside B_m (dim {}): {}",
                            xi,
                            m.b().dim(),
                            d.event.reason
                        );
                    } else {
                        stopped = true;
                    }
                }
                proptest::prop_assert_eq!(stopped, m.stopping());
            }
        }
    }
}
