//! The master's watch over a moving formation: every robot must report its state every cycle.
//! During align and the drive the formation is stopped when any robot's state has been missing
//! for more than `state_timeout_cycles` (a frozen node, a cut link, a slave that stopped on its
//! own: whatever the cause), when a robot left (its liveliness token went away), or when a robot
//! lost more than `max_rows_behind` cycles of motion. A plain struct: the actor feeds it states
//! and its own cycles, and it answers with the reason to stop.

/// Why the master stops a moving formation.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum HaltReason {
    /// The robot's node left (its liveliness token went away).
    Left(String),
    /// No state of the robot for this many cycles (more than the timeout).
    Silent {
        /// Robot.
        robot: String,
        /// Cycles whose state is missing.
        cycles: u64,
        /// The newest cycle it reported, if any.
        last: Option<u64>,
    },
    /// A wheel fault (named: robot, wheel, mode) left a B_m the rest of the plan does not fit,
    /// and the formation braked to a standstill.
    Fault(String),
    /// At a join, a robot stood farther from its place in the formation than the tolerance.
    Join(String),
    /// The robot lost this many cycles of motion (more than the limit).
    Behind {
        /// Robot.
        robot: String,
        /// Cycles of motion lost.
        rows: u64,
        /// `max_rows_behind`.
        limit: u64,
    },
}

impl std::fmt::Display for HaltReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            HaltReason::Left(robot) => write!(f, "robot '{robot}' left"),
            HaltReason::Join(what) => write!(f, "{what}"),
            HaltReason::Fault(what) => write!(f, "{what}: the formation braked to a standstill"),
            HaltReason::Silent { robot, cycles, last } => {
                let last = last.map_or("none yet".to_string(), |k| format!("the newest is of cycle {k}"));
                write!(f, "robot '{robot}' sent no state for {cycles} cycles ({last})")
            }
            HaltReason::Behind { robot, rows, limit } => write!(
                f,
                "robot '{robot}' fell {rows} cycles behind its commands (its drives held or replayed table rows; \
                 at most {limit} allowed)"
            ),
        }
    }
}

/// The watch of one drive.
#[derive(Debug, Clone)]
pub struct FormationWatch {
    /// The robots watched (the master's own cycle drives the watch, so it is not among them).
    robots: Vec<(String, Option<u64>)>,
    timeout: u64,
    max_rows_behind: u64,
    /// The first watched cycle (align's cycle 0), while armed.
    armed_from: Option<u64>,
    tripped: bool,
    /// Cycles of the master's own hold that excuse the robots' states, and the cycle until
    /// which the excuse stands.
    excuse: (u64, u64),
}

/// At most this many cycles of the master's own hold excuse the robots' states (a longer hold
/// has stopped the slaves anyway: their own watch of ξ_m).
pub const MAX_EXCUSED_CYCLES: u64 = 50;

impl FormationWatch {
    /// A watch over `robots`: a state missing for more than `timeout` cycles, or more than
    /// `max_rows_behind` cycles of motion lost (0: not watched), stops the formation.
    pub fn new(robots: Vec<String>, timeout: u32, max_rows_behind: u32) -> Self {
        FormationWatch {
            robots: robots.into_iter().map(|r| (r, None)).collect(),
            timeout: timeout.max(1) as u64,
            max_rows_behind: max_rows_behind as u64,
            armed_from: None,
            tripped: false,
            excuse: (0, 0),
        }
    }

    /// Starts watching at cycle `from` (align).
    pub fn arm(&mut self, from: u64) {
        self.armed_from = Some(from);
        self.tripped = false;
        for r in &mut self.robots {
            r.1 = None;
        }
    }

    /// Stops watching (the drive ended or was stopped).
    pub fn disarm(&mut self) {
        self.armed_from = None;
    }

    fn trip(&mut self, reason: HaltReason) -> Option<HaltReason> {
        if self.armed_from.is_none() || self.tripped {
            return None;
        }
        self.tripped = true;
        Some(reason)
    }

    /// A robot's state of cycle `k` with the motion it has lost so far. Robots outside the
    /// fleet are ignored.
    pub fn on_state(&mut self, robot: &str, k: u64, rows_behind: u64) -> Option<HaltReason> {
        let entry = self.robots.iter_mut().find(|r| r.0 == robot)?;
        entry.1 = Some(entry.1.map_or(k, |old| old.max(k)));
        if self.max_rows_behind > 0 && rows_behind > self.max_rows_behind {
            let limit = self.max_rows_behind;
            return self.trip(HaltReason::Behind { robot: robot.to_string(), rows: rows_behind, limit });
        }
        None
    }

