//! The `bench` binary's library: where tasks, experts and policies meet. It is
//! the only crate that sees both `tasks` and `policy`, so the rollout of a trained
//! policy, the evaluation rows and the throughput figures live here.

pub mod budget;
pub mod calibrate;
pub mod cell;
pub mod chain;
pub mod demos;
pub mod eval;
pub mod fold_grasps;
pub mod garment_threshold;
pub mod grasps;
pub mod grid;
pub mod perf;
pub mod plan;
pub mod rollouts;
pub mod training;
#[cfg(feature = "viz")]
pub mod viz;
