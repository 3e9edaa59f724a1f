//! Scenario files: one simulated test drive (fleet, drive settings with path, drive mode and
//! tracking law, and the simulation's clock and network errors), as `mprd-host launch` runs it.
//!
//! ```toml
//! name = "pair"
//! fleet = "../examples/pair.toml"       # relative to the scenario file
//!
//! [drive]                                # as a settings file (see `mprd-host settings`)
//! cycle_ms = 10.0
//! path = "paths/test-drive.toml"
//! mode = "fixed_theta"
//! tracking = "mprd"
//!
//! [simulation]
//! seed = 1
//! delay_ms = 1.0                         # every received real-time message, each node
//! jitter_ms = 4.0
//! loss = 0.0
//! [simulation.clock.slave]               # per robot; others run on true time
//! offset_ms = 350.0
//! drift_ppm = -80.0
//! [[simulation.fault]]                   # a wheel fault during the drive (any number)
//! robot = "slave"
//! wheel = 13                             # wheel (cell) id
//! at_s = 5.0                             # seconds after the drive's start
//! kind = "free"                          # steer_blocked | wheel_blocked | free
//! ```
//!
//! `can_log = true` under `[simulation]` has every node log its bus traffic in candump format
//! to `OUT/can/<robot>.log` (`--can-log`). `drives = "process"` runs each robot's simulated
//! drives in a process of their own (`mprd-drive-sim`) on a CAN hub of its own (`mprd-can-hub`),
//! reached over socketcand; the default `"in_process"` runs them inside the node.

use crate::settings_file::{settings_from, toml_error, RawSettings};
use anyhow::{anyhow, bail, Result};
use mprd_common::fleet::Fleet;
use mprd_common::messages::Settings;
use mprd_node::impair::Impairment;
use mprd_node::wheel_faults::InjectedFault;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Copy, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawClock {
    #[serde(default)]
    offset_ms: f64,
    #[serde(default)]
    drift_ppm: f64,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSimulation {
    #[serde(default = "one")]
    seed: u64,
    #[serde(default)]
    delay_ms: f64,
    #[serde(default)]
    jitter_ms: f64,
    #[serde(default)]
    loss: f64,
    #[serde(default)]
    clock: BTreeMap<String, RawClock>,
    #[serde(default)]
    fault: Vec<RawFault>,
    #[serde(default)]
    can_log: bool,
    #[serde(default)]
    drives: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFault {
    robot: String,
    wheel: u32,
    at_s: f64,
    kind: String,
}

fn one() -> u64 {
    1
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScenario {
    name: String,
    #[serde(default)]
    description: String,
    fleet: String,
    drive: RawSettings,
    #[serde(default)]
    simulation: RawSimulation,
}

/// A robot's simulated clock error.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ClockError {
    /// Offset from true time (ms).
    pub offset_ms: f64,
    /// Drift (ppm).
    pub drift_ppm: f64,
}

/// A loaded, checked scenario.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// Scenario name.
    pub name: String,
    /// What it shows.
    pub description: String,
    /// The fleet file.
    pub fleet_file: PathBuf,
    /// The fleet.
    pub fleet: Fleet,
    /// Wheel faults the simulated drives inject during the drive: (robot, fault).
    pub faults: Vec<(String, InjectedFault)>,
    /// The drive settings (path, mode, tracking, T_d, lookahead).
    pub settings: Settings,
    /// Network impairment of every node's received messages.
    pub network: Impairment,
    /// Clock error of each robot (robots not named run on true time).
    pub clocks: BTreeMap<String, ClockError>,
    /// Whether every node logs its CAN traffic (`OUT/can/<robot>.log`, candump format).
    pub can_log: bool,
    /// Where the simulated drives run.
    pub drives: DrivesIn,
}

/// Where a scenario's simulated drives run (`[simulation] drives`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DrivesIn {
    /// In each node's process, on an in-process virtual bus (`"in_process"`, the default: the
    /// faster).
    #[default]
    NodeProcess,
    /// Each robot's drives in a process of their own (`mprd-drive-sim`) on a CAN hub of its own
    /// (`mprd-can-hub`), which the node reaches over socketcand (`"process"`).
    OwnProcess,
}

