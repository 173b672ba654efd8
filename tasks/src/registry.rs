//! Tasks by their command-line names.

use crate::task::Task;

/// The tasks this build provides, in table order.
pub const TASKS: &[&str] = &[
    crate::rotate_triangle::NAME,
    crate::open_bottle_cap::NAME,
    crate::open_door::NAME,
    crate::calligraphy::NAME,
    crate::fold_garment::NAME,
    crate::fling_garment::NAME,
];

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("unknown task '{name}' (known: {})", TASKS.join(", "))]
pub struct UnknownTask {
    pub name: String,
}

/// A fresh task of the given name, not yet reset.
pub fn make(name: &str) -> Result<Box<dyn Task>, UnknownTask> {
    match name {
        crate::open_door::NAME => Ok(Box::new(crate::open_door::OpenDoor::new())),
        crate::open_bottle_cap::NAME => Ok(Box::new(crate::open_bottle_cap::OpenBottleCap::new())),
        crate::rotate_triangle::NAME => Ok(Box::new(crate::rotate_triangle::RotateTriangle::new())),
        crate::fold_garment::NAME => Ok(Box::new(crate::fold_garment::FoldGarment::new())),
        crate::fling_garment::NAME => Ok(Box::new(crate::fling_garment::FlingGarment::new())),
        crate::calligraphy::NAME => Ok(Box::new(crate::calligraphy::Calligraphy::new())),
        _ => Err(UnknownTask { name: name.to_owned() }),
    }
}
