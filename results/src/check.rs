//! The CI regression check, three gates per baseline table cell, each with a
//! sampling tolerance at the measured rollout count:
//! - success below the Wilson floor of the baseline's rate;
//! - geodesic distance above the baseline's by more than z standard errors;
//! - for a method that is equivariant under NP's motion, NP success below the
//!   Wilson floor of this run's T rate less the baseline's T − NP gap: the gap grew.

use crate::stats::wilson_interval;
use crate::summary::SummaryRow;

/// The default width of the tolerance: a two-sided 95% Wilson interval.
pub const DEFAULT_Z: f64 = 1.96;

/// Slack on the geodesic bound (rad and m), so that a cell whose rollouts all lie at
/// one distance (the expert's, 0 up to rounding) is not flagged for rounding.
pub const GEODESIC_SLACK: f64 = 1e-6;

/// Which gate a cell failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Gate {
    Success,
    Geodesic,
    /// NP against the same run's T less the baseline's gap, for an equivariant method.
    Gap,
}

/// A table cell that crossed a gate's bound.
#[derive(Debug, Clone, PartialEq)]
pub struct Regression {
    pub label: String,
    pub gate: Gate,
    /// What it is measured against: the baseline's success (%) or geodesic
    /// distance, or (`Gap`) the NP rate expected from this run's T rate and the
    /// baseline's gap (%).
    pub reference: f64,
    pub measured: f64,
    /// The bound it crossed: the lowest success (%) or the highest distance still
    /// within the tolerance.
    pub bound: f64,
    pub rollouts: usize,
}

impl Regression {
    /// One line for `bench check`.
    pub fn describe(&self, z: f64) -> String {
        let (label, m, b, r, n) = (&self.label, self.measured, self.bound, self.reference, self.rollouts);
        match self.gate {
            Gate::Success => {
                format!("{label}: {m:.1}% < {b:.1}% (baseline {r:.1}%, tolerance at {n} rollouts, z = {z})")
            }
            Gate::Geodesic => format!(
                "{label}: geodesic distance {m:.4} > {b:.4} (baseline {r:.4}, tolerance at {n} rollouts, z = {z})"
            ),
            Gate::Gap => format!(
                "{label}: NP {m:.1}% < {b:.1}%, the floor of {r:.1}% (this run's T less the baseline's T − NP \
                 gap: an equivariant method's NP follows its T; tolerance at {n} rollouts, z = {z})"
            ),
        }
    }
}

#[derive(Debug, Default)]
pub struct CheckReport {
    pub regressions: Vec<Regression>,
    /// Baseline cells that the results do not hold (a cell that did not run fails too).
    pub missing: Vec<String>,
    /// Baseline cells within every tolerance.
    pub passed: usize,
}

impl CheckReport {
    pub fn ok(&self) -> bool {
        self.regressions.is_empty() && self.missing.is_empty()
    }
}

fn find<'a>(rows: &'a [SummaryRow], task: &str, method: &str, setting: &str, demos: usize) -> Option<&'a SummaryRow> {
    rows.iter().find(|m| m.task == task && m.method == method && m.setting == setting && m.demos == demos)
}

