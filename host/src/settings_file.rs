//! The settings file (TOML), as `mprd-host settings FILE` reads it and as a scenario's `[drive]`
//! table holds it: cycle time, lookahead, limits, and exactly one source of ξ_m — segments of
//! constant ξ_m, a path file with its drive mode and tracking law, or teleop limits. Fields it
//! leaves out take [`Settings::default`]'s values; the nodes check the result once more.

use anyhow::{anyhow, bail, Result};
use mprd_common::messages::{
    CommandSource, IndependentSettings, Phase, PhasedSettings, PlanSettings, RobotPath, Segment, Settings,
    TeleopSettings, DEFAULT_DOCK_APPROACH, DEFAULT_DOCK_TOLERANCE, MAX_CLEARANCE,
};
use mprd_common::path::{DriveMode, Path as PlannedPath};
use mprd_common::tracking::TrackingMethod;
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// A TOML error as "file: line N: message".
pub fn toml_error(path: &Path, text: &str, e: &toml::de::Error) -> String {
    match e.span() {
        Some(span) => {
            let start = span.start.min(text.len());
            let line = text[..start].matches('\n').count() + 1;
            let source = text.lines().nth(line - 1).unwrap_or("").trim();
            format!("{}: line {line}: `{source}`: {}", path.display(), e.message().trim())
        }
        None => format!("{}: {}", path.display(), e.message()),
    }
}

#[derive(Deserialize, Clone)]
#[serde(deny_unknown_fields)]
struct RawSegment {
    xi: [f64; 3],
    duration_s: f64,
}

/// The settings of a drive as written in a settings file or a scenario's `[drive]` table.
#[derive(Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct RawSettings {
    cycle_ms: f64,
    lookahead: Option<u32>,
    schedule_lead_ms: Option<f64>,
    max_uncertainty_us: Option<f64>,
    align_cycles: Option<u32>,
    #[serde(default)]
    segment: Vec<RawSegment>,
    /// A path file (relative to the settings file) instead of segments.
    path: Option<String>,
    /// fixed_theta | eye_catcher | tangent
    mode: Option<String>,
    theta: Option<f64>,
    eye: Option<[f64; 2]>,
    /// mprd | predecessor
    pub(crate) tracking: Option<String>,
    horizon_s: Option<f64>,
    /// Heading (rad) the formation stands at before align (default: the start heading).
    initial_heading: Option<f64>,
    /// A teleoperated drive instead of segments or a path.
    teleop: Option<RawTeleop>,
    /// Stop the formation when a robot has lost more cycles of motion than this (0: never).
    max_rows_behind: Option<u32>,
    /// Stop the formation (master) or the robot's wheels (slave) when a robot's state or ξ_m
    /// has been missing for more than this many cycles.
    state_timeout_cycles: Option<u32>,
    /// Position-table rows written ahead of the one the drives read next.
    lead_rows: Option<u32>,
    /// The formation speed limit (m/s).
    max_speed: Option<f64>,
    /// The characteristic length (m) of the metric diag(1, 1, L²).
    characteristic_length: Option<f64>,
    /// The drives' heartbeat consumer time (ms; default three cycles and at least 30 ms).
    heartbeat_consumer_ms: Option<u32>,
    /// false: the robots move independently, each on its own path (`[[robot]]`).
    pub(crate) coupled: Option<bool>,
    /// The least gap between two robots' footprints at every instant (m), robots on their own
    /// paths.
    pub(crate) clearance_m: Option<f64>,
    /// Every robot's own path, robots on their own paths.
    #[serde(default)]
    pub(crate) robot: Vec<RawRobotPath>,
    /// A drive of phases instead: robots on their own paths that join, drive coupled, part.
    #[serde(default)]
    phase: Vec<RawPhase>,
    /// How far a robot may stand from its place in the formation when it joins (m).
    dock_tolerance_m: Option<f64>,
    /// Robots that join or part may come closer than the clearance to each other within this
    /// distance of their places (m, along their paths).
    dock_approach_m: Option<f64>,
}

/// `[[phase]]`: robots on their own paths (`coupled = false`, `robot = [...]`) or the fleet's
/// formation on one path (`coupled = true`, `path`, `mode`, …).
#[derive(Deserialize, Clone)]
#[serde(deny_unknown_fields)]
struct RawPhase {
    coupled: bool,
    #[serde(default)]
    robot: Vec<RawRobotPath>,
    path: Option<String>,
    mode: Option<String>,
    theta: Option<f64>,
    eye: Option<[f64; 2]>,
}

