//! The learning side of equibench, and the only crate that links libtorch (tch):
//! the tensor Lie toolkit; demonstrations as tensors, horizons and normalisers;
//! Euclidean diffusion; the networks; the training loop, its optimiser and
//! checkpoints; and the [`policy::Policy`] trait that rollouts call.
//!
//! It depends on `sim` for shared types and constants, never on `tasks`: a policy
//! sees observations and emits actions, and knows nothing of how a scene is built.
//! A method plugs in as a [`model::Model`] (a loss and a sampler); data,
//! training, checkpoints and rollouts are shared.

pub mod appendix;
pub mod augment;
pub mod canonical;
pub mod checkpoint;
pub mod config;
pub mod data;
pub mod device;
pub mod diffusion;
pub mod dp3;
pub mod equibot;
pub mod etseed;
#[cfg(feature = "example")]
#[path = "../../tests/example/example_mlp.rs"]
pub mod example_mlp;
pub mod horizons;
pub mod lie;
pub mod model;
pub mod nets;
pub mod optim;
pub mod policy;
pub mod random;
pub mod schedule;
pub mod se3_diffusion;
pub mod so3;
#[cfg(test)]
mod testing;
pub mod train;
