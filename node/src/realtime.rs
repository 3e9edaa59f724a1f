//! Real-time scheduling of a node's cycle thread, the way robot controllers do it (ros2_control's
//! realtime tools): `SCHED_FIFO` at a configurable priority, and the process's memory locked so
//! that a page fault cannot stall a cycle. Where the operating system does not permit either
//! (no root, no `CAP_SYS_NICE`/`CAP_IPC_LOCK`, an `RLIMIT_RTPRIO` of 0, another OS), the node
//! logs one warning and runs with normal scheduling.

/// How the calling thread ended up being scheduled.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Scheduling {
    /// `SCHED_FIFO` at this priority.
    Fifo(i32),
    /// Normal scheduling: real time was off, or refused for this reason.
    Normal(String),
}

impl Scheduling {
    /// For the status: "SCHED_FIFO 50, memory locked", "normal (…)".
    pub fn describe(&self, memory_locked: bool) -> String {
        let memory = if memory_locked { ", memory locked" } else { "" };
        match self {
            Scheduling::Fifo(p) => format!("SCHED_FIFO {p}{memory}"),
            Scheduling::Normal(why) => format!("normal scheduling ({why}){memory}"),
        }
    }
}

/// Puts the calling thread under `SCHED_FIFO` at `priority` (1–99; 0 leaves it normal).
pub fn make_thread_realtime(priority: i32) -> Scheduling {
    if priority <= 0 {
        return Scheduling::Normal("real time off".into());
    }
    #[cfg(target_os = "linux")]
    {
        let priority = priority.min(99);
        let param = libc::sched_param { sched_priority: priority };
        // SAFETY: sched_setscheduler on the calling thread (pid 0) with a valid parameter struct.
        let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        if rc == 0 {
            Scheduling::Fifo(priority)
        } else {
            Scheduling::Normal(format!("SCHED_FIFO {priority} not permitted: {}", std::io::Error::last_os_error()))
        }
    }
    #[cfg(not(target_os = "linux"))]
    {
        Scheduling::Normal("SCHED_FIFO needs Linux".into())
    }
}

/// The nice value a node gives the calling thread, and so every thread it starts afterwards
/// (Zenoh's, tokio's, the log writer): above ordinary processes, below the `SCHED_FIFO` cycle.
/// Without it, an operator's tool or a build starting on the robot's computer starves the
/// threads that receive the robots' states, while the real-time cycle runs on time.
pub const NODE_NICE: i32 = -10;

/// Sets the calling thread's nice value to `nice` (threads it starts later inherit it); an error
/// where not permitted (lowering it needs `CAP_SYS_NICE` or an `RLIMIT_NICE`).
pub fn renice_thread(nice: i32) -> Result<(), String> {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: gettid and setpriority take plain integers; on Linux PRIO_PROCESS with a
        // thread id sets that thread only.
        let rc = unsafe {
            let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
            libc::setpriority(libc::PRIO_PROCESS, tid, nice)
        };
        if rc == 0 {
            Ok(())
        } else {
            Err(format!("nice {nice} not permitted: {}", std::io::Error::last_os_error()))
        }
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = nice;
        Err("setting a thread's nice value needs Linux".into())
    }
}

/// Locks the process's memory (`mlockall`) so that no page of it is ever swapped out; an error
/// where not permitted. Pages are locked as they are first touched (`MCL_ONFAULT`): with plain
/// `MCL_FUTURE` every new mapping is populated at once while the process's memory map is locked,
/// and a network thread mapping a large buffer then stalls every other thread that touches the
/// memory map (seen here: the cycle loop held up by 4.6 ms while a frozen peer made Zenoh buffer).
pub fn lock_memory() -> Result<(), String> {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: mlockall takes flags only.
        let mut rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE | libc::MCL_ONFAULT) };
        if rc != 0 && std::io::Error::last_os_error().raw_os_error() == Some(libc::EINVAL) {
            // A kernel before 4.4 has no MCL_ONFAULT.
            // SAFETY: as above.
            rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        }
        if rc == 0 {
            Ok(())
        } else {
            Err(format!("mlockall not permitted: {}", std::io::Error::last_os_error()))
        }
    }
    #[cfg(not(target_os = "linux"))]
    {
        Err("mlockall needs Linux".into())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn off_means_normal_and_a_refusal_is_reported_not_fatal() {
        assert_eq!(make_thread_realtime(0), Scheduling::Normal("real time off".into()));
        // In a thread of its own, so that the test runner's threads stay as they are.
        let s = std::thread::spawn(|| make_thread_realtime(10)).join().unwrap_or(Scheduling::Normal("panic".into()));
        match s {
            Scheduling::Fifo(p) => assert_eq!(p, 10),
            Scheduling::Normal(why) => assert!(why.contains("not permitted"), "{why}"),
        }
        assert!(Scheduling::Fifo(50).describe(true).contains("SCHED_FIFO 50, memory locked"));
    }
}
