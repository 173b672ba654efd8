//! The simulator side of equibench: geometry in f64 on nalgebra, and (as the
//! tasks arrive) the Rapier world, grippers, cameras and cloth.
//!
//! This crate must not depend on libtorch, on `tasks` or on `policy`: the
//! simulator, tasks and experts build and test without a learning stack.

pub mod se3;
