//! `bench eval`: rows of (task, method, setting) over seeded episodes, for the
//! controllers that need no training — the scripted expert (the tables' upper
//! bound) and `still` (holds its pose; the lower bound) — and for trained
//! policies. Every row carries the geodesic distance of each rollout to the
//! expert's trajectory from the same initial state.

use crate::cell::{Cell, Driver, Scripted};
use crate::rollouts::policy_rollouts;
use policy::config::Method;
use policy::policy::Policy;
use rayon::prelude::*;
use results::cell::RolloutRecord;
use serde_json::json;
use sim::se3::{Pose, trajectory_distance};
use tasks::{Episode, Outcome, Rollout, Setting, TaskName, eval_seed, rollout};

/// One (task, method, setting) row.
#[derive(Debug, Clone)]
pub struct EvalRow {
    pub task: TaskName,
    pub method: Driver,
    pub setting: Setting,
    /// Base seed of the evaluation episodes.
    pub seed: u64,
    pub rollouts: Vec<Rollout>,
    /// Per rollout: the geodesic distance to the expert's trajectory (`None` where one is empty).
    pub geodesic: Vec<Option<f64>>,
    /// For trained policies: the cell's demos and training seed.
    pub trained: Option<(usize, u64)>,
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    s / n as f64
}

impl EvalRow {
    pub fn success_rate(&self) -> f64 {
        mean(self.rollouts.iter().map(|r| if r.outcome == Outcome::Success { 1.0 } else { 0.0 }))
    }

    pub fn progress_mean(&self) -> f64 {
        mean(self.rollouts.iter().map(|r| r.progress))
    }

    pub fn geodesic_mean(&self) -> f64 {
        mean(self.geodesic.iter().flatten().copied())
    }

    pub fn sim_failures(&self) -> Vec<(usize, String)> {
        self.rollouts
            .iter()
            .enumerate()
            .filter_map(|(i, r)| match &r.outcome {
                Outcome::SimFailure(f) => Some((i, f.to_string())),
                _ => None,
            })
            .collect()
    }

    /// Per rollout that had any: its index and how many grips slipped in it.
    pub fn slips(&self) -> Vec<(usize, usize)> {
        self.rollouts.iter().enumerate().filter(|(_, r)| !r.slips.is_empty()).map(|(i, r)| (i, r.slips.len())).collect()
    }

    /// Of the rollouts, how many reached their laid-out start open
    /// ([`Rollout::reached_start`]), and how many of those succeeded: NPO's
    /// transit and, given it, the task.
    pub fn reached_start(&self) -> (usize, usize) {
        let reached = self.rollouts.iter().filter(|r| r.reached_start.is_some());
        let n = reached.clone().count();
        (n, reached.filter(|r| r.outcome == Outcome::Success).count())
    }

    /// The row's summary, as `bench eval --json` prints it.
    pub fn to_json(&self) -> serde_json::Value {
        let mut v = json!({
            "task": self.task.as_str(),
            "method": self.method.as_str(),
            "setting": self.setting.as_str(),
            "episodes": self.rollouts.len(),
            "seed": self.seed,
            "success_rate": self.success_rate(),
            "progress_mean": self.progress_mean(),
            "geodesic_mean": self.geodesic_mean(),
            "steps_mean": mean(self.rollouts.iter().map(|r| r.steps as f64)),
            "sim_failures": self.sim_failures().iter().map(|(i, e)| json!({"episode": i, "error": e})).collect::<Vec<_>>(),
            "slips": self.slips().iter().map(|(i, n)| json!({"episode": i, "slips": n})).collect::<Vec<_>>(),
            "degenerate_rotations": self.rollouts.iter().map(|r| r.degenerate_rotations).sum::<usize>(),
            "reached_start": self.reached_start().0,
            "success_given_reached_start": self.reached_start().1,
        });
        if let Some((demos, train_seed)) = self.trained {
            v["demos"] = demos.into();
            v["train_seed"] = train_seed.into();
        }
        v
    }

