//! Build-time guard for libtorch; see `build.rs`. Crates that use tch depend on
//! this one so that its check runs before torch-sys compiles, and read here what
//! it found.

/// The PyTorch version of the libtorch the build linked, e.g. `2.13.0+cu130`.
pub const VERSION: &str = env!("EQUIBENCH_LIBTORCH_VERSION");
/// The libtorch directory the build linked (`LIBTORCH`).
pub const DIR: &str = env!("EQUIBENCH_LIBTORCH_DIR");
