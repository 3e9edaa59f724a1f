//! A watch on the node's own process: a thread per CPU that wakes every [`PERIOD`] and records
//! by how much it woke late. When the operating system (or a hypervisor) does not run the process for a
//! while, every thread of it stops, this one included, and the gap shows the stall — without
//! anything in the cycle loop to measure it, which is what the stall delays.
//!
//! A node held longer than its drives' table lead underruns them, and a slave held longer than
//! the master's lookahead receives commands late: the cycle loop reads the gaps once per
//! cycle ([`StallWatch::take`]) so that such effects can be told apart from faults of
//! mprd's own (reported in the node's status, and by the drive's summary).

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How often the watch thread wakes.
pub const PERIOD: Duration = Duration::from_millis(2);

/// Gaps shorter than this (µs) are a sleeping thread's ordinary wake-up latency, not a hold, and
/// are left out of [`Held::total_us`].
pub const HOLD_THRESHOLD_US: u64 = 500;

/// The scheduling gaps of this process since they were last taken.
#[derive(Debug, Default)]
pub struct StallWatch {
    longest_us: AtomicU64,
    total_us: AtomicU64,
}

/// What the machine held of this process over one interval (µs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Held {
    /// The longest single gap of any one watch thread (µs).
    pub longest_us: u64,
    /// The sum of all gaps of [`HOLD_THRESHOLD_US`] or more, over every CPU's watch thread (µs):
    /// an upper bound of how long the machine kept any one thread of the process from running,
    /// since holds of different CPUs can delay one thread one after another.
    pub total_us: u64,
}

impl StallWatch {
    /// Starts the watch threads of this process (they run as long as the process does): one per
    /// CPU, each pinned to its CPU where the system permits, so that a CPU the machine did not
    /// run (a virtual machine's vCPU held by its host) shows even while the other CPUs ran.
    pub fn spawn() -> std::io::Result<Arc<StallWatch>> {
        let watch = Arc::new(StallWatch::default());
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get()).min(64);
        for cpu in 0..cpus {
            let w = watch.clone();
            std::thread::Builder::new().name(format!("mprd-stall-watch-{cpu}")).spawn(move || {
                pin_to_cpu(cpu);
                loop {
                    let before = Instant::now();
                    std::thread::sleep(PERIOD);
                    w.note(before.elapsed().saturating_sub(PERIOD));
                }
            })?;
        }
        Ok(watch)
    }

    /// Records a gap (the time the watch thread woke after it was due).
    pub fn note(&self, gap: Duration) {
        let us = gap.as_micros().min(u64::MAX as u128) as u64;
        self.longest_us.fetch_max(us, Ordering::Relaxed);
        if us >= HOLD_THRESHOLD_US {
            self.total_us.fetch_add(us, Ordering::Relaxed);
        }
    }

    /// The gaps since the previous call, and starts a new interval.
    pub fn take(&self) -> Held {
        Held {
            longest_us: self.longest_us.swap(0, Ordering::Relaxed),
            total_us: self.total_us.swap(0, Ordering::Relaxed),
        }
    }
}

/// How late a cycle woke beyond what the machine's holds explain, judged one cycle late: a watch
/// thread learns of a hold only when it runs again, which can be after the cycle thread (the
/// higher priority) has already woken late and taken the gaps. So the lateness of cycle k is
/// set against the holds taken in cycles k − 1, k and k + 1 (a run's last cycle, one of the
/// run-out after its end, is not judged).
#[derive(Debug, Clone, Copy, Default)]
pub struct LatenessJudge {
    /// The previous cycle's lateness and the holds that explained it so far (µs).
    pending: Option<(u64, u64)>,
    /// The holds taken in the previous cycle (µs).
    held_before_us: u64,
}

impl LatenessJudge {
    /// This cycle woke `woke_late_us` late and took `held_us` of holds (µs). Returns the previous
    /// cycle's lateness that no hold explains (µs), now that every hold that could explain it is
    /// known.
    pub fn cycle(&mut self, woke_late_us: u64, held_us: u64) -> Option<u64> {
        let judged = self.pending.map(|(late, explained)| late.saturating_sub(explained + held_us));
        self.pending = Some((woke_late_us, held_us + self.held_before_us));
        self.held_before_us = held_us;
        judged
    }
}

/// Pins the calling thread to `cpu` (best effort: unpinned where not permitted).
fn pin_to_cpu(cpu: usize) {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: a zeroed cpu_set_t is the empty set; CPU_SET stays within its bounds (cpu < 64
        // < CPU_SETSIZE); sched_setaffinity(0, …) applies to the calling thread.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(cpu, &mut set);
            let _ = libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = cpu;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_hold_the_watch_reports_a_cycle_late_still_explains_the_lateness() {
        let mut j = LatenessJudge::default();
        assert_eq!(j.cycle(0, 0), None);
        // Cycle 1 wakes 18 ms late; the watch threads report the 19 ms hold only in cycle 2.
        assert_eq!(j.cycle(18_000, 0), Some(0));
        assert_eq!(j.cycle(0, 19_000), Some(0), "the hold taken next explains it");
        // A late wake that no hold explains, before or after, counts in full.
        assert_eq!(j.cycle(0, 0), Some(0));
        assert_eq!(j.cycle(3_000, 0), Some(0));
        assert_eq!(j.cycle(0, 0), Some(3_000));
        // Partly explained by the hold of the cycle before.
        assert_eq!(j.cycle(0, 1_000), Some(0));
        assert_eq!(j.cycle(2_500, 0), Some(0));
        assert_eq!(j.cycle(0, 0), Some(1_500));
    }

    #[test]
    fn the_gaps_are_taken_once() {
        let w = StallWatch::default();
        w.note(Duration::from_micros(600));
        w.note(Duration::from_millis(70));
        w.note(Duration::from_micros(100));
        assert_eq!(w.take(), Held { longest_us: 70_000, total_us: 70_600 });
        assert_eq!(w.take(), Held::default());
    }
}
