//! Metrics and reports only: Wilson intervals, the episode tables every job writes (`report`,
//! `plots`), the experts', keypoints' and prompts' tables, and provenance. Nothing here runs
//! an episode or trains; the jobs do and hand their records in.

pub mod experts;
pub mod keypoints;
pub mod plots;
pub mod protocol;
pub mod prompts;
pub mod provenance;
pub mod report;
pub mod stats;
pub mod sweep;

/// Wilson score interval for `k` successes in `n` trials at 95 % confidence.
pub fn wilson(k: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let z = 1.959_963_984_540_054;
    let (n, p) = (n as f64, k as f64 / n as f64);
    let denom = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denom;
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / denom;
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

#[cfg(test)]
mod tests {
    #[test]
    fn wilson_matches_published_values() {
        // 8/10: (0.4902, 0.9433); 0/20: (0, 0.1611); 20/20: (0.8389, 1) — standard tables.
        let (lo, hi) = super::wilson(8, 10);
        assert!((lo - 0.4902).abs() < 1e-4 && (hi - 0.9433).abs() < 1e-4, "{lo} {hi}");
        let (lo, hi) = super::wilson(0, 20);
        assert!(lo == 0.0 && (hi - 0.1611).abs() < 1e-4);
        let (lo, hi) = super::wilson(20, 20);
        assert!((lo - 0.8389).abs() < 1e-4 && (hi - 1.0).abs() < 1e-12);
    }
}
