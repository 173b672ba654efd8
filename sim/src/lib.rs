//! The simulator side of equibench: geometry in f64 on nalgebra (`se3`), the
//! Rapier world in a task frame with kinematic end effectors and the attachment
//! grasp (`world`), world-fixed ray-casting depth cameras and farthest point
//! sampling (`camera`), the mass-spring cloth (`cloth`), and seeded random
//! streams (`seeds`).
//!
//! This crate must not depend on libtorch, on `tasks` or on `policy`: the
//! simulator, tasks and experts build and test without a learning stack.

pub mod arm_row;
pub mod camera;
pub mod cloth;
pub mod convert;
pub mod se3;
pub mod seeds;
pub mod world;

pub use rapier3d;

/// Bumped when a change of the simulator changes what an episode does, so that
/// datasets recorded before it are recorded anew (their folder name holds it).
/// 2: cloth grips slip, arms with a collider stop at fixed geometry, the garment
/// tasks have a table for their arms to stop at.
pub const PHYSICS_REVISION: u32 = 2;
