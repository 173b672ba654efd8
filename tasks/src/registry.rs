//! Tasks by their command-line names.

use crate::task::Task;
use std::fmt;
use std::str::FromStr;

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

/// A task name checked against [`TASKS`] once, where it is read (a flag, a file):
/// whatever holds one can build its task without asking again.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct TaskName(&'static str);

impl TaskName {
    /// Every task, in table order.
    pub fn all() -> impl Iterator<Item = TaskName> {
        TASKS.iter().map(|&t| TaskName(t))
    }

    pub fn as_str(self) -> &'static str {
        self.0
    }

    /// A fresh task of this name, not yet reset.
    pub fn make(self) -> Box<dyn Task> {
        make(self.0).expect("a TaskName is one of TASKS")
    }

    /// The cloth tasks (two arms, the mass-spring garment).
    pub fn is_garment(self) -> bool {
        self.0.ends_with("_garment")
    }
}

impl FromStr for TaskName {
    type Err = UnknownTask;
    fn from_str(s: &str) -> Result<Self, UnknownTask> {
        TaskName::all().find(|t| t.0 == s).ok_or_else(|| UnknownTask { name: s.to_owned() })
    }
}

impl fmt::Display for TaskName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.pad(self.0)
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_listed_name_parses_and_builds_its_task() {
        for t in TaskName::all() {
            assert_eq!(t.as_str().parse::<TaskName>(), Ok(t));
            assert_eq!(t.make().spec().name, t.as_str());
        }
        let e = "nope".parse::<TaskName>().unwrap_err().to_string();
        assert!(e.contains("unknown task 'nope'") && e.contains("open_door"), "{e}");
    }

    /// On every task's first capture in T and NP, the observed cloud is the plain
    /// farthest point sampling loop's (`sim::camera::fps_reference`) of the same raw
    /// hits: an episode observes what it did before sampling ran in lanes.
    #[test]
    fn every_tasks_cloud_is_the_reference_sampling_of_its_capture() {
        use crate::{Episode, Setting};
        for t in TaskName::all() {
            for setting in [Setting::T, Setting::NP] {
                let mut observed = Episode::new(t.make(), setting, 3);
                let mut raw = Episode::new(t.make(), setting, 3);
                let cloud = observed.observe().cloud;
                let hits = raw.capture_raw();
                let n = cloud.len();
                let reference: Vec<[f32; 6]> =
                    sim::camera::fps_reference(&hits, n).iter().map(|p| p.map(|x| x as f32)).collect();
                assert!(hits.len() > n, "{t} {setting:?}: only {} hits", hits.len());
                assert_eq!(cloud, reference, "{t} {setting:?}");
            }
        }
    }
}
