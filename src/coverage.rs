//! `bench calibrate --task fling_garment`: the fling's coverage threshold, set from
//! the expert and `still` alone, never from a method's results.
//!
//! Each controller runs T episodes to the task's step limit, past any success, and
//! records the shirt's normalised coverage at reset, at the end and at its best. An
//! episode succeeds where its best (reset included) reaches the threshold (a run that
//! meets a simulator failure stops there, keeping its best so far), so a
//! threshold separates the two when the expert's best reaches it in nearly every
//! episode and `still`'s in none.

use crate::calibrate::quantile;
use crate::cell::Scripted;
use serde_json::json;
use tasks::fling_garment::FlingGarment;
use tasks::{Episode, Setting, eval_seed};

/// The controllers a threshold is calibrated on.
pub const CONTROLLERS: [Scripted; 2] = [Scripted::Still, Scripted::Expert];

/// One controller's coverage over episodes `0 … n − 1` of a base seed.
#[derive(Debug, Clone, PartialEq)]
pub struct CoverageRuns {
    pub controller: Scripted,
    /// Per episode: coverage at reset, after the last step, and the most over the
    /// episode (reset included).
    pub reset: Vec<f64>,
    pub last: Vec<f64>,
    pub best: Vec<f64>,
}

/// `controller` on `episodes` T episodes of base seed `seed`.
pub fn coverage_runs(controller: Scripted, episodes: usize, seed: u64) -> CoverageRuns {
    use rayon::prelude::*;
    let task = tasks::fling_garment::NAME.parse().expect("a task");
    let runs: Vec<(f64, f64, f64)> = (0..episodes)
        .into_par_iter()
        .map(|i| {
            let mut driver = controller.controller(task);
            let mut ep = Episode::new(Box::new(FlingGarment::new()), Setting::T, eval_seed(seed, i));
            let coverage = |ep: &Episode| ep.task.as_any().downcast_ref::<FlingGarment>().expect("a fling").coverage();
            let reset = coverage(&ep);
            let mut best = reset;
            // The task's own steps, not the episode's, which would stop at a success.
            for _ in 0..ep.step_limit() {
                let commands = driver.act(&ep, None);
                if ep.task.step(&commands).is_err() {
                    break;
                }
                best = best.max(coverage(&ep));
            }
            (reset, coverage(&ep), best)
        })
        .collect();
    CoverageRuns {
        controller,
        reset: runs.iter().map(|r| r.0).collect(),
        last: runs.iter().map(|r| r.1).collect(),
        best: runs.iter().map(|r| r.2).collect(),
    }
}

/// What `bench calibrate --task fling_garment` prints of one controller's runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Summary {
    pub reset_median: f64,
    pub last_median: f64,
    /// The best coverages' 5th, 10th, 50th and 95th percentiles and their maximum.
    pub best: [f64; 5],
}

impl Summary {
    pub const BEST_QUANTILES: [f64; 5] = [0.05, 0.1, 0.5, 0.95, 1.0];
}

impl CoverageRuns {
    /// The share of episodes whose best coverage reaches `threshold`: the success
    /// rate the threshold gives.
    pub fn pass_rate(&self, threshold: f64) -> f64 {
        self.best.iter().filter(|&&b| b >= threshold).count() as f64 / self.best.len() as f64
    }

    /// The `q`-quantile of the best coverages.
    pub fn best_quantile(&self, q: f64) -> f64 {
        quantile(self.best.iter().copied(), q)
    }

    pub fn summary(&self) -> Summary {
        Summary {
            reset_median: quantile(self.reset.iter().copied(), 0.5),
            last_median: quantile(self.last.iter().copied(), 0.5),
            best: Summary::BEST_QUANTILES.map(|q| self.best_quantile(q)),
        }
    }

    pub fn to_json(&self, present: f64) -> serde_json::Value {
        let s = self.summary();
        json!({
            "controller": self.controller.as_str(),
            "episodes": self.best.len(),
            "reset_median": s.reset_median,
            "last_median": s.last_median,
            "best_p05": s.best[0],
            "best_p10": s.best[1],
            "best_median": s.best[2],
            "best_p95": s.best[3],
            "best_max": s.best[4],
            "pass_present": self.pass_rate(present),
        })
    }
}

/// The threshold read off `expert`: its best coverage's `(1 − share)`-quantile,
/// rounded down to 0.01, so that `share` of its episodes pass; `None` where `still`
/// reaches it in any episode (no threshold separates them).
pub fn threshold(expert: &CoverageRuns, still: &CoverageRuns, share: f64) -> Option<f64> {
    let t = (100.0 * expert.best_quantile(1.0 - share) + 1e-9).floor() / 100.0;
    (still.pass_rate(t) == 0.0).then_some(t)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn runs(controller: Scripted, best: &[f64]) -> CoverageRuns {
        CoverageRuns { controller, reset: best.to_vec(), last: best.to_vec(), best: best.to_vec() }
    }

    /// The threshold passes the share of the expert's episodes it was read at, and is
    /// refused when `still` would pass it.
    #[test]
    fn the_threshold_passes_the_expert_and_fails_still() {
        let expert = runs(Scripted::Expert, &(0..20).map(|i| 0.705 + 0.01 * i as f64).collect::<Vec<_>>());
        let t = threshold(&expert, &runs(Scripted::Still, &[0.4, 0.5, 0.65]), 0.9).expect("separates");
        assert_eq!(t, 0.71);
        assert_eq!(expert.pass_rate(t), 0.95);
        assert_eq!(threshold(&expert, &runs(Scripted::Still, &[0.4, 0.72]), 0.9), None);
    }
}
