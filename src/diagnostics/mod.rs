//! What the study measured to explain its numbers, apart from the product that makes
//! them: each module names what it probes, and each backs one subcommand's flag.
//!
//! - `calligraphy_criterion`: calligraphy's success criterion against the expert's own
//!   paths with errors of known size, and where a path's ink went (`bench calibrate`).
//! - `garment_threshold`: a garment's threshold from the expert's and `still`'s episodes
//!   (`bench calibrate --task fling_garment|fold_garment`).
//! - `fold_placement`: where a fold's grasps and drops land, the expert's with errors of
//!   known length or a policy's (`bench calibrate --task fold_garment`).
//! - `fling_grips`: where the fling's grips take the shirt and how far apart they
//!   carry it, the expert's or a policy's (`bench calibrate --task fling_garment`).
//! - `first_grasps`: whether a dataset's first grasps can be read off its first clouds
//!   (`bench demos --grasps`).
//! - `etseed_chain`: ET-SEED's SE(3) chain on a cell's own demos (`bench chain`).

pub mod calligraphy_criterion;
pub mod etseed_chain;
pub mod first_grasps;
pub mod fling_grips;
pub mod fold_placement;
pub mod garment_threshold;

use crate::cell::Cell;
use crate::diagnostics::calligraphy_criterion::{PolicyScenes, policy_scenes};
use crate::rollouts::{EpisodeLog, EpisodeLogs};
use policy::config::Method;
use policy::policy::DiffusionPolicy;
use tasks::{Outcome, Setting};

/// A trained policy's T rollouts, each read by an [`EpisodeLog`], beside its
/// teacher-forced error.
#[derive(Debug)]
pub struct PolicyLogs<L> {
    pub method: Method,
    pub at: PolicyScenes,
    /// Share of the rollouts that succeeded.
    pub success: f64,
    /// One per rollout, in order.
    pub logs: Vec<L>,
}

/// `episodes` T rollouts of `policy` (the cell's) in the scenes of [`policy_scenes`],
/// each with its log.
pub fn policy_logs<L: EpisodeLog + Default + Clone>(
    policy: &mut DiffusionPolicy,
    cell: &Cell<Method>,
    demo_scenes: bool,
    episodes: usize,
) -> anyhow::Result<PolicyLogs<L>> {
    let at = policy_scenes(policy, cell, demo_scenes, episodes)?;
    let mut logs = EpisodeLogs::<L>::new(at.seeds.len());
    let rollouts = crate::rollouts::rollouts_observed(policy, cell.task, Setting::T, &at.seeds, Some(&mut logs));
    let succeeded = rollouts.iter().filter(|r| r.outcome == Outcome::Success).count();
    Ok(PolicyLogs { method: cell.driver, success: succeeded as f64 / at.seeds.len() as f64, logs: logs.0, at })
}

impl<L> PolicyLogs<L> {
    /// The row `bench calibrate --json` prints for the policy of run folder `run`,
    /// with its logs' summary under `key`.
    pub fn to_json(&self, run: &std::path::Path, key: &str, summary: serde_json::Value) -> serde_json::Value {
        let mut j = serde_json::json!({
            "method": self.method.as_str(),
            "run": run.display().to_string(),
            "scenes": self.at.scenes,
            "episodes": self.logs.len(),
            "success": self.success,
            "teacher_forced": self.at.forced.to_json(),
        });
        j[key] = summary;
        j
    }
}
