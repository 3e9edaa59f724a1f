//! Wheel faults during a drive (SPEC §3 fault modes, online): what each drive fault says about
//! its wheel, the mode the robot then treats the wheel in, and the faults a simulation injects.
//!
//! A wheel cell has two axes. What their drives report decides the mode:
//!
//! | steering axis | wheel axis | mode |
//! |---|---|---|
//! | not following (following error) | works | `steer_blocked` at the angle it stands at |
//! | works | not following | `wheel_blocked` |
//! | not following | not following | `wheel_blocked` (the contact point cannot move) |
//! | works or off | off (EMCY, motor off, left operational) | `free` |
//! | not following | off | `free_steer_blocked` at the angle it stands at |
//! | off | works | `free` (the wheel is no longer driven: its direction is unknown) |
//!
//! Position-table underruns are timing, not a wheel fault: they are counted elsewhere.

use mprd_common::WheelMode;
use mprd_drive::client::DriveFault;

/// A fault a simulation injects into one wheel's drives at a time of the drive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InjectedFault {
    /// Wheel (cell) id.
    pub wheel: u32,
    /// Seconds after the drive's start.
    pub at_s: f64,
    /// `steer_blocked` (the steering axis stops where it is), `wheel_blocked` (the wheel axis
    /// locks) or `free` (both amplifiers off).
    pub kind: WheelMode,
}

impl InjectedFault {
    /// Parses `WHEEL:AT_S:KIND`, e.g. `3:5.0:free`.
    pub fn parse(s: &str) -> Result<Self, String> {
        let bad = |why: &str| format!("--sim-fault '{s}': {why} (expected WHEEL:AT_S:KIND, e.g. 3:5.0:free)");
        let mut parts = s.split(':');
        let (Some(wheel), Some(at), Some(kind), None) = (parts.next(), parts.next(), parts.next(), parts.next()) else {
            return Err(bad("three fields"));
        };
        let wheel = wheel.trim().parse::<u32>().map_err(|_| bad("the wheel is not a cell id"))?;
        let at_s = at.trim().parse::<f64>().map_err(|_| bad("the time is not a number"))?;
        if !(at_s.is_finite() && at_s >= 0.0) {
            return Err(bad("the time must be a non-negative number of seconds"));
        }
        let kind =
            Self::kind(kind.trim()).ok_or_else(|| bad("the kind must be steer_blocked, wheel_blocked or free"))?;
        Ok(InjectedFault { wheel, at_s, kind })
    }

    /// The mode a fault kind's name stands for: `steer_blocked`, `wheel_blocked` or `free`.
    pub fn kind(name: &str) -> Option<WheelMode> {
        match name {
            "steer_blocked" => Some(WheelMode::SteerBlocked),
            "wheel_blocked" => Some(WheelMode::WheelBlocked),
            "free" => Some(WheelMode::Free),
            _ => None,
        }
    }

    /// The `--sim-fault` argument for this fault.
    pub fn to_arg(&self) -> String {
        format!("{}:{}:{}", self.wheel, self.at_s, self.kind.name())
    }
}

/// What the drives of one wheel have reported.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
struct AxisFaults {
    steer_stuck: bool,
    wheel_stuck: bool,
    steer_off: bool,
    wheel_off: bool,
}

impl AxisFaults {
    fn mode(self) -> WheelMode {
        match self {
            AxisFaults { wheel_off: true, steer_stuck: true, .. } => WheelMode::FreeSteerBlocked,
            AxisFaults { wheel_off: true, .. } | AxisFaults { steer_off: true, .. } => WheelMode::Free,
            AxisFaults { wheel_stuck: true, .. } => WheelMode::WheelBlocked,
            AxisFaults { steer_stuck: true, .. } => WheelMode::SteerBlocked,
            _ => WheelMode::Ok,
        }
    }
}

/// The axes of one wheel: its CANopen node ids.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WheelAxes {
    /// Node id of the wheel (drive) axis.
    pub drive: u8,
    /// Node id of the steering axis.
    pub steer: u8,
}

