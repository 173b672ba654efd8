//! `bench eval` for the controllers that need no training: the scripted expert
//! (the tables' upper bound) and `still` (holds its pose; the lower bound).

use anyhow::{Result, bail};
use rayon::prelude::*;
use serde_json::json;
use tasks::{Controller, Episode, Outcome, Rollout, Setting, Still, eval_seed, make, rollout};

/// The methods `bench eval` runs without a checkpoint.
pub const METHODS: &[&str] = &["expert", "still"];

pub fn controller(method: &str, task: &str) -> Result<Box<dyn Controller>> {
    match method {
        "expert" => Ok(scripted_demos::expert_for(task)?),
        "still" => Ok(Box::new(Still::default())),
        other => bail!("unknown method '{other}' (known: {})", METHODS.join(", ")),
    }
}

/// One (task, method, setting) row.
#[derive(Debug, Clone)]
pub struct EvalRow {
    pub task: String,
    pub method: String,
    pub setting: Setting,
    pub rollouts: Vec<Rollout>,
}

impl EvalRow {
    pub fn success_rate(&self) -> f64 {
        self.rollouts.iter().filter(|r| r.outcome == Outcome::Success).count() as f64 / self.rollouts.len() as f64
    }

    pub fn progress_mean(&self) -> f64 {
        self.rollouts.iter().map(|r| r.progress).sum::<f64>() / self.rollouts.len() as f64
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

    pub fn to_json(&self, seed: u64) -> serde_json::Value {
        json!({
            "task": self.task,
            "method": self.method,
            "setting": self.setting.as_str(),
            "episodes": self.rollouts.len(),
            "seed": seed,
            "success_rate": self.success_rate(),
            "progress_mean": self.progress_mean(),
            "steps_mean": self.rollouts.iter().map(|r| r.steps as f64).sum::<f64>() / self.rollouts.len() as f64,
            "sim_failures": self.sim_failures().iter().map(|(i, e)| json!({"episode": i, "error": e})).collect::<Vec<_>>(),
        })
    }
}

/// Runs `episodes` rollouts of `method` on `task` in `setting`, episodes in
/// parallel; each is seeded on its own, so the result does not depend on threads.
pub fn evaluate(task: &str, method: &str, setting: Setting, episodes: usize, seed: u64) -> Result<EvalRow> {
    make(task)?;
    controller(method, task)?;
    let rollouts = (0..episodes)
        .into_par_iter()
        .map(|i| {
            let mut ep = Episode::new(make(task).expect("checked"), setting, eval_seed(seed, i));
            let mut c = controller(method, task).expect("checked");
            rollout(&mut ep, &mut *c, false, |_, _, _| {})
        })
        .collect();
    Ok(EvalRow { task: task.to_owned(), method: method.to_owned(), setting, rollouts })
}
