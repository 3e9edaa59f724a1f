//! Every node's state as `diagnostic_msgs/msg/DiagnosticStatus`: one entry per robot (name
//! `mprd/<fleet>/<robot>`, hardware id the robot), from its newest status (clock, stalls, bus
//! load, counters, faults; 1 Hz) and from its states of every cycle (commands held, wheel modes:
//! at once). Levels: ERROR for a drive fault, a wheel out of `ok` or a node that stopped on its
//! own; WARN for late or missing commands, table underruns, a process held longer than a cycle
//! or a clock not yet known well; STALE for a robot whose states and status stopped coming.

use super::msgs::{Diagnostic, DiagnosticLevel};
use mprd_common::messages::{RobotState, Status};
use mprd_common::model::WheelMode;
use std::collections::BTreeMap;

/// A clock uncertainty (µs) above which the node's clock counts as not yet known well.
const CLOCK_WARN_US: f64 = 2000.0;
/// Without news for this long (µs of the caller's time), a robot's entry is stale.
const STALE_US: u64 = 3_000_000;

/// What is known of one robot.
#[derive(Debug, Clone, Default)]
struct RobotNews {
    status: Option<Status>,
    /// Cycles whose command this robot held (missing or late), seen in its states.
    held: u64,
    /// Its wheels' modes in its newest state.
    modes: Vec<(u32, WheelMode)>,
    /// When the newest news arrived (µs).
    heard_us: u64,
}

/// Every robot's diagnostics of one fleet.
#[derive(Debug, Clone, Default)]
pub struct FleetDiagnostics {
    fleet: String,
    robots: BTreeMap<String, RobotNews>,
}

fn mode_name(m: WheelMode) -> &'static str {
    match m {
        WheelMode::Ok => "ok",
        WheelMode::SteerBlocked => "steer_blocked",
        WheelMode::FreeSteerBlocked => "free_steer_blocked",
        WheelMode::WheelBlocked => "wheel_blocked",
        WheelMode::Free => "free",
    }
}

impl FleetDiagnostics {
    /// The diagnostics of fleet `fleet`, nothing known yet.
    pub fn new(fleet: &str) -> Self {
        FleetDiagnostics { fleet: fleet.to_string(), robots: BTreeMap::new() }
    }

    /// A robot's status, taken at `now_us`.
    pub fn status(&mut self, now_us: u64, s: &Status) {
        let news = self.robots.entry(s.robot.clone()).or_default();
        news.status = Some(s.clone());
        news.heard_us = now_us;
    }

    /// A robot's state of one cycle, received at `now_us`.
    pub fn state(&mut self, now_us: u64, st: &RobotState) {
        let news = self.robots.entry(st.robot.clone()).or_default();
        if st.held {
            news.held += 1;
        }
        news.modes.clear();
        news.modes.extend(st.wheels.iter().map(|w| (w.id, w.mode)));
        news.heard_us = now_us;
    }

    /// Every robot's entry as of `now_us`.
    pub fn entries(&self, now_us: u64) -> Vec<Diagnostic> {
        self.robots.iter().map(|(robot, news)| self.entry(robot, news, now_us)).collect()
    }