impl Scenario {
    /// Reads and checks a scenario file; `tracking` overrides the drive's tracking law.
    pub fn load(path: &Path, tracking: Option<&str>) -> Result<Scenario> {
        let text = mprd_node::files::read_text(path).map_err(|e| anyhow!("scenario: {e}"))?;
        let mut raw: RawScenario = toml::from_str(&text).map_err(|e| anyhow!(toml_error(path, &text, &e)))?;
        if let Some(t) = tracking {
            raw.drive.tracking = Some(t.to_string());
        }
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        let fleet_file = dir.join(&raw.fleet);
        let fleet = mprd_node::files::load_fleet(&fleet_file).map_err(|e| anyhow!("{}: fleet: {e}", path.display()))?;
        // The speed profile respects the fleet's steering, as the master's plan will.
        let settings = settings_from(raw.drive, path)?.for_fleet(&fleet);
        settings.validate().map_err(|e| anyhow!("{}: [drive]: {e}", path.display()))?;
        let phased = matches!(settings.source, mprd_common::messages::CommandSource::Phases(_));
        if settings.plan().is_none() && settings.independent().is_none() && !phased {
            bail!(
                "{}: [drive] needs a path (or coupled = false with every robot's own path): a scenario drives planned paths",
                path.display()
            );
        }
        let sim = raw.simulation;
        let network = Impairment { delay_ms: sim.delay_ms, jitter_ms: sim.jitter_ms, loss: sim.loss, seed: sim.seed };
        network.check().map_err(|e| anyhow!("{}: [simulation]: {e}", path.display()))?;
        let mut clocks = BTreeMap::new();
        for (robot, c) in sim.clock {
            if !fleet.robots.iter().any(|r| r.name == robot) {
                bail!("{}: [simulation.clock.{robot}]: the fleet has no robot '{robot}'", path.display());
            }
            if !(c.offset_ms.is_finite() && c.offset_ms.abs() <= 3_600_000.0) {
                bail!(
                    "{}: [simulation.clock.{robot}]: offset_ms {} must be within an hour",
                    path.display(),
                    c.offset_ms
                );
            }
            if !(c.drift_ppm.is_finite() && c.drift_ppm.abs() <= 1000.0) {
                bail!("{}: [simulation.clock.{robot}]: drift_ppm {} must be within ±1000", path.display(), c.drift_ppm);
            }
            clocks.insert(robot, ClockError { offset_ms: c.offset_ms, drift_ppm: c.drift_ppm });
        }
        let mut faults = Vec::new();
        for (i, f) in sim.fault.iter().enumerate() {
            let at = format!("{}: [[simulation.fault]] {}", path.display(), i + 1);
            let Some(robot) = fleet.robots.iter().find(|r| r.name == f.robot) else {
                bail!("{at}: the fleet has no robot '{}'", f.robot);
            };
            if robot.model.wheel(f.wheel).is_none() {
                let ids: Vec<String> = robot.model.wheels.iter().map(|w| w.id.to_string()).collect();
                bail!("{at}: robot '{}' has no wheel {} (its wheels: {})", f.robot, f.wheel, ids.join(", "));
            }
            if !(f.at_s.is_finite() && f.at_s >= 0.0) {
                bail!("{at}: at_s {} must be a non-negative number of seconds", f.at_s);
            }
            let Some(kind) = InjectedFault::kind(&f.kind) else {
                bail!("{at}: kind '{}': expected steer_blocked, wheel_blocked or free", f.kind);
            };
            faults.push((f.robot.clone(), InjectedFault { wheel: f.wheel, at_s: f.at_s, kind }));
        }
        let drives = match sim.drives.as_deref() {
            None | Some("in_process") => DrivesIn::NodeProcess,
            Some("process") => DrivesIn::OwnProcess,
            Some(other) => {
                bail!("{}: [simulation]: drives = \"{other}\": expected \"in_process\" or \"process\"", path.display())
            }
        };
        if drives == DrivesIn::OwnProcess && !faults.is_empty() {
            bail!(
                "{}: [[simulation.fault]] needs drives = \"in_process\": wheel faults are injected by the node into \
                 the drives it simulates itself",
                path.display()
            );
        }
        Ok(Scenario {
            name: raw.name,
            description: raw.description,
            fleet_file,
            fleet,
            faults,
            settings,
            network,
            clocks,
            can_log: sim.can_log,
            drives,
        })
    }

