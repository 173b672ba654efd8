//! The CI regression check: each baseline table cell's success rate against the
//! measured one, with a binomial tolerance at the measured rollout count.

use crate::stats::wilson_interval;
use crate::summary::SummaryRow;

/// The default width of the tolerance: a two-sided 95% Wilson interval.
pub const DEFAULT_Z: f64 = 1.96;

/// A table cell that fell below its baseline by more than the tolerance.
#[derive(Debug, Clone, PartialEq)]
pub struct Regression {
    pub label: String,
    /// Percent.
    pub baseline: f64,
    pub measured: f64,
    /// The lowest success (percent) still within the tolerance.
    pub floor: f64,
    pub rollouts: usize,
}

#[derive(Debug, Default)]
pub struct CheckReport {
    pub regressions: Vec<Regression>,
    /// Baseline cells that the results do not hold (a cell that did not run fails too).
    pub missing: Vec<String>,
    /// Baseline cells within tolerance.
    pub passed: usize,
}

impl CheckReport {
    pub fn ok(&self) -> bool {
        self.regressions.is_empty() && self.missing.is_empty()
    }
}

/// A measured cell regresses when its success rate is below the lower end of the
/// Wilson interval (at `z`) of the baseline's rate over the measured rollout count,
/// i.e. below what the baseline policy itself would plausibly score at that count:
/// at 20 rollouts a baseline of 100% tolerates 17 successes and flags 16, one of 80%
/// tolerates 12 and flags 11. Higher success never fails.
pub fn check(baseline: &[SummaryRow], measured: &[SummaryRow], z: f64) -> CheckReport {
    let mut report = CheckReport::default();
    for b in baseline {
        let found = measured
            .iter()
            .find(|m| m.task == b.task && m.method == b.method && m.setting == b.setting && m.demos == b.demos);
        let Some(m) = found else {
            report.missing.push(b.label());
            continue;
        };
        let (lower, _) = wilson_interval(b.success_mean / 100.0, m.total_rollouts(), z);
        // A hair of slack so that a measurement equal to the floor passes despite rounding.
        if m.success_mean / 100.0 < lower - 1e-9 {
            report.regressions.push(Regression {
                label: b.label(),
                baseline: b.success_mean,
                measured: m.success_mean,
                floor: 100.0 * lower,
                rollouts: m.total_rollouts(),
            });
        } else {
            report.passed += 1;
        }
    }
    report
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(method: &str, success: f64, rollouts: usize) -> SummaryRow {
        SummaryRow {
            task: "open_door".into(),
            method: method.into(),
            setting: "T".into(),
            demos: 25,
            success_mean: success,
            success_std: 0.0,
            geodesic_mean: 0.1,
            geodesic_std: 0.0,
            seeds: 1,
            rollouts,
            sim_failures: 0,
        }
    }

    #[test]
    fn the_baseline_passes_itself_and_a_collapse_fails_by_name() {
        let base = vec![row("dp3", 80.0, 20), row("expert", 100.0, 20)];
        let same = check(&base, &base, DEFAULT_Z);
        assert!(same.ok() && same.passed == 2);
        let broken = check(&base, &[row("dp3", 0.0, 20), row("expert", 100.0, 20)], DEFAULT_Z);
        assert!(!broken.ok());
        assert_eq!(broken.regressions.len(), 1);
        assert_eq!(broken.regressions[0].label, "open_door dp3 T n25");
        assert!((broken.regressions[0].floor - 58.40).abs() < 0.01);
    }

    #[test]
    fn the_tolerance_is_the_wilson_floor_at_the_measured_count() {
        let base = vec![row("expert", 100.0, 20), row("dp3", 80.0, 20)];
        // 100% at 20 rollouts: floor 20/(20 + 1.96²) = 83.9%.
        assert!(check(&base[..1], &[row("expert", 85.0, 20)], DEFAULT_Z).ok());
        assert!(!check(&base[..1], &[row("expert", 80.0, 20)], DEFAULT_Z).ok());
        // 80% at 20: floor 58.4%.
        assert!(check(&base[1..], &[row("dp3", 60.0, 20)], DEFAULT_Z).ok());
        assert!(!check(&base[1..], &[row("dp3", 55.0, 20)], DEFAULT_Z).ok());
        // More rollouts, a tighter floor: 60% passes at 20 rollouts and fails at 200.
        assert!(!check(&base[1..], &[row("dp3", 60.0, 200)], DEFAULT_Z).ok());
        // Improvements never fail.
        assert!(check(&base[1..], &[row("dp3", 100.0, 200)], DEFAULT_Z).ok());
    }

    #[test]
    fn a_cell_that_did_not_run_fails() {
        let r = check(&[row("dp3", 50.0, 20)], &[], DEFAULT_Z);
        assert_eq!(r.missing, vec!["open_door dp3 T n25".to_string()]);
        assert!(!r.ok());
    }
}
