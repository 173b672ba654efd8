//! Scripted experts for the tasks (`experts`), and demonstration datasets.
//!
//! Depends on `sim` and `tasks`, never on `policy`: demos are made without a
//! learning stack.

pub mod experts;

pub use experts::expert_for;
