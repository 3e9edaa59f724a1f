//! The settings file (TOML), as `mprd-host settings FILE` reads it and as a scenario's `[drive]`
//! table holds it: cycle time, lookahead, limits, and exactly one source of ξ_m — segments of
//! constant ξ_m, a path file with its drive mode and tracking law, or teleop limits. Fields it
//! leaves out take [`Settings::default`]'s values; the nodes check the result once more.

use anyhow::{anyhow, bail, Result};
use mprd_common::messages::{
    CommandSource, IndependentSettings, PlanSettings, RobotPath, Segment, Settings, TeleopSettings, MAX_CLEARANCE,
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
    /// The settings of one robot of an independent drive driving its own path as a formation
    /// of one: these settings with that robot's path and mode.
    pub(crate) fn for_robot(&self, robot: &RawRobotPath) -> RawSettings {
        RawSettings {
            segment: Vec::new(),
            path: Some(robot.path.clone()),
            mode: robot.mode.clone(),
            theta: robot.theta,
            eye: robot.eye,
            initial_heading: None,
            teleop: None,
            coupled: None,
            clearance_m: None,
            robot: Vec::new(),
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
    let independent = match raw.coupled {
        Some(false) => Some(own_paths(&raw, path)?),
        _ if !raw.robot.is_empty() || raw.clearance_m.is_some() => {
            bail!("{file}: [[robot]] and clearance_m are for robots on their own paths: set coupled = false")
        }
        _ => None,
    };
    let plan = plan_of(&raw, path)?;
    let teleop = raw.teleop.map(|t| TeleopSettings {
        max: t.max,
        accel: t.accel,
        timeout_ms: t.timeout_ms.unwrap_or(DEFAULT_TELEOP_TIMEOUT_MS),
    });
    let source = match (independent, segments.is_empty(), plan, teleop) {
        (Some(own), true, None, None) => CommandSource::Independent(own),
        (Some(_), ..) => {
            bail!("{file}: coupled = false: every robot's path goes in its [[robot]] table, not in path, [[segment]] or teleop")
        }
        (None, false, None, None) => CommandSource::Segments(segments),
        (None, true, Some(plan), None) => CommandSource::Path(plan),
        (None, true, None, Some(teleop)) => CommandSource::Teleop(teleop),
        (None, true, None, None) => bail!("{file}: no [[segment]], no path and no teleop"),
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
/// tracking law, if it names one.
fn plan_of(raw: &RawSettings, path: &Path) -> Result<Option<PlanSettings>> {
    let Some(file) = &raw.path else { return Ok(None) };
    let file = path.parent().map(|d| d.join(file)).unwrap_or_else(|| PathBuf::from(file));
    let text = mprd_node::files::read_text(&file).map_err(|e| anyhow!(e))?;
    let p = PlannedPath::from_toml_str(&text, &file.display().to_string()).map_err(|e| anyhow!(e))?;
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
    Ok(Some(PlanSettings {
        start: [p.start.x, p.start.y, p.start.theta],
        pieces: p.pieces.clone(),
        speed: p.speed,
        accel: p.accel,
        decel: p.decel,
        mode,
        tracking,
        initial_heading: raw.initial_heading,
        steering: Vec::new(),
    }))
}

/// Every robot's own path of `raw` (`coupled = false`), in the file's order (the master puts
/// them in the fleet's).
fn own_paths(raw: &RawSettings, path: &Path) -> Result<IndependentSettings> {
    let file = path.display();
    let clearance = raw.clearance_m.unwrap_or(DEFAULT_CLEARANCE_M);
    if !(clearance.is_finite() && (0.0..=MAX_CLEARANCE).contains(&clearance)) {
        bail!("{file}: clearance_m {clearance} must be from 0 to {MAX_CLEARANCE} m");
    }
    if raw.robot.is_empty() {
        bail!("{file}: coupled = false and no [[robot]] tables: every robot of the fleet needs its own path");
    }
    let mut robots = Vec::with_capacity(raw.robot.len());
    for (i, r) in raw.robot.iter().enumerate() {
        if raw.robot[..i].iter().any(|o| o.name == r.name) {
            bail!("{file}: robot '{}' has two [[robot]] tables", r.name);
        }
        let plan = plan_of(&raw.for_robot(r), path)
            .map_err(|e| anyhow!("robot '{}': {e}", r.name))?
            .ok_or_else(|| anyhow!("{file}: robot '{}' has no path", r.name))?;
        robots.push(RobotPath { robot: r.name.clone(), plan });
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
}