    /// The clock error of `robot`.
    pub fn clock(&self, robot: &str) -> ClockError {
        self.clocks.get(robot).copied().unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).expect("write");
        p
    }

    fn dir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("mprd-scenario-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&d).expect("dir");
        let examples = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/examples");
        for f in ["pair.toml", "robot2.toml", "robot3.toml", "s-curve.toml"] {
            std::fs::copy(examples.join(f), d.join(f)).expect("copy");
        }
        d
    }

    #[test]
    fn a_scenario_loads_with_its_fleet_path_and_simulation() {
        let d = dir("ok");
        let p = write(
            &d,
            "s.toml",
            "name = \"pair\"\nfleet = \"pair.toml\"\n[drive]\ncycle_ms = 10\npath = \"s-curve.toml\"\n\
             [simulation]\njitter_ms = 3\n[simulation.clock.slave]\noffset_ms = 250\ndrift_ppm = -80\n",
        );
        let s = Scenario::load(&p, Some("predecessor")).expect("valid");
        assert_eq!(s.fleet.robots.len(), 2);
        assert_eq!(s.settings.cycle_us, 10_000);
        assert_eq!(s.clock("slave"), ClockError { offset_ms: 250.0, drift_ppm: -80.0 });
        assert_eq!(s.clock("master"), ClockError::default());
        assert_eq!(s.network.jitter_ms, 3.0);
        assert!(!s.can_log, "no CAN log unless asked for");
        let plan = s.settings.plan().cloned().expect("plan");
        assert_eq!(plan.tracking, mprd_common::tracking::TrackingMethod::Predecessor);
    }

    #[test]
    fn drives_run_in_the_node_unless_the_scenario_says_process() {
        let d = dir("drives");
        let base =
            "name = \"x\"\nfleet = \"pair.toml\"\n[drive]\ncycle_ms = 10\npath = \"s-curve.toml\"\n[simulation]\n";
        let p = write(&d, "a.toml", base);
        assert_eq!(Scenario::load(&p, None).map(|s| s.drives).ok(), Some(DrivesIn::NodeProcess));
        let p = write(&d, "b.toml", &format!("{base}drives = \"process\"\ncan_log = true\n"));
        let s = Scenario::load(&p, None).expect("valid");
        assert_eq!((s.drives, s.can_log), (DrivesIn::OwnProcess, true));
        let p = write(&d, "c.toml", &format!("{base}drives = \"elsewhere\"\n"));
        let e = Scenario::load(&p, None).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(e.contains("c.toml") && e.contains("\"elsewhere\"") && e.contains("\"process\""), "{e}");
        let fault = "[[simulation.fault]]\nrobot = \"slave\"\nwheel = 13\nat_s = 1\nkind = \"free\"\n";
        let p = write(&d, "d.toml", &format!("{base}drives = \"process\"\n{fault}"));
        let e = Scenario::load(&p, None).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(e.contains("d.toml") && e.contains("in_process"), "{e}");
    }

    #[test]
    fn bad_scenarios_name_file_line_and_field() {
        let d = dir("bad");
        let p = write(
            &d,
            "a.toml",
            "name = \"x\"\nfleet = \"pair.toml\"\n[drive]\ncycle_ms = 10\npath = \"s-curve.toml\"\nspeed = 3\n",
        );
        let e = Scenario::load(&p, None).unwrap_err().to_string();
        assert!(e.contains("a.toml: line 6") && e.contains("speed"), "{e}");
        let p = write(
            &d,
            "b.toml",
            "name = \"x\"\nfleet = \"pair.toml\"\n[drive]\ncycle_ms = 10\npath = \"s-curve.toml\"\n[simulation.clock.ghost]\noffset_ms = 1\n",
        );
        let e = Scenario::load(&p, None).unwrap_err().to_string();
        assert!(e.contains("no robot 'ghost'"), "{e}");
        let p = write(&d, "c.toml", "name = \"x\"\nfleet = \"pair.toml\"\n[drive]\ncycle_ms = 10\npath = \"s-curve.toml\"\n[simulation]\nloss = 2\n");
        let e = Scenario::load(&p, None).unwrap_err().to_string();
        assert!(e.contains("[simulation]") && e.contains("loss 2"), "{e}");
        let p = write(
            &d,
            "d.toml",
            "name = \"x\"\nfleet = \"missing.toml\"\n[drive]\ncycle_ms = 10\npath = \"s-curve.toml\"\n",
        );
        let e = Scenario::load(&p, None).unwrap_err().to_string();
        assert!(e.contains("missing.toml"), "{e}");
        let p = write(&d, "e.toml", "name = \"x\"\nfleet = \"pair.toml\"\n[drive]\ncycle_ms = 10\npath = \"s-curve.toml\"\ntracking = \"psychic\"\n");
        let e = Scenario::load(&p, None).unwrap_err().to_string();
        assert!(e.contains("psychic"), "{e}");
    }
}
