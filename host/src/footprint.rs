//! What a node process costs the machine, read from Linux's `/proc`: CPU time (whole process and
//! the simulated drives' thread `mprd-sim-drives`, or the drive-side processes when the drives
//! run in processes of their own) and peak resident memory. `launch` reads it at
//! the start and at the end of a drive and reports the share of a core in between.

use mprd_node::bench::cpu_seconds;
use serde::Serialize;
use std::path::PathBuf;
use std::time::Instant;

/// The name the node gives the thread that runs its simulated drives (`/proc/…/comm`).
const SIM_DRIVES_THREAD: &str = "mprd-sim-drives";

/// The `comm` of a `/proc/…/stat` line (the thread's name).
fn comm(stat: &str) -> Option<&str> {
    Some(&stat[stat.find('(')? + 1..stat.rfind(')')?])
}

/// CPU time used so far by one process, read at one instant.
#[derive(Debug, Clone, Copy)]
pub struct CpuReading {
    at: Instant,
    total_s: f64,
    sim_drives_s: f64,
}

/// One node process whose cost is measured (with its drive-side processes, if any).
#[derive(Debug, Clone)]
pub struct ProcessMeter {
    proc_dir: PathBuf,
    /// The `/proc` directories of the node's drive-side processes (CAN hub, drive simulator).
    drive_dirs: Vec<PathBuf>,
}

impl ProcessMeter {
    /// Measures node process `pid` and its simulated drives running as processes `drives`:
    /// their CPU counts as the node's simulated drives (peak memory is the node's own).
    pub fn with_drives(pid: u32, drives: Vec<u32>) -> Self {
        let dir = |pid: u32| PathBuf::from(format!("/proc/{pid}"));
        ProcessMeter { proc_dir: dir(pid), drive_dirs: drives.into_iter().map(dir).collect() }
    }

    /// The CPU time used so far; `None` where `/proc` cannot tell (not Linux, process gone).
    pub fn read(&self) -> Option<CpuReading> {
        let at = Instant::now();
        let mut total_s = cpu_seconds(&std::fs::read_to_string(self.proc_dir.join("stat")).ok()?)?;
        let mut sim_drives_s = 0.0;
        for d in &self.drive_dirs {
            let s = cpu_seconds(&std::fs::read_to_string(d.join("stat")).ok()?)?;
            total_s += s;
            sim_drives_s += s;
        }
        if let Ok(tasks) = std::fs::read_dir(self.proc_dir.join("task")) {
            for task in tasks.flatten() {
                let Ok(stat) = std::fs::read_to_string(task.path().join("stat")) else { continue };
                if comm(&stat) == Some(SIM_DRIVES_THREAD) {
                    sim_drives_s += cpu_seconds(&stat).unwrap_or(0.0);
                }
            }
        }
        Some(CpuReading { at, total_s, sim_drives_s })
    }

    /// Peak resident memory (MiB) so far (`VmHWM`).
    pub fn peak_rss_mib(&self) -> Option<f64> {
        let status = std::fs::read_to_string(self.proc_dir.join("status")).ok()?;
        let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
        let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
        Some(kib / 1024.0)
    }
}

/// A node's cost over a drive, as `summary.json` gives it.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct NodeFootprint {
    /// Robot name.
    pub robot: String,
    /// Share of one core (%) the whole node process used during the drive (with its drive-side
    /// processes, when the drives run in processes of their own).
    pub cpu_percent: f64,
    /// Of that, the share (%) of the thread that runs its simulated drives.
    pub sim_drives_cpu_percent: f64,
    /// Share of one core (%) without the simulated drives: what the node itself costs.
    pub node_cpu_percent: f64,
    /// Peak resident memory (MiB).
    pub rss_max_mib: Option<f64>,
}

impl NodeFootprint {
    /// The footprint of `robot` between two readings of its process; `None` if no time passed.
    pub fn between(robot: &str, start: CpuReading, end: CpuReading, rss_max_mib: Option<f64>) -> Option<Self> {
        let wall = end.at.duration_since(start.at).as_secs_f64();
        if wall <= 0.0 {
            return None;
        }
        let share = |a: f64, b: f64| ((b - a).max(0.0) / wall * 100.0 * 100.0).round() / 100.0;
        let cpu = share(start.total_s, end.total_s);
        let sim = share(start.sim_drives_s, end.sim_drives_s);
        Some(NodeFootprint {
            robot: robot.to_string(),
            cpu_percent: cpu,
            sim_drives_cpu_percent: sim,
            node_cpu_percent: ((cpu - sim).max(0.0) * 100.0).round() / 100.0,
            rss_max_mib,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mprd_node::bench::ticks_per_second;
    use std::time::Duration;

    #[test]
    fn stat_lines_parse_with_spaces_and_parentheses_in_the_name() {
        let line = "4242 (mprd (sim) x) S 1 2 3 4 5 6 7 8 9 10 250 50 0 0 20 0 9 0 100 0 0";
        assert_eq!(comm(line), Some("mprd (sim) x"));
        let t = cpu_seconds(line).expect("parses");
        assert!((t - 300.0 / ticks_per_second()).abs() < 1e-9, "{t}");
        assert_eq!(cpu_seconds("garbage"), None);
        assert_eq!(cpu_seconds("1 (x) S 1 2"), None);
    }

    #[test]
    fn footprint_is_the_share_of_a_core_between_readings() {
        let t0 = Instant::now();
        let a = CpuReading { at: t0, total_s: 1.0, sim_drives_s: 0.2 };
        let b = CpuReading { at: t0 + Duration::from_secs(10), total_s: 1.5, sim_drives_s: 0.4 };
        let f = NodeFootprint::between("front", a, b, Some(16.0)).expect("time passed");
        assert_eq!((f.cpu_percent, f.sim_drives_cpu_percent, f.node_cpu_percent), (5.0, 2.0, 3.0));
        assert!(NodeFootprint::between("front", a, a, None).is_none());
    }

    #[test]
    fn this_process_can_be_read() {
        let meter = ProcessMeter::with_drives(std::process::id(), Vec::new());
        if cfg!(target_os = "linux") {
            let r = meter.read().expect("own /proc");
            assert!(r.total_s >= 0.0);
            assert!(meter.peak_rss_mib().is_some_and(|m| m > 0.0));
        }
    }
}
