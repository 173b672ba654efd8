//! The `bench` binary's library: where tasks, experts and policies meet. It is
//! the only crate that sees both `tasks` and `policy`, so the rollout of a trained
//! policy, the evaluation rows and the throughput figures live here.
//!
//! The product: cells and their drivers (`cell`), datasets as tensors (`demos`),
//! training (`training`), rollouts and evaluation (`rollouts`, `eval`), the grid and
//! its plan (`grid`, `plan`), the budget table (`budget`), the report (`report`), throughput (`perf`) and
//! recordings (`viz`). The measurements behind the study's diagnoses are apart, in
//! [`diagnostics`].

pub mod budget;
pub mod cell;
pub mod demos;
pub mod diagnostics;
pub mod eval;
pub mod grid;
pub mod perf;
pub mod plan;
pub mod report;
pub mod rollouts;
pub mod training;
#[cfg(feature = "viz")]
pub mod viz;

// The guides' example task and method run end to end (`tests/example/`).
#[cfg(all(test, feature = "example"))]
#[path = "../tests/example/run_through_the_grid.rs"]
mod example_guides;
