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
use serde_json::json;
use tasks::fling_garment::FlingGarment;
use tasks::{Controller, Episode, Setting, Still, eval_seed};

/// The controllers a threshold is calibrated on.
pub const CONTROLLERS: [&str; 2] = ["still", "expert"];

/// One controller's coverage over episodes `0 … n − 1` of a base seed.
#[derive(Debug, Clone, PartialEq)]
pub struct CoverageRuns {
    pub controller: &'static str,
    /// Per episode: coverage at reset, after the last step, and the most over the
    /// episode (reset included).
    pub reset: Vec<f64>,
    pub last: Vec<f64>,
    pub best: Vec<f64>,
}

/// `controller` (one of [`CONTROLLERS`]) on `episodes` T episodes of base seed `seed`.
pub fn coverage_runs(controller: &'static str, episodes: usize, seed: u64) -> CoverageRuns {
    use rayon::prelude::*;
    let runs: Vec<(f64, f64, f64)> = (0..episodes)
        .into_par_iter()
        .map(|i| {
            let mut driver: Box<dyn Controller> = match controller {
                "still" => Box::new(Still::default()),
                "expert" => scripted_demos::experts::expert_for(tasks::fling_garment::NAME.parse().expect("a task")),
                other => unreachable!("{other} is not one of {CONTROLLERS:?}"),
            };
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

    pub fn to_json(&self, present: f64) -> serde_json::Value {
        let q = |v: &[f64], q: f64| quantile(v.iter().copied(), q);
        json!({
            "controller": self.controller,
            "episodes": self.best.len(),
            "reset_median": q(&self.reset, 0.5),
            "last_median": q(&self.last, 0.5),
            "best_p05": q(&self.best, 0.05),
            "best_p10": q(&self.best, 0.1),
            "best_median": q(&self.best, 0.5),
            "best_p95": q(&self.best, 0.95),
            "best_max": q(&self.best, 1.0),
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

    fn runs(controller: &'static str, best: &[f64]) -> CoverageRuns {
        CoverageRuns { controller, reset: best.to_vec(), last: best.to_vec(), best: best.to_vec() }
    }

    /// The threshold passes the share of the expert's episodes it was read at, and is
    /// refused when `still` would pass it.
    #[test]
    fn the_threshold_passes_the_expert_and_fails_still() {
        let expert = runs("expert", &(0..20).map(|i| 0.705 + 0.01 * i as f64).collect::<Vec<_>>());
        let t = threshold(&expert, &runs("still", &[0.4, 0.5, 0.65]), 0.9).expect("separates");
        assert_eq!(t, 0.71);
        assert_eq!(expert.pass_rate(t), 0.95);
        assert_eq!(threshold(&expert, &runs("still", &[0.4, 0.72]), 0.9), None);
    }
}
