//! The manipulation tasks of equibench. Each builds its scene in a task frame on
//! `sim`'s world, samples that frame for T, NP and NPO, and scores progress and success
//! against a documented threshold; `registry` finds them by name, and `task` runs
//! any [`task::Controller`] on any of them.
//!
//! Depends on `sim` only; knows nothing of experts, datasets or policies.

pub mod calligraphy;
pub mod common;
#[cfg(feature = "example")]
#[path = "../../tests/example/example_reach.rs"]
pub mod example_reach;
pub mod fling_garment;
pub mod fold_garment;
pub mod frame;
pub mod garment;
pub mod open_bottle_cap;
pub mod open_door;
pub mod registry;
pub mod rotate_triangle;
pub mod task;
pub mod transit;

pub use frame::Setting;
pub use registry::{TASKS, TaskName, UnknownTask, make};
pub use task::{
    Controller, Episode, Observation, Outcome, Rollout, SEED_LIMIT, SlipEvent, Start, Still, Task, TaskSpec, demo_seed,
    eval_seed, rollout, rollout_through_script,
};