/// `[[robot]]`: one robot's own path (its `start` is the robot's start pose in Σ_I) and mode.
#[derive(Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct RawRobotPath {
    /// The robot's name in the fleet.
    pub name: String,
    /// Its path file, relative to the settings file.
    pub path: String,
    /// fixed_theta | eye_catcher | tangent
    pub mode: Option<String>,
    /// θ of fixed_theta (rad).
    pub theta: Option<f64>,
    /// p_eye of eye_catcher (Σ_I, m).
    pub eye: Option<[f64; 2]>,
}

impl RawSettings {
    /// Whether the file gives the formation's own source of ξ_m (segments, a path or teleop).
    fn has_formation_source(&self) -> bool {
        !self.segment.is_empty() || self.path.is_some() || self.teleop.is_some()
    }

    /// The settings of one robot of an independent drive driving its own path as a formation
    /// of one: these settings with that robot's path and mode (it stands at its start heading).
    pub(crate) fn for_robot(&self, robot: &RawRobotPath) -> RawSettings {
        let path = Some(robot.path.clone());
        self.with_path(path, robot.mode.clone(), robot.theta, robot.eye, None)
    }

    /// The settings of a coupled phase: these settings with its path and mode.
    fn for_phase(&self, phase: &RawPhase) -> RawSettings {
        self.with_path(phase.path.clone(), phase.mode.clone(), phase.theta, phase.eye, self.initial_heading)
    }

    /// These settings with one path as their only source of ξ_m.
    fn with_path(
        &self,
        path: Option<String>,
        mode: Option<String>,
        theta: Option<f64>,
        eye: Option<[f64; 2]>,
        initial_heading: Option<f64>,
    ) -> RawSettings {
        RawSettings {
            segment: Vec::new(),
            path,
            mode,
            theta,
            eye,
            initial_heading,
            teleop: None,
            coupled: None,
            clearance_m: None,
            robot: Vec::new(),
            phase: Vec::new(),
            ..self.clone()
        }
    }
}

/// `teleop = { max = [vx, vy, ω], accel = [ax, ay, α], timeout_ms = 500 }`.
#[derive(Deserialize, Clone)]
#[serde(deny_unknown_fields)]
struct RawTeleop {
    max: [f64; 3],
    accel: [f64; 3],
    timeout_ms: Option<u32>,
}

/// Teleop's deadman time (ms) when the file gives none.
const DEFAULT_TELEOP_TIMEOUT_MS: u32 = 500;

/// Reads a settings file (TOML).
pub fn load_settings(path: &Path) -> Result<Settings> {
    settings_from(load_raw(path)?, path)
}

/// Reads a settings file (TOML) as written.
pub fn load_raw(path: &Path) -> Result<RawSettings> {
    let text = mprd_node::files::read_text(path).map_err(|e| anyhow!(e))?;
    toml::from_str(&text).map_err(|e| anyhow!(toml_error(path, &text, &e)))
}

