//! The statistics the tables, the claims and the regression check use.

/// Arithmetic mean; NaN for an empty slice.
pub fn mean(v: &[f64]) -> f64 {
    if v.is_empty() { f64::NAN } else { v.iter().sum::<f64>() / v.len() as f64 }
}

/// The middle value (the mean of the two middle ones for an even count); NaN for an
/// empty slice.
pub fn median(v: &[f64]) -> f64 {
    let mut sorted = v.to_vec();
    sorted.sort_by(f64::total_cmp);
    match sorted.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => sorted[n / 2],
        n => 0.5 * (sorted[n / 2 - 1] + sorted[n / 2]),
    }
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

/// SplitMix64: a small, fixed generator, so that a bootstrap prints the same interval
/// on every machine (the report's test compares its text).
struct SplitMix64(u64);

impl SplitMix64 {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in 0..n (n ≥ 1; the modulo bias is below 2⁻⁵⁰ at these sizes).
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

/// Values per seed: `[seed][episode]` (success as 100 or 0, or a distance).
pub type Seeds = [Vec<f64>];

/// A difference of means with its bootstrap interval.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Interval {
    /// The observed difference: mean of `a` minus mean of `b`, each the mean over its
    /// seeds of the seed's mean over its episodes (the tables' figure).
    pub estimate: f64,
    pub lo: f64,
    pub hi: f64,
}

/// The mean over seeds of each seed's episode mean.
fn seed_mean(seeds: &Seeds, pick: &[usize], draws: Option<&mut SplitMix64>) -> f64 {
    let mut total = 0.0;
    match draws {
        None => pick.iter().for_each(|&s| total += mean(&seeds[s])),
        Some(rng) => {
            for &s in pick {
                let v = &seeds[s];
                total += (0..v.len()).map(|_| v[rng.below(v.len())]).sum::<f64>() / v.len() as f64;
            }
        }
    }
    total / pick.len() as f64
}

/// The difference mean(a) − mean(b) and its central `level` interval (0.95: 95%) by a
/// two-stage bootstrap over seeds and episodes: each of `reps` draws resamples the seeds
/// with replacement, then each drawn seed's episodes with replacement, so that the
/// interval carries both the spread between training seeds and the finite episode count.
/// `paired`: `a` and `b` are two settings of the same seeds (one policy each), which
/// are drawn together; otherwise each side draws its own. Deterministic in `seed`.
pub fn bootstrap_difference(a: &Seeds, b: &Seeds, paired: bool, reps: usize, level: f64, seed: u64) -> Interval {
    assert!(!a.is_empty() && !b.is_empty() && a.iter().chain(b).all(|v| !v.is_empty()), "every seed needs an episode");
    assert!(!paired || a.len() == b.len(), "paired samples need the same seeds");
    let all = |n: usize| (0..n).collect::<Vec<_>>();
    let estimate = seed_mean(a, &all(a.len()), None) - seed_mean(b, &all(b.len()), None);
    let mut rng = SplitMix64(seed);
    let mut diffs: Vec<f64> = (0..reps)
        .map(|_| {
            let pa: Vec<usize> = (0..a.len()).map(|_| rng.below(a.len())).collect();
            let pb: Vec<usize> = if paired { pa.clone() } else { (0..b.len()).map(|_| rng.below(b.len())).collect() };
            seed_mean(a, &pa, Some(&mut rng)) - seed_mean(b, &pb, Some(&mut rng))
        })
        .collect();
    diffs.sort_by(f64::total_cmp);
    let at = |q: f64| diffs[((q * (reps - 1) as f64).round() as usize).min(reps - 1)];
    let tail = (1.0 - level) / 2.0;
    Interval { estimate, lo: at(tail), hi: at(1.0 - tail) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_median_is_the_middle_value_or_the_mean_of_the_middle_two() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[0.4, 0.1, 0.3, 0.2]), 0.25);
        assert!(median(&[]).is_nan());
    }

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

    #[test]
    fn bootstrap_intervals_hold_the_estimate_and_shrink_with_data() {
        let seeds = |rates: &[usize], n: usize| -> Vec<Vec<f64>> {
            rates.iter().map(|&k| (0..n).map(|i| if i < k { 100.0 } else { 0.0 }).collect()).collect()
        };
        // 80% against 50% over two seeds of 100 episodes: the difference is 30 points.
        let (a, b) = (seeds(&[80, 80], 100), seeds(&[50, 50], 100));
        let i = bootstrap_difference(&a, &b, false, 2000, 0.95, 7);
        assert!((i.estimate - 30.0).abs() < 1e-12);
        assert!(i.lo < 30.0 && 30.0 < i.hi && i.lo > 15.0 && i.hi < 45.0, "{i:?}");
        // The episode stage alone, seeds agreeing: close to the normal approximation's
        // half-width 1.96 √(.8·.2/200 + .5·.5/200) = 8.9 points.
        assert!(((i.hi - i.lo) / 2.0 - 8.9).abs() < 1.5, "{i:?}");
        // Seeds that disagree widen it; ten times the episodes narrow it.
        let split = bootstrap_difference(&seeds(&[100, 60], 100), &b, false, 2000, 0.95, 7);
        assert!(split.hi - split.lo > i.hi - i.lo, "{split:?} against {i:?}");
        let many = bootstrap_difference(&seeds(&[800, 800], 1000), &seeds(&[500, 500], 1000), false, 2000, 0.95, 7);
        assert!(many.hi - many.lo < (i.hi - i.lo) / 2.0, "{many:?}");
        // Deterministic in its seed, and equal samples give a difference of zero.
        assert_eq!(i, bootstrap_difference(&a, &b, false, 2000, 0.95, 7));
        let same = bootstrap_difference(&a, &a, true, 500, 0.95, 1);
        assert_eq!(same.estimate, 0.0);
        assert!(same.lo <= 0.0 && same.hi >= 0.0);
        // All-or-nothing samples: no spread at all.
        let fixed = bootstrap_difference(&seeds(&[100], 100), &seeds(&[0], 100), false, 200, 0.95, 3);
        assert_eq!((fixed.lo, fixed.estimate, fixed.hi), (100.0, 100.0, 100.0));
    }
}
