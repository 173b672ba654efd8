//! Scripted experts for the tasks (`experts`), demonstration recording and the
//! datasets on disk (`dataset`, in the DP3 zarr layout through `zarr`).
//!
//! Depends on `sim` and `tasks`, never on `policy`: demos are made without a
//! learning stack.

pub mod dataset;
pub mod experts;
pub mod zarr;

pub use experts::expert_for;