/// Checks raw settings and builds [`Settings`]; `path` names the file in errors, and files the
/// settings name (the path) are relative to it.
pub fn settings_from(raw: RawSettings, path: &Path) -> Result<Settings> {
    let defaults = Settings::default();
    let file = path.display();
    let cycle_us = (raw.cycle_ms * 1000.0).round();
    if !(raw.cycle_ms.is_finite() && (0.0..=u32::MAX as f64).contains(&cycle_us)) {
        bail!("{file}: cycle_ms {} must be a multiple of 0.4 ms, at most 102.4 ms", raw.cycle_ms);
    }
    let lead_ms = raw.schedule_lead_ms.unwrap_or(defaults.schedule_lead_us as f64 / 1000.0);
    if !(lead_ms.is_finite() && (0.0..=60_000.0).contains(&lead_ms)) {
        bail!("{file}: schedule_lead_ms {lead_ms} must be from 0 to 60 000");
    }
    let mut segments = Vec::new();
    for (i, s) in raw.segment.iter().enumerate() {
        if !(s.duration_s.is_finite() && s.duration_s > 0.0 && s.duration_s < 1e7 && s.xi.iter().all(|v| v.is_finite()))
        {
            bail!("{file}: segment {}: xi must be finite and duration_s positive", i + 1);
        }
        segments.push(Segment { xi: s.xi, cycles: (s.duration_s * 1e6 / cycle_us.max(1.0)).round().max(1.0) as u32 });
    }
    let phases = if raw.phase.is_empty() {
        if raw.dock_tolerance_m.is_some() || raw.dock_approach_m.is_some() {
            bail!("{file}: dock_tolerance_m and dock_approach_m are for a drive of [[phase]]s");
        }
        None
    } else {
        if raw.coupled.is_some() || !raw.robot.is_empty() || raw.has_formation_source() {
            bail!("{file}: a drive of [[phase]]s gives every path in its phases, not in coupled, [[robot]], path, [[segment]] or teleop");
        }
        Some(phases_of(&raw, path)?)
    };
    let independent = match raw.coupled {
        Some(false) => Some(own_paths(&raw, &raw.robot, path)?),
        _ if phases.is_none() && (!raw.robot.is_empty() || raw.clearance_m.is_some()) => {
            bail!("{file}: [[robot]] and clearance_m are for robots on their own paths: set coupled = false")
        }
        _ => None,
    };
    let plan = match plan_of(&raw, path)? {
        Some((_, Some(h))) => {
            bail!("{file}: its path gives heading = {h} instead of a start: that is for a phase's path")
        }
        other => other.map(|(plan, _)| plan),
    };
    let teleop = raw.teleop.map(|t| TeleopSettings {
        max: t.max,
        accel: t.accel,
        timeout_ms: t.timeout_ms.unwrap_or(DEFAULT_TELEOP_TIMEOUT_MS),
    });
    let source = match (phases, independent, segments.is_empty(), plan, teleop) {
        (Some(phases), ..) => CommandSource::Phases(phases),
        (None, Some(own), true, None, None) => CommandSource::Independent(own),
        (None, Some(_), ..) => {
            bail!("{file}: coupled = false: every robot's path goes in its [[robot]] table, not in path, [[segment]] or teleop")
        }
        (None, None, false, None, None) => CommandSource::Segments(segments),
        (None, None, true, Some(plan), None) => CommandSource::Path(plan),
        (None, None, true, None, Some(teleop)) => CommandSource::Teleop(teleop),
        (None, None, true, None, None) => bail!("{file}: no [[segment]], no path and no teleop"),
        _ => bail!("{file}: give exactly one of [[segment]]s, path and teleop"),
    };
    let settings = Settings {
        cycle_us: cycle_us as u32,
        lookahead: raw.lookahead.unwrap_or(defaults.lookahead),
        schedule_lead_us: (lead_ms * 1000.0).round() as u32,
        max_uncertainty_us: raw.max_uncertainty_us.unwrap_or(defaults.max_uncertainty_us),
        align_cycles: raw.align_cycles.unwrap_or(defaults.align_cycles),
        source,
        max_rows_behind: raw.max_rows_behind.unwrap_or(defaults.max_rows_behind),
        state_timeout_cycles: raw.state_timeout_cycles.unwrap_or(defaults.state_timeout_cycles),
        lead_rows: raw.lead_rows.unwrap_or(defaults.lead_rows),
        max_speed: raw.max_speed.unwrap_or(defaults.max_speed),
        characteristic_length: raw.characteristic_length.unwrap_or(defaults.characteristic_length),
        heartbeat_consumer_ms: raw.heartbeat_consumer_ms.unwrap_or(defaults.heartbeat_consumer_ms),
        // The master sets it from its fleet.
        drive_lag_cycles: defaults.drive_lag_cycles,
    };
    // The one check the nodes make too.
    settings.validate().map_err(|e| anyhow!("{file}: {e}"))?;
    Ok(settings)
}