/// Checks every baseline cell against the measured one.
///
/// Success regresses below the lower end of the Wilson interval (at `z`) of the
/// baseline's rate over the measured rollout count, i.e. below what the baseline
/// policy itself would plausibly score at that count: at 20 rollouts a baseline of
/// 100% tolerates 17 successes and flags 16, one of 80% tolerates 12 and flags 11.
///
/// The geodesic distance regresses above the baseline's mean plus `z` times its
/// rollouts' spread over √n (the mean's standard error at the measured count n),
/// plus [`GEODESIC_SLACK`].
///
/// An NP cell of a method for which `equivariant` holds also regresses when its
/// success falls below the Wilson floor of this run's T rate less the baseline's
/// T − NP gap. Such a policy acts alike under NP's motion of the whole cell, but its
/// observations are not exactly moved with it (the cameras stay in the world), so
/// the baseline's gap is allowed and only its growth flags (a broken frame or
/// canonicalisation: NP that no longer follows T). NPO cells meet the first two gates
/// only: no method is equivariant to NPO's motion (the arms stay in the world).
/// Improvements never fail.
pub fn check(
    baseline: &[SummaryRow],
    measured: &[SummaryRow],
    z: f64,
    equivariant: &dyn Fn(&str) -> bool,
) -> CheckReport {
    let mut report = CheckReport::default();
    for b in baseline {
        let Some(m) = find(measured, &b.task, &b.method, &b.setting, b.demos) else {
            report.missing.push(b.label());
            continue;
        };
        let n = m.total_rollouts();
        let mut found = Vec::new();
        let (lower, _) = wilson_interval(b.success_mean / 100.0, n, z);
        // A hair of slack so that a measurement equal to the floor passes despite rounding.
        if m.success_mean / 100.0 < lower - 1e-9 {
            found.push((Gate::Success, b.success_mean, m.success_mean, 100.0 * lower));
        }
        let ceiling = b.geodesic_mean + z * b.geodesic_rollout_std / (n as f64).sqrt() + GEODESIC_SLACK;
        if m.geodesic_mean > ceiling {
            found.push((Gate::Geodesic, b.geodesic_mean, m.geodesic_mean, ceiling));
        }
        if b.setting == "NP"
            && equivariant(&b.method)
            && let Some(t) = find(measured, &b.task, &b.method, "T", b.demos)
            && let Some(t_base) = find(baseline, &b.task, &b.method, "T", b.demos)
        {
            let expected = (t.success_mean - (t_base.success_mean - b.success_mean)).clamp(0.0, 100.0);
            let (lower, _) = wilson_interval(expected / 100.0, n, z);
            if m.success_mean / 100.0 < lower - 1e-9 {
                found.push((Gate::Gap, expected, m.success_mean, 100.0 * lower));
            }
        }
        if found.is_empty() {
            report.passed += 1;
        }
        report.regressions.extend(found.into_iter().map(|(gate, reference, measured, bound)| Regression {
            label: b.label(),
            gate,
            reference,
            measured,
            bound,
            rollouts: n,
        }));
    }
    report
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(method: &str, setting: &str, success: f64, geodesic: f64, rollouts: usize) -> SummaryRow {
        SummaryRow {
            task: "open_door".into(),
            method: method.into(),
            setting: setting.into(),
            demos: 25,
            success_mean: success,
            success_std: 0.0,
            geodesic_mean: geodesic,
            geodesic_std: 0.0,
            geodesic_rollout_std: 0.2,
            seeds: 1,
            rollouts,
            sim_failures: 0,
        }
    }

    fn success(method: &str, success: f64, rollouts: usize) -> SummaryRow {
        row(method, "T", success, 0.1, rollouts)
    }

    const NONE: &dyn Fn(&str) -> bool = &|_| false;

    #[test]
    fn the_baseline_passes_itself_and_a_collapse_fails_by_name() {
        let base = vec![success("dp3", 80.0, 20), success("expert", 100.0, 20)];
        let same = check(&base, &base, DEFAULT_Z, NONE);
        assert!(same.ok() && same.passed == 2);
        let broken = check(&base, &[success("dp3", 0.0, 20), success("expert", 100.0, 20)], DEFAULT_Z, NONE);
        assert!(!broken.ok());
        assert_eq!(broken.regressions.len(), 1);
        assert_eq!(
            (broken.regressions[0].label.as_str(), broken.regressions[0].gate),
            ("open_door dp3 T n25", Gate::Success)
        );
        assert!((broken.regressions[0].bound - 58.40).abs() < 0.01);
    }

    #[test]
    fn the_tolerance_is_the_wilson_floor_at_the_measured_count() {
        let base = [success("expert", 100.0, 20), success("dp3", 80.0, 20)];
        let ok = |b: &[SummaryRow], m: SummaryRow| check(b, &[m], DEFAULT_Z, NONE).ok();
        // 100% at 20 rollouts: floor 20/(20 + 1.96²) = 83.9%.
        assert!(ok(&base[..1], success("expert", 85.0, 20)));
        assert!(!ok(&base[..1], success("expert", 80.0, 20)));
        // 80% at 20: floor 58.4%.
        assert!(ok(&base[1..], success("dp3", 60.0, 20)));
        assert!(!ok(&base[1..], success("dp3", 55.0, 20)));
        // More rollouts, a tighter floor: 60% passes at 20 rollouts and fails at 200.
        assert!(!ok(&base[1..], success("dp3", 60.0, 200)));
        // Improvements never fail.
        assert!(ok(&base[1..], success("dp3", 100.0, 200)));
    }

    #[test]
    fn the_geodesic_distance_may_rise_by_z_standard_errors() {
        let base = [row("dp3", "T", 50.0, 0.10, 20)];
        // Spread 0.2 over √20 rollouts: a standard error of 0.0447, a ceiling of 0.1877.
        let at = |g: f64, n: usize| check(&base, &[row("dp3", "T", 50.0, g, n)], DEFAULT_Z, NONE);
        assert!(at(0.18, 20).ok());
        let r = at(0.19, 20);
        assert_eq!(r.regressions.len(), 1);
        assert_eq!(r.regressions[0].gate, Gate::Geodesic);
        assert!((r.regressions[0].bound - (0.10 + 1.96 * 0.2 / 20f64.sqrt() + GEODESIC_SLACK)).abs() < 1e-12);
        assert!(r.regressions[0].describe(1.96).contains("geodesic distance 0.1900 > 0.1877 (baseline 0.1000"));
        // More rollouts, a tighter ceiling; a lower distance never fails.
        assert!(!at(0.18, 200).ok());
        assert!(at(0.0, 20).ok());
        // A baseline with no spread (the expert's 0) tolerates rounding only.
        let mut expert = row("expert", "T", 100.0, 0.0, 20);
        expert.geodesic_rollout_std = 0.0;
        let with = |g: f64| {
            let mut m = expert.clone();
            m.geodesic_mean = g;
            check(std::slice::from_ref(&expert), &[m], DEFAULT_Z, NONE).ok()
        };
        assert!(with(1e-12) && !with(1e-3));
    }

    #[test]
    fn an_equivariant_methods_np_must_follow_its_t() {
        // The baseline: 40% T, 30% NP (a gap of 10 points). This run: T rose to 80%,
        // NP stayed at 30%: both pass their own gates, but NP should be near 70%.
        let base = [row("dp3_canon", "T", 40.0, 0.1, 20), row("dp3_canon", "NP", 30.0, 0.1, 20)];
        let run = [row("dp3_canon", "T", 80.0, 0.1, 20), row("dp3_canon", "NP", 30.0, 0.1, 20)];
        let equivariant: &dyn Fn(&str) -> bool = &|m| m == "dp3_canon";
        let r = check(&base, &run, DEFAULT_Z, equivariant);
        assert_eq!(r.regressions.len(), 1);
        let gap = &r.regressions[0];
        assert_eq!(
            (gap.label.as_str(), gap.gate, gap.reference, gap.measured),
            ("open_door dp3_canon NP n25", Gate::Gap, 70.0, 30.0)
        );
        // The Wilson floor of 70% at 20 rollouts.
        assert!((gap.bound - 100.0 * wilson_interval(0.7, 20, DEFAULT_Z).0).abs() < 1e-9);
        assert!(gap.describe(1.96).contains("NP 30.0% < 48.1%, the floor of 70.0%"), "{}", gap.describe(1.96));
        // Not for a method not named equivariant; and the baseline's own gap passes.
        assert!(check(&base, &run, DEFAULT_Z, NONE).ok());
        assert!(check(&base, &base, DEFAULT_Z, equivariant).ok());
        // NP that followed T within the tolerance passes.
        let followed = [run[0].clone(), row("dp3_canon", "NP", 55.0, 0.1, 20)];
        assert!(check(&base, &followed, DEFAULT_Z, equivariant).ok());
    }

    #[test]
    fn npo_cells_meet_the_success_and_distance_gates_and_not_the_gap() {
        let equivariant: &dyn Fn(&str) -> bool = &|m| m == "dp3_canon";
        let base = [row("dp3_canon", "T", 80.0, 0.1, 20), row("dp3_canon", "NPO", 60.0, 0.2, 20)];
        // T held, NPO far below T: no gap gate for NPO, and 60% → 55% is within its own floor.
        assert!(check(&base, &[base[0].clone(), row("dp3_canon", "NPO", 55.0, 0.2, 20)], DEFAULT_Z, equivariant).ok());
        let fell = [base[0].clone(), row("dp3_canon", "NPO", 20.0, 0.9, 20)];
        let gates: Vec<Gate> = check(&base, &fell, DEFAULT_Z, equivariant).regressions.iter().map(|r| r.gate).collect();
        assert_eq!(gates, [Gate::Success, Gate::Geodesic]);
    }

    #[test]
    fn a_cell_that_did_not_run_fails() {
        let r = check(&[success("dp3", 50.0, 20)], &[], DEFAULT_Z, NONE);
        assert_eq!(r.missing, vec!["open_door dp3 T n25".to_string()]);
        assert!(!r.ok());
    }
}
