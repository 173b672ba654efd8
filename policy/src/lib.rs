//! The learning side of equibench, and the only crate that links libtorch (tch):
//! the tensor Lie toolkit now; networks, diffusion, training, checkpoints and the
//! methods as they arrive.
//!
//! It depends on `sim` for shared types and constants, never on `tasks`: a policy
//! sees observations and emits actions, and knows nothing of how a scene is built.

pub mod device;
pub mod lie;