/// The path of `raw` (a path file relative to the settings file `path`) with its mode and
/// tracking law, if it names one; and the heading it gives instead of a start, if it does.
fn plan_of(raw: &RawSettings, path: &Path) -> Result<Option<(PlanSettings, Option<f64>)>> {
    let Some(file) = &raw.path else { return Ok(None) };
    let file = path.parent().map(|d| d.join(file)).unwrap_or_else(|| PathBuf::from(file));
    let text = mprd_node::files::read_text(&file).map_err(|e| anyhow!(e))?;
    let origin = file.display().to_string();
    let p = PlannedPath::from_toml_str(&text, &origin).map_err(|e| anyhow!(e))?;
    let heading = PlannedPath::heading_of_toml(&text, &origin).map_err(|e| anyhow!(e))?;
    let mode = match raw.mode.as_deref().unwrap_or("fixed_theta") {
        "fixed_theta" => DriveMode::FixedTheta(raw.theta.unwrap_or(0.0)),
        "tangent" => DriveMode::Tangent,
        "eye_catcher" => match raw.eye {
            Some([x, y]) => DriveMode::EyeCatcher(x, y),
            None => bail!("{}: mode eye_catcher needs eye = [x, y]", path.display()),
        },
        other => bail!("{}: mode '{other}': expected fixed_theta, eye_catcher or tangent", path.display()),
    };
    let tracking = match raw.tracking.as_deref().unwrap_or("mprd") {
        "mprd" => TrackingMethod::Planned { horizon: raw.horizon_s.unwrap_or(0.3) },
        "predecessor" => TrackingMethod::Predecessor,
        other => bail!("{}: tracking '{other}': expected mprd or predecessor", path.display()),
    };
    let plan = PlanSettings {
        start: [p.start.x, p.start.y, p.start.theta],
        pieces: p.pieces.clone(),
        speed: p.speed,
        accel: p.accel,
        decel: p.decel,
        mode,
        tracking,
        initial_heading: raw.initial_heading,
        steering: Vec::new(),
    };
    Ok(Some((plan, heading)))
}

/// The phases of `raw` (`[[phase]]`).
fn phases_of(raw: &RawSettings, path: &Path) -> Result<PhasedSettings> {
    let file = path.display();
    let distance = |name: &str, v: Option<f64>, default: f64| {
        let v = v.unwrap_or(default);
        if v.is_finite() && (0.0..=MAX_CLEARANCE).contains(&v) {
            Ok(v)
        } else {
            Err(anyhow!("{file}: {name} {v} must be from 0 to {MAX_CLEARANCE} m"))
        }
    };
    let clearance = distance("clearance_m", raw.clearance_m, DEFAULT_CLEARANCE_M)?;
    let dock_tolerance = distance("dock_tolerance_m", raw.dock_tolerance_m, DEFAULT_DOCK_TOLERANCE)?;
    let dock_approach = distance("dock_approach_m", raw.dock_approach_m, DEFAULT_DOCK_APPROACH)?;
    let mut phases = Vec::with_capacity(raw.phase.len());
    for (i, phase) in raw.phase.iter().enumerate() {
        let named = |e: anyhow::Error| anyhow!("phase {}: {e:#}", i + 1);
        if phase.coupled {
            if !phase.robot.is_empty() {
                bail!("{file}: phase {}: a coupled phase has one path, not robot = [...]", i + 1);
            }
            let (plan, heading) = plan_of(&raw.for_phase(phase), path)
                .map_err(named)?
                .ok_or_else(|| anyhow!("{file}: phase {}: a coupled phase needs a path", i + 1))?;
            if heading.is_some() {
                bail!("{file}: phase {}: a coupled phase's path gives its start (the formation's place)", i + 1);
            }
            phases.push(Phase::Coupled(plan));
        } else {
            if phase.path.is_some() || phase.mode.is_some() || phase.theta.is_some() || phase.eye.is_some() {
                bail!("{file}: phase {}: robots on their own paths give them in robot = [...]", i + 1);
            }
            let own = own_paths(raw, &phase.robot, path).map_err(named)?;
            if i == 0 && own.robots.iter().any(|r| r.heading.is_some()) {
                bail!("{file}: phase 1: every path begins at its start (heading is for a phase after another)");
            }
            phases.push(Phase::Own(own.robots));
        }
    }
    Ok(PhasedSettings { clearance, dock_tolerance, dock_approach, phases, cycles: 0 })
}

