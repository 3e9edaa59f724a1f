//! Helpers of the benchmark binaries (`mprd-*-bench`): percentiles of measured samples.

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
