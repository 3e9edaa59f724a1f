//! Helpers of the benchmark binaries (`mprd-*-bench`) and of `launch`'s footprint: percentiles of
//! measured samples, and a process's CPU time from `/proc`.

/// The value at fraction `p` (0 to 1) of `sorted` (ascending; nearest rank), NaN when empty.
pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() as f64 - 1.0) * p.clamp(0.0, 1.0)).round() as usize]
}

/// p50, p99, p99.9 and the maximum of `v` (NaN each when empty).
pub fn percentiles(mut v: Vec<f64>) -> (f64, f64, f64, f64) {
    v.sort_by(f64::total_cmp);
    (percentile(&v, 0.5), percentile(&v, 0.99), percentile(&v, 0.999), v.last().copied().unwrap_or(f64::NAN))
}

/// Clock ticks per second of `/proc/…/stat` times (`_SC_CLK_TCK`; 100 on Linux).
pub fn ticks_per_second() -> f64 {
    // SAFETY: sysconf only reads a constant of the system.
    let t = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    if t > 0 {
        t as f64
    } else {
        100.0
    }
}

/// utime + stime (s) from the text of a `/proc/…/stat` file; `None` if it does not parse.
pub fn cpu_seconds(stat: &str) -> Option<f64> {
    // The command name (field 2) is in parentheses and may contain spaces: count after it.
    let rest = &stat[stat.rfind(')')? + 1..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // After the name: state is field 3, utime field 14 and stime field 15 of the whole line.
    let utime: f64 = fields.get(11)?.parse().ok()?;
    let stime: f64 = fields.get(12)?.parse().ok()?;
    Some((utime + stime) / ticks_per_second())
}

/// CPU time (s) process `pid` has used so far; `None` if it is gone.
pub fn process_cpu_seconds(pid: u32) -> Option<f64> {
    cpu_seconds(&std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_by_nearest_rank() {
        let v: Vec<f64> = (1..=100).rev().map(f64::from).collect();
        let (p50, p99, p999, max) = percentiles(v);
        assert_eq!((p50, p99, p999, max), (51.0, 99.0, 100.0, 100.0));
        assert!(percentiles(Vec::new()).0.is_nan());
    }
}