    /// The master finished its own cycle `k`, during which the machine held its process for
    /// `held_cycles` whole cycles: every robot's state up to cycle `k − 1` is due. The states the same
    /// stall held up (the whole machine, or the master's receiving threads behind its real-time
    /// cycle) are given that many cycles more, for as long as the timeout after the hold: the
    /// master does not blame a robot for its own stall.
    pub fn on_cycle(&mut self, k: u64, held_cycles: u64) -> Option<HaltReason> {
        let from = self.armed_from?;
        if held_cycles > 0 {
            let held = held_cycles.min(MAX_EXCUSED_CYCLES);
            let standing = if k < self.excuse.1 { self.excuse.0 } else { 0 };
            self.excuse = (standing.max(held), k + held + self.timeout + 1);
        }
        let excused = if k < self.excuse.1 { self.excuse.0 } else { 0 };
        let timeout = self.timeout + excused;
        let silent = self.robots.iter().find_map(|(robot, last)| {
            // Cycles from..k−1 are due; missing are those after the newest reported.
            let due_end = k; // exclusive
            let first_missing = last.map_or(from, |l| (l + 1).max(from));
            let cycles = due_end.saturating_sub(first_missing);
            (cycles > timeout).then(|| HaltReason::Silent { robot: robot.clone(), cycles, last: *last })
        })?;
        self.trip(silent)
    }

    /// A robot's node left.
    pub fn left(&mut self, robot: &str) -> Option<HaltReason> {
        if !self.robots.iter().any(|r| r.0 == robot) {
            return None;
        }
        self.trip(HaltReason::Left(robot.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn watch() -> FormationWatch {
        FormationWatch::new(vec!["front".into(), "rear".into()], 3, 5)
    }

    #[test]
    fn states_in_time_keep_the_formation_going() {
        let mut w = watch();
        w.arm(0);
        for k in 0..100 {
            assert!(w.on_cycle(k, 0).is_none(), "cycle {k}");
            assert!(w.on_state("front", k, 0).is_none());
            assert!(w.on_state("rear", k, 0).is_none());
        }
    }

    #[test]
    fn a_silent_robot_stops_the_formation_after_the_timeout_once() {
        let mut w = watch();
        w.arm(10);
        for k in 10..20 {
            w.on_state("front", k, 0);
            if k < 15 {
                w.on_state("rear", k, 0);
            }
            let r = w.on_cycle(k + 1, 0);
            if k == 18 {
                // States of 15, 16, 17, 18 missing at the end of cycle 19: more than 3.
                assert_eq!(r, Some(HaltReason::Silent { robot: "rear".into(), cycles: 4, last: Some(14) }));
            } else {
                assert!(r.is_none(), "cycle {k}: {r:?}");
            }
        }
        assert!(w.on_cycle(30, 0).is_none(), "tripped once");
    }

    #[test]
    fn a_robot_that_never_reported_is_caught_too_and_strangers_are_ignored() {
        let mut w = watch();
        assert!(w.on_cycle(100, 0).is_none(), "not armed");
        w.arm(0);
        assert!(w.on_state("stranger", 0, 10_000).is_none());
        for k in 0..3 {
            w.on_state("front", k, 0);
            assert!(w.on_cycle(k + 1, 0).is_none());
        }
        // Cycles 0 to 3 due, none reported: more than 3.
        let r = w.on_cycle(4, 0);
        assert!(matches!(r, Some(HaltReason::Silent { ref robot, last: None, .. }) if robot == "rear"), "{r:?}");
    }

    #[test]
    fn falling_behind_and_leaving_stop_it() {
        let mut w = watch();
        w.arm(0);
        assert!(w.on_state("front", 3, 5).is_none(), "5 is allowed");
        let r = w.on_state("front", 4, 6).map(|r| r.to_string()).unwrap_or_default();
        assert!(r.contains("'front' fell 6 cycles behind") && r.contains("at most 5"), "{r}");
        let mut w = watch();
        w.arm(0);
        assert!(w.left("stranger").is_none());
        assert_eq!(w.left("rear"), Some(HaltReason::Left("rear".into())));
        w.disarm();
        assert!(w.left("front").is_none());
    }

    #[test]
    fn the_masters_own_hold_excuses_states_only_for_that_long() {
        let mut w = watch();
        w.arm(0);
        for k in 0..10 {
            assert!(w.on_cycle(k, 0).is_none());
            assert!(w.on_state("front", k, 0).is_none() && w.on_state("rear", k, 0).is_none());
        }
        // The master was held for 3 cycles at cycle 10: front's states of cycles 10.. come late.
        assert!(w.on_cycle(10, 3).is_none());
        for k in 11..=16 {
            assert!(w.on_cycle(k, 0).is_none(), "excused at cycle {k}");
            assert!(w.on_state("rear", k, 0).is_none());
        }
        // Past the excuse, front's silence trips as before.
        let mut tripped = None;
        for k in 17..30 {
            assert!(w.on_state("rear", k, 0).is_none());
            if let Some(r) = w.on_cycle(k, 0) {
                tripped = Some((k, r));
                break;
            }
        }
        let (k, reason) = tripped.unwrap_or_else(|| panic!("front's silence never tripped"));
        assert!(k <= 17, "tripped only at cycle {k}");
        assert!(matches!(reason, HaltReason::Silent { ref robot, .. } if robot == "front"), "{reason:?}");
        // A hold of any length excuses at most MAX_EXCUSED_CYCLES.
        let mut w = watch();
        w.arm(0);
        assert!(w.on_cycle(0, 10_000).is_none());
        assert!(w.on_cycle(MAX_EXCUSED_CYCLES + 3 + 1, 0).is_some());
    }
}