    /// Every rollout's seed, outcome, progress and geodesic distance, as cell files hold them.
    pub fn records(&self) -> Vec<RolloutRecord> {
        self.rollouts
            .iter()
            .zip(&self.geodesic)
            .enumerate()
            .map(|(i, (r, g))| RolloutRecord {
                episode_seed: eval_seed(self.seed, i),
                success: r.outcome == Outcome::Success,
                outcome: match &r.outcome {
                    Outcome::Success => "success".to_owned(),
                    Outcome::Timeout => "timeout".to_owned(),
                    Outcome::Fell(body) => format!("fell: '{body}' fell off the work surface"),
                    Outcome::SimFailure(f) => format!("{}: {f}", results::cell::SIM_FAILURE),
                },
                steps: r.steps,
                progress: r.progress,
                geodesic: *g,
                slips: r.slips.len(),
                degenerate_rotations: r.degenerate_rotations,
            })
            .collect()
    }
}

/// The expert's trajectory of each evaluation episode (no observations needed).
pub fn expert_trajectories(task: TaskName, setting: Setting, seeds: &[u64]) -> Vec<Vec<Vec<Pose>>> {
    seeds
        .par_iter()
        .map(|&s| {
            let mut ep = Episode::new(task.make(), setting, s);
            rollout(&mut ep, &mut *scripted_demos::expert_for(task), false, |_, _, _| {}).ee_trajectory
        })
        .collect()
}

/// The row of `rollouts` (episode `i` seeded `eval_seed(seed, i)`), with each one's
/// distance to `reference`, the expert's trajectory of the same episode.
fn row(
    task: TaskName,
    method: Driver,
    setting: Setting,
    seed: u64,
    rollouts: Vec<Rollout>,
    reference: &[Vec<Vec<Pose>>],
) -> EvalRow {
    let geodesic = rollouts.iter().zip(reference).map(|(r, e)| trajectory_distance(&r.ee_trajectory, e)).collect();
    EvalRow { task, method, setting, seed, rollouts, geodesic, trained: None }
}

/// The seeds of evaluation episodes 0 … episodes − 1 of a cell seeded `seed`.
pub fn episode_seeds(seed: u64, episodes: usize) -> Vec<u64> {
    (0..episodes).map(|i| eval_seed(seed, i)).collect()
}

/// Runs `episodes` rollouts of `scripted` on `task` in `setting`, episodes in
/// parallel; each is seeded on its own, so the result does not depend on threads.
pub fn evaluate(task: TaskName, scripted: Scripted, setting: Setting, episodes: usize, seed: u64) -> EvalRow {
    let rollouts: Vec<Rollout> = (0..episodes)
        .into_par_iter()
        .map(|i| {
            let mut ep = Episode::new(task.make(), setting, eval_seed(seed, i));
            rollout(&mut ep, &mut *scripted.controller(task), false, |_, _, _| {})
        })
        .collect();
    // The expert is deterministic given the seed: its own rollouts are the reference.
    let reference = match scripted {
        Scripted::Expert => rollouts.iter().map(|r| r.ee_trajectory.clone()).collect(),
        Scripted::Still => expert_trajectories(task, setting, &episode_seeds(seed, episodes)),
    };
    row(task, Driver::Scripted(scripted), setting, seed, rollouts, &reference)
}

/// Runs `episodes` rollouts of a trained policy of `cell` in `setting`, batched;
/// the episode seeds derive from the cell's seed (disjoint from every demo seed).
pub fn evaluate_policy(policy: &mut dyn Policy, cell: &Cell<Method>, setting: Setting, episodes: usize) -> EvalRow {
    let seeds = episode_seeds(cell.seed, episodes);
    let rollouts = policy_rollouts(policy, cell.task, setting, &seeds);
    let reference = expert_trajectories(cell.task, setting, &seeds);
    let mut r = row(cell.task, Driver::Trained(cell.driver), setting, cell.seed, rollouts, &reference);
    r.trained = Some((cell.demos, cell.seed));
    r
}
