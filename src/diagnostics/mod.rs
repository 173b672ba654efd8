//! What the study measured to explain its numbers, apart from the product that makes
//! them: each module names what it probes, and each backs one subcommand's flag.
//!
//! - `calligraphy_criterion`: calligraphy's success criterion against the expert's own
//!   paths with errors of known size, and where a path's ink went (`bench calibrate`).
//! - `garment_threshold`: a garment's threshold from the expert's and `still`'s episodes
//!   (`bench calibrate --task fling_garment|fold_garment`).
//! - `fold_placement`: where a fold's grasps and drops land, the expert's with errors of
//!   known length or a policy's (`bench calibrate --task fold_garment`).
//! - `first_grasps`: whether a dataset's first grasps can be read off its first clouds
//!   (`bench demos --grasps`).
//! - `etseed_chain`: ET-SEED's SE(3) chain on a cell's own demos (`bench chain`).

pub mod calligraphy_criterion;
pub mod etseed_chain;
pub mod first_grasps;
pub mod fold_placement;
pub mod garment_threshold;