/// Every robot's own path in `robots` (of `raw`: `coupled = false`, or a phase), in the file's
/// order (the master puts them in the fleet's).
fn own_paths(raw: &RawSettings, robots_of: &[RawRobotPath], path: &Path) -> Result<IndependentSettings> {
    let file = path.display();
    let clearance = raw.clearance_m.unwrap_or(DEFAULT_CLEARANCE_M);
    if !(clearance.is_finite() && (0.0..=MAX_CLEARANCE).contains(&clearance)) {
        bail!("{file}: clearance_m {clearance} must be from 0 to {MAX_CLEARANCE} m");
    }
    if robots_of.is_empty() {
        bail!("{file}: coupled = false and no [[robot]] tables: every robot of the fleet needs its own path");
    }
    let mut robots = Vec::with_capacity(robots_of.len());
    for (i, r) in robots_of.iter().enumerate() {
        if robots_of[..i].iter().any(|o| o.name == r.name) {
            bail!("{file}: robot '{}' has two [[robot]] tables", r.name);
        }
        let (plan, heading) = plan_of(&raw.for_robot(r), path)
            .map_err(|e| anyhow!("robot '{}': {e}", r.name))?
            .ok_or_else(|| anyhow!("{file}: robot '{}' has no path", r.name))?;
        robots.push(RobotPath { robot: r.name.clone(), plan, heading });
    }
    Ok(IndependentSettings { clearance, robots, cycles: 0 })
}

/// The default least gap between two robots' footprints (m).
pub const DEFAULT_CLEARANCE_M: f64 = 0.10;

#[cfg(test)]
mod tests {
    use super::*;