    fn entry(&self, robot: &str, news: &RobotNews, now_us: u64) -> Diagnostic {
        let mut level = DiagnosticLevel::Ok;
        let mut why: Vec<String> = Vec::new();
        let mut values: Vec<(String, String)> = Vec::new();
        let raise = |level_now: &mut DiagnosticLevel, l: DiagnosticLevel, text: String, why: &mut Vec<String>| {
            *level_now = (*level_now).max(l);
            why.push(text);
        };
        let mut state = "unknown".to_string();
        if let Some(s) = &news.status {
            state = format!("{:?}", s.state).to_lowercase();
            let clock = |v: f64| if v.is_finite() { format!("{v:.1}") } else { "unknown".to_string() };
            values.extend([
                ("state".to_string(), state.clone()),
                ("role".into(), format!("{:?}", s.role).to_lowercase()),
                ("cycles".into(), s.cycles.to_string()),
                ("late commands".into(), s.late.to_string()),
                ("missing commands".into(), s.missing.to_string()),
                ("table underruns".into(), s.pt_underruns.to_string()),
                ("rows behind".into(), s.rows_behind.to_string()),
                ("clock offset (us)".into(), clock(s.clock_offset_us)),
                ("clock uncertainty (us)".into(), clock(s.clock_uncertainty_us)),
                ("bus load max".into(), s.bus_load_max.map_or("not observed".into(), |b| format!("{b:.3}"))),
                ("process held max (us)".into(), s.stall_max_us.to_string()),
                ("cycles held".into(), s.stalls.to_string()),
                ("cycle late max (us)".into(), s.cycle_late_max_us.to_string()),
                ("cycle blocked max (us)".into(), s.cycle_blocked_max_us.to_string()),
                ("scheduling".into(), s.realtime.clone()),
            ]);
            if !s.faults.is_empty() {
                raise(&mut level, DiagnosticLevel::Error, format!("drive faults: {}", s.faults.join("; ")), &mut why);
            }
            if let Some(r) = &s.stop_reason {
                raise(&mut level, DiagnosticLevel::Error, format!("stopped: {r}"), &mut why);
            }
            if s.late + s.missing > 0 {
                raise(
                    &mut level,
                    DiagnosticLevel::Warn,
                    format!("{} late, {} missing commands", s.late, s.missing),
                    &mut why,
                );
            }
            if s.pt_underruns > 0 {
                raise(&mut level, DiagnosticLevel::Warn, format!("{} table underruns", s.pt_underruns), &mut why);
            }
            if s.stalls > 0 {
                raise(&mut level, DiagnosticLevel::Warn, format!("process held for {} cycles", s.stalls), &mut why);
            }
            if s.clock_uncertainty_us.is_nan() || s.clock_uncertainty_us > CLOCK_WARN_US {
                raise(&mut level, DiagnosticLevel::Warn, "master time not yet known well".into(), &mut why);
            }
        }
        values.push(("commands held (seen in states)".into(), news.held.to_string()));
        if news.held > 0 && news.status.as_ref().is_none_or(|s| s.late + s.missing == 0) {
            raise(&mut level, DiagnosticLevel::Warn, format!("{} commands held", news.held), &mut why);
        }
        for (id, mode) in &news.modes {
            values.push((format!("wheel{id} mode"), mode_name(*mode).to_string()));
            if *mode != WheelMode::Ok {
                raise(&mut level, DiagnosticLevel::Error, format!("wheel {id} {}", mode_name(*mode)), &mut why);
            }
        }
        if now_us.saturating_sub(news.heard_us) > STALE_US {
            level = DiagnosticLevel::Stale;
            why.insert(0, "no news".into());
        }
        let message = if why.is_empty() { state } else { format!("{state}: {}", why.join("; ")) };
        Diagnostic {
            level,
            name: format!("mprd/{}/{robot}", self.fleet),
            message,
            hardware_id: robot.to_string(),
            values,
        }
    }
}

/// Whether two sets of entries differ in what a reader acts on: a level or a message.
pub fn changed(a: &[Diagnostic], b: &[Diagnostic]) -> bool {
    a.len() != b.len() || a.iter().zip(b).any(|(x, y)| x.level != y.level || x.message != y.message)
}

#[cfg(test)]
mod tests {
    use super::*;
    use mprd_common::messages::WheelSample;

    #[test]
    fn held_commands_and_wheel_faults_raise_the_level_at_once_and_silence_goes_stale() {
        let mut d = FleetDiagnostics::new("trio");
        let mut st = RobotState {
            robot: "front".into(),
            k: 0,
            t_us: 0,
            xi: [0.0; 3],
            held: false,
            wheels: vec![WheelSample { id: 3, ..WheelSample::default() }],
            odometry_twist: [0.0; 3],
            rows_behind: 0,
        };
        d.state(0, &st);
        let e = d.entries(0);
        assert_eq!((e[0].level, e[0].name.as_str()), (DiagnosticLevel::Ok, "mprd/trio/front"));
        st.held = true;
        d.state(10, &st);
        assert_eq!(d.entries(10)[0].level, DiagnosticLevel::Warn);
        st.wheels[0].mode = WheelMode::Free;
        d.state(20, &st);
        let e = d.entries(20);
        assert_eq!(e[0].level, DiagnosticLevel::Error);
        assert!(e[0].message.contains("wheel 3 free"), "{}", e[0].message);
        assert!(e[0].values.contains(&("wheel3 mode".to_string(), "free".to_string())));
        assert_eq!(d.entries(20 + STALE_US + 1)[0].level, DiagnosticLevel::Stale);
    }
}
