//! The statistics the tables and the regression check use.

/// Arithmetic mean; NaN for an empty slice.
pub fn mean(v: &[f64]) -> f64 {
    if v.is_empty() { f64::NAN } else { v.iter().sum::<f64>() / v.len() as f64 }
}

/// Sample standard deviation (n − 1 in the denominator, as the paper's tables: five
/// seeds of 65, 65, 65, 65, 70 give 2.24); 0 for fewer than two values.
pub fn sample_std(v: &[f64]) -> f64 {
    if v.len() < 2 {
        return 0.0;
    }
    let m = mean(v);
    (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
}

/// The Wilson score interval of a binomial proportion `p` observed over `n` trials,
/// at `z` standard deviations (1.96: 95%). Unlike the normal approximation it stays
/// inside [0, 1] and is not empty at p = 0 or 1, which small rollout counts need.
pub fn wilson_interval(p: f64, n: usize, z: f64) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let n = n as f64;
    let z2 = z * z;
    let centre = (p + z2 / (2.0 * n)) / (1.0 + z2 / n);
    let half = z / (1.0 + z2 / n) * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt();
    // Rounding must not push p itself out of its interval (at p = 0 or 1).
    ((centre - half).max(0.0).min(p), (centre + half).min(1.0).max(p))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sample_std_matches_the_papers_figures() {
        assert!((sample_std(&[65.0, 65.0, 65.0, 65.0, 70.0]) - 5f64.sqrt()).abs() < 1e-12);
        assert_eq!(sample_std(&[3.0]), 0.0);
        assert!((mean(&[1.0, 2.0, 6.0]) - 3.0).abs() < 1e-12);
    }

    #[test]
    fn wilson_interval_matches_its_closed_form() {
        // 16 of 20 at 95%: the textbook values.
        let (lo, hi) = wilson_interval(0.8, 20, 1.96);
        assert!((lo - 0.5840).abs() < 1e-3 && (hi - 0.9193).abs() < 1e-3, "{lo} {hi}");
        // All successes: the upper bound is 1 and the lower n/(n + z²).
        let (lo, hi) = wilson_interval(1.0, 20, 1.96);
        assert!((lo - 20.0 / (20.0 + 1.96 * 1.96)).abs() < 1e-12 && hi == 1.0);
        // It narrows as n grows and always holds p.
        for &p in &[0.0, 0.1, 0.5, 0.93, 1.0] {
            let (a, b) = wilson_interval(p, 20, 1.96);
            let (c, d) = wilson_interval(p, 2000, 1.96);
            assert!(a <= p && p <= b && c <= p && p <= d);
            assert!(d - c < b - a);
        }
    }
}
