//! `bench calibrate --task fling_garment|fold_garment`: a garment's success threshold
//! (the fling's normalised coverage, the fold's silhouette IoU), set from the expert
//! and `still` alone, never from a method's results; and, for the fold, what the
//! expert still folds when its grasp and drop points lie off by errors of known
//! length (`scripted_demos::experts::fold_expert_with_place_error`): the precision
//! the task asks of a policy.
//!
//! Each controller runs T episodes to the task's step limit, past any success, and
//! records the metric at reset, at the end and at its best. An episode succeeds
//! where its best (reset included) reaches the threshold (a run that meets a
//! simulator failure stops there, keeping its best so far), so a threshold
//! separates the two when the expert's best reaches it in nearly every episode and
//! `still`'s in none.

use crate::cell::Scripted;
use crate::diagnostics::calligraphy_criterion::quantile;
use crate::diagnostics::fling_grips::GripLog;
use crate::diagnostics::fold_placement::GraspLog;
use crate::rollouts::EpisodeLog;
use serde_json::json;
use tasks::fling_garment::FlingGarment;
use tasks::fold_garment::FoldGarment;
use tasks::{Controller, Episode, Setting, Task, TaskName, eval_seed};

/// The garment metric a task's threshold bounds, read off its state; `None` for a
/// task that is not a garment.
pub fn metric(task: TaskName) -> Option<fn(&dyn Task) -> f64> {
    fn coverage(t: &dyn Task) -> f64 {
        t.as_any().downcast_ref::<FlingGarment>().expect("a fling episode").coverage()
    }
    fn iou(t: &dyn Task) -> f64 {
        t.as_any().downcast_ref::<FoldGarment>().expect("a fold episode").iou()
    }
    match task.base() {
        tasks::fling_garment::NAME => Some(coverage),
        tasks::fold_garment::NAME => Some(iou),
        _ => None,
    }
}

/// Who runs the calibration's episodes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Runner {
    Scripted(Scripted),
    /// The fold's expert with every grasp and drop point this many metres off.
    PlaceError(f64),
}

impl Runner {
    pub fn label(self) -> String {
        match self {
            Runner::Scripted(s) => s.as_str().to_owned(),
            Runner::PlaceError(m) => format!("expert {:.0} mm off", 1e3 * m),
        }
    }

    fn controller(self, task: TaskName) -> Box<dyn Controller> {
        match self {
            Runner::Scripted(s) => s.controller(task),
            Runner::PlaceError(m) => scripted_demos::experts::fold_expert_with_place_error(m),
        }
    }
}

/// The controllers a threshold is calibrated on.
pub const CONTROLLERS: [Runner; 2] = [Runner::Scripted(Scripted::Still), Runner::Scripted(Scripted::Expert)];

/// One runner's metric over episodes `0 … n − 1` of a base seed.
#[derive(Debug, Clone, PartialEq)]
pub struct MetricRuns {
    pub runner: Runner,
    /// Per episode: the metric at reset, after the last step, and the most over the
    /// episode (reset included).
    pub reset: Vec<f64>,
    pub last: Vec<f64>,
    pub best: Vec<f64>,
    /// Per episode: grips that slipped.
    pub slips: Vec<usize>,
    /// Per episode on the fold, its grasps and drops (none on the fling).
    pub grasps: Vec<GraspLog>,
    /// Per episode on the fling, its grips (none on the fold).
    pub grips: Vec<GripLog>,
}

/// `runner` on `episodes` T episodes of garment `task` from base seed `seed`.
pub fn metric_runs(task: TaskName, runner: Runner, episodes: usize, seed: u64) -> MetricRuns {
    use rayon::prelude::*;
    let metric = metric(task).expect("a garment task");
    let fold = task.base() == tasks::fold_garment::NAME;
    let runs: Vec<(f64, f64, f64, usize, GraspLog, GripLog)> = (0..episodes)
        .into_par_iter()
        .map(|i| {
            let mut driver = runner.controller(task);
            let mut ep = Episode::new(task.make(), Setting::T, eval_seed(seed, i));
            let reset = metric(&*ep.task);
            let (mut best, mut log, mut grips) = (reset, GraspLog::default(), GripLog::default());
            let mut observe = |ep: &Episode| {
                if fold {
                    log.observe(ep);
                } else {
                    grips.observe(ep);
                }
            };
            // The task's own steps, not the episode's, which would stop at a success.
            for _ in 0..ep.step_limit() {
                observe(&ep);
                let commands = driver.act(&ep, None);
                if ep.task.step(&commands).is_err() {
                    break;
                }
                best = best.max(metric(&*ep.task));
            }
            observe(&ep);
            (reset, metric(&*ep.task), best, ep.world().slips.len(), log, grips)
        })
        .collect();
    let (reset, last, best, slips) = (
        runs.iter().map(|r| r.0).collect(),
        runs.iter().map(|r| r.1).collect(),
        runs.iter().map(|r| r.2).collect(),
        runs.iter().map(|r| r.3).collect(),
    );
    let (grasps, grips): (Vec<GraspLog>, Vec<GripLog>) = runs.into_iter().map(|r| (r.4, r.5)).unzip();
    MetricRuns {
        runner,
        reset,
        last,
        best,
        slips,
        grasps: if fold { grasps } else { Vec::new() },
        grips: if fold { Vec::new() } else { grips },
    }
}

/// What `bench calibrate` prints of one garment runner's runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Summary {
    pub reset_median: f64,
    pub last_median: f64,
    /// The best values' 5th, 10th, 50th and 95th percentiles and their maximum.
    pub best: [f64; 5],
}

impl Summary {
    pub const BEST_QUANTILES: [f64; 5] = [0.05, 0.1, 0.5, 0.95, 1.0];
}

impl MetricRuns {
    /// The share of episodes whose best reaches `threshold`: the success
    /// rate the threshold gives.
    pub fn pass_rate(&self, threshold: f64) -> f64 {
        self.best.iter().filter(|&&b| b >= threshold).count() as f64 / self.best.len() as f64
    }

    /// The `q`-quantile of the best values.
    pub fn best_quantile(&self, q: f64) -> f64 {
        quantile(self.best.iter().copied(), q)
    }

    /// The share of episodes in which a grip slipped.
    pub fn slipped(&self) -> f64 {
        self.slips.iter().filter(|&&n| n > 0).count() as f64 / self.slips.len() as f64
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
            "controller": self.runner.label(),
            "episodes": self.best.len(),
            "reset_median": s.reset_median,
            "last_median": s.last_median,
            "best_p05": s.best[0],
            "best_p10": s.best[1],
            "best_median": s.best[2],
            "best_p95": s.best[3],
            "best_max": s.best[4],
            "pass_present": self.pass_rate(present),
            "slipped": self.slipped(),
        })
    }
}

/// The threshold read off `expert`: its best value's `(1 − share)`-quantile,
/// rounded down to 0.01, so that `share` of its episodes pass; `None` where `still`
/// reaches it in any episode (no threshold separates them).
pub fn threshold(expert: &MetricRuns, still: &MetricRuns, share: f64) -> Option<f64> {
    let t = (100.0 * expert.best_quantile(1.0 - share) + 1e-9).floor() / 100.0;
    (still.pass_rate(t) == 0.0).then_some(t)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn runs(controller: Scripted, best: &[f64]) -> MetricRuns {
        let n = best.len();
        MetricRuns {
            runner: Runner::Scripted(controller),
            reset: best.to_vec(),
            last: best.to_vec(),
            best: best.to_vec(),
            slips: vec![0; n],
            grasps: Vec::new(),
            grips: Vec::new(),
        }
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