/// Turns drive faults into wheel modes, one wheel at a time. Fixed size after construction.
#[derive(Debug, Clone)]
pub struct FaultClassifier {
    axes: Vec<Option<WheelAxes>>,
    seen: Vec<AxisFaults>,
}

impl FaultClassifier {
    /// A classifier for wheels with these axes (in model order; `None`: no drives).
    pub fn new(axes: Vec<Option<WheelAxes>>) -> Self {
        let seen = vec![AxisFaults::default(); axes.len()];
        FaultClassifier { axes, seen }
    }

    /// Takes note of `fault`; returns the wheel (model index) whose mode it changes and the new
    /// mode, or `None` when it says nothing new about a wheel.
    pub fn note(&mut self, fault: &DriveFault) -> Option<(usize, WheelMode)> {
        let (node, stuck) = match *fault {
            DriveFault::FollowingError { node, .. } => (node, true),
            DriveFault::Emergency { emergency, .. } if emergency.code == 0 => return None, // error reset
            DriveFault::Emergency { node, .. } => (node, false),
            DriveFault::State { node, .. } => (node, false),
            DriveFault::Underrun { .. } => return None,
        };
        let (i, is_steer) = self.axes.iter().enumerate().find_map(|(i, a)| match a {
            Some(a) if a.steer == node => Some((i, true)),
            Some(a) if a.drive == node => Some((i, false)),
            _ => None,
        })?;
        let before = self.seen[i].mode();
        let f = &mut self.seen[i];
        match (is_steer, stuck) {
            (true, true) => f.steer_stuck = true,
            (false, true) => f.wheel_stuck = true,
            (true, false) => f.steer_off = true,
            (false, false) => f.wheel_off = true,
        }
        let after = f.mode();
        (after != before).then_some((i, after))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mprd_drive::canopen::Emergency;

    fn classifier() -> FaultClassifier {
        FaultClassifier::new(vec![Some(WheelAxes { drive: 1, steer: 2 }), Some(WheelAxes { drive: 3, steer: 4 })])
    }

    #[test]
    fn drive_faults_become_wheel_modes() {
        let following = |node| DriveFault::FollowingError { node, error_counts: 9000 };
        let emcy =
            |node| DriveFault::Emergency { node, emergency: Emergency { code: 0x5441, register: 1, vendor: [0; 5] } };
        let mut c = classifier();
        assert_eq!(c.note(&following(2)), Some((0, WheelMode::SteerBlocked)));
        assert_eq!(c.note(&following(2)), None, "nothing new");
        assert_eq!(c.note(&emcy(1)), Some((0, WheelMode::FreeSteerBlocked)));
        assert_eq!(c.note(&following(3)), Some((1, WheelMode::WheelBlocked)));
        assert_eq!(c.note(&emcy(3)), Some((1, WheelMode::Free)));
        let mut c = classifier();
        assert_eq!(c.note(&emcy(4)), Some((1, WheelMode::Free)), "a steering that is off leaves the wheel undriven");
        assert_eq!(c.note(&DriveFault::Underrun { node: 1, missing_rows: 3 }), None);
        assert_eq!(c.note(&following(9)), None, "not a wheel of this robot");
    }

    #[test]
    fn injected_faults_parse_or_say_what_is_wrong() {
        let f = InjectedFault::parse("3:5.0:free").unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(f, InjectedFault { wheel: 3, at_s: 5.0, kind: WheelMode::Free });
        assert_eq!(InjectedFault::parse(&f.to_arg()), Ok(f));
        for (bad, why) in [
            ("3:5.0", "three fields"),
            ("x:5.0:free", "cell id"),
            ("3:-1:free", "non-negative"),
            ("3:NaN:free", "non-negative"),
            ("3:1:broken", "steer_blocked, wheel_blocked or free"),
        ] {
            let e = InjectedFault::parse(bad).err().unwrap_or_default();
            assert!(e.contains(why) && e.contains(bad), "{bad}: {e}");
        }
    }
}