    /// Settings a careless or hostile operator could write: each is refused, naming the field.
    #[test]
    fn hostile_values_are_refused_naming_the_field() {
        let dir = std::env::temp_dir().join(format!("mprd-settings-file-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
        let segment = "[[segment]]\nxi = [0.1, 0.0, 0.0]\nduration_s = 1.0\n";
        let cases = [
            ("cycle_ms = 1e300\n", "cycle_ms"),
            ("cycle_ms = nan\n", "cycle_ms"),
            ("cycle_ms = 10.0\nlookahead = 4294967295\n", "lookahead"),
            ("cycle_ms = 10.0\nschedule_lead_ms = -1.0\n", "schedule_lead_ms"),
            ("cycle_ms = 10.0\nmax_uncertainty_us = inf\n", "max_uncertainty_us"),
            ("cycle_ms = 10.0\nmax_speed = inf\n", "max_speed"),
            ("cycle_ms = 10.0\nmax_speed = 1e300\n", "max_speed"),
            ("cycle_ms = 10.0\nmax_speed = -1.0\n", "max_speed"),
            ("cycle_ms = 10.0\ncharacteristic_length = 0.0\n", "characteristic_length"),
            ("cycle_ms = 10.0\nlead_rows = 99\n", "lead_rows"),
            ("cycle_ms = 20.0\nheartbeat_consumer_ms = 40\n", "heartbeat_consumer_ms"),
            ("cycle_ms = 20.0\nheartbeat_consumer_ms = 70000\n", "heartbeat_consumer_ms"),
            ("cycle_ms = 10.0\nstate_timeout_cycles = 0\n", "state_timeout_cycles"),
            ("cycle_ms = 10.0\nalign_cycles = 4294967295\n", "align_cycles"),
        ];
        for (i, (head, field)) in cases.iter().enumerate() {
            let path = dir.join(format!("s{i}.toml"));
            std::fs::write(&path, format!("{head}{segment}")).unwrap_or_else(|e| panic!("{e}"));
            let e = load_settings(&path).err().map(|e| e.to_string()).unwrap_or_default();
            assert!(e.contains(field), "{head}: {e}");
        }
        let bad_segments = [
            "xi = [nan, 0.0, 0.0]\nduration_s = 1.0\n",
            "xi = [0.1, 0.0, 0.0]\nduration_s = -1.0\n",
            "xi = [0.1, 0.0, 0.0]\nduration_s = 1e300\n",
            "xi = [inf, 0.0, 0.0]\nduration_s = 1.0\n",
        ];
        for (i, body) in bad_segments.iter().enumerate() {
            let path = dir.join(format!("g{i}.toml"));
            std::fs::write(&path, format!("cycle_ms = 10.0\n[[segment]]\n{body}")).unwrap_or_else(|e| panic!("{e}"));
            let e = load_settings(&path).err().map(|e| e.to_string()).unwrap_or_default();
            assert!(e.contains("segment 1"), "{body}: {e}");
        }
        let teleop = dir.join("t.toml");
        std::fs::write(&teleop, "cycle_ms = 10.0\nteleop = { max = [nan, 0.1, 0.1], accel = [1.0, 1.0, 1.0] }\n")
            .unwrap_or_else(|e| panic!("{e}"));
        let e = load_settings(&teleop).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(e.contains("teleop.max"), "{e}");
        let _ = std::fs::remove_dir_all(dir);
    }

    /// Phases written wrongly: each refused, naming what is wrong.
    #[test]
    fn bad_phases_are_named() {
        let dir = std::env::temp_dir().join(format!("mprd-phases-file-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
        let write = |name: &str, text: &str| std::fs::write(dir.join(name), text).unwrap_or_else(|e| panic!("{e}"));
        let path = |start: &str| format!("{start}\nspeed = 0.3\naccel = 0.3\ndecel = 0.3\n[[segment]]\nline = 1.0\n");
        write("a.toml", &path("start = [0.0, 0.0, 0.0]"));
        write("b.toml", &path("start = [0.0, 1.0, 0.0]"));
        write("h.toml", &path("heading = 0.5"));
        write("both.toml", &path("start = [0.0, 0.0, 0.0]\nheading = 0.5"));
        let own = "[[phase]]\ncoupled = false\nrobot = [{ name = \"a\", path = \"a.toml\" }, { name = \"b\", path = \"b.toml\" }]\n";
        let out = "[[phase]]\ncoupled = false\nrobot = [{ name = \"a\", path = \"h.toml\" }, { name = \"b\", path = \"h.toml\" }]\n";
        let coupled = "[[phase]]\ncoupled = true\npath = \"a.toml\"\n";
        let cases = [
            (format!("cycle_ms = 20.0\n{own}{coupled}{out}"), ""),
            (format!("cycle_ms = 20.0\npath = \"a.toml\"\n{own}"), "not in coupled, [[robot]], path"),
            (format!("cycle_ms = 20.0\n{own}[[phase]]\ncoupled = true\n"), "phase 2: a coupled phase needs a path"),
            (
                format!("cycle_ms = 20.0\n{own}[[phase]]\ncoupled = true\npath = \"a.toml\"\nrobot = [{{ name = \"a\", path = \"a.toml\" }}]\n"),
                "phase 2: a coupled phase has one path",
            ),
            ("cycle_ms = 20.0\n[[phase]]\ncoupled = false\npath = \"a.toml\"\n".to_string(), "phase 1: robots on their own paths"),
            (format!("cycle_ms = 20.0\n{out}"), "phase 1: every path begins at its start"),
            (format!("cycle_ms = 20.0\n{own}[[phase]]\ncoupled = true\npath = \"h.toml\"\n"), "gives its start"),
            (format!("cycle_ms = 20.0\ndock_tolerance_m = -1.0\n{own}"), "dock_tolerance_m"),
            (format!("cycle_ms = 20.0\ndock_approach_m = inf\n{own}"), "dock_approach_m"),
            ("cycle_ms = 20.0\ndock_tolerance_m = 0.01\npath = \"a.toml\"\n".to_string(), "for a drive of [[phase]]s"),
            ("cycle_ms = 20.0\npath = \"h.toml\"\n".to_string(), "that is for a phase's path"),
            (format!("cycle_ms = 20.0\n{own}{coupled}{coupled}"), "two coupled phases in a row"),
            ("cycle_ms = 20.0\n[[phase]]\ncoupled = false\nrobot = [{ name = \"a\", path = \"both.toml\" }]\n".to_string(), "not both"),
        ];
        for (i, (text, want)) in cases.iter().enumerate() {
            let file = dir.join(format!("p{i}.toml"));
            std::fs::write(&file, text).unwrap_or_else(|e| panic!("{e}"));
            match (load_settings(&file), want.is_empty()) {
                (Ok(s), true) => assert!(matches!(s.source, CommandSource::Phases(ref p) if p.phases.len() == 3)),
                (Ok(_), false) => panic!("{text}: accepted, expected '{want}'"),
                (Err(e), true) => panic!("{text}: {e:#}"),
                (Err(e), false) => assert!(format!("{e:#}").contains(want), "{text}\n→ {e:#}"),
            }
        }
        let _ = std::fs::remove_dir_all(dir);
    }
}
