//! The `bench` binary's library: where tasks, experts and policies meet. It is
//! the only crate that sees both `tasks` and `policy`, so the rollout of a trained
//! policy, the evaluation rows and the throughput figures live here.

pub mod eval;
pub mod grid;
pub mod learned;
pub mod perf;
#[cfg(feature = "viz")]
pub mod viz;
