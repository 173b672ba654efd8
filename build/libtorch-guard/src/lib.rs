//! Build-time guard for libtorch; see `build.rs`. Nothing to link: crates that
//! use tch depend on this one only so that its check runs before torch-sys.
