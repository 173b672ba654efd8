//! Tasks by their command-line names.

use crate::task::{Start, Task};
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
    #[cfg(feature = "example")]
    crate::example_reach::NAME,
];

/// The guides' example task (`tests/example/`), in builds with the `example` feature
/// only: in [`TASKS`], not in the product's documents.
pub const EXAMPLES: &[&str] = &[
    #[cfg(feature = "example")]
    crate::example_reach::NAME,
];

/// The tasks that offer the paper's start at the object ([`Start::Object`]), by the
/// name of that variant: the task's name, `@`, the start's.
pub const OBJECT_STARTS: &[&str] = &["rotate_triangle@object", "open_bottle_cap@object", "open_door@object"];

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("unknown task '{name}' (known: {}; from the object start: {})", TASKS.join(", "), OBJECT_STARTS.join(", "))]
pub struct UnknownTask {
    pub name: String,
}

/// A task from one of its starts, checked against [`TASKS`] and [`OBJECT_STARTS`]
/// once, where it is read (a flag, a file): whatever holds one can build its task
/// without asking again. Its name keys everything recorded of it (datasets, runs,
/// cells), so that the two starts of a task never share a file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct TaskName(&'static str);

impl TaskName {
    /// Every task from its own start, in table order.
    pub fn all() -> impl Iterator<Item = TaskName> {
        TASKS.iter().map(|&t| TaskName(t))
    }

    /// The name of this task at this start: `open_door` or `open_door@object`.
    pub fn as_str(self) -> &'static str {
        self.0
    }

    /// The task's own name, without its start (what experts and tables know it by).
    pub fn base(self) -> &'static str {
        self.0.split('@').next().expect("a name")
    }

    pub fn start(self) -> Start {
        if self.0.contains('@') { Start::Object } else { Start::Approach }
    }

    /// The same task from `start`; an error names a task without that start.
    pub fn at(self, start: Start) -> Result<TaskName, String> {
        let base = self.base();
        match start {
            Start::Approach => Ok(TaskName(TASKS.iter().find(|&&t| t == base).expect("a base task"))),
            Start::Object => OBJECT_STARTS
                .iter()
                .find(|t| t.split('@').next() == Some(base))
                .map(|&t| TaskName(t))
                .ok_or_else(|| {
                    let with: Vec<&str> = OBJECT_STARTS.iter().map(|t| t.split('@').next().expect("a name")).collect();
                    format!("task {base} has no object start (tasks with one: {})", with.join(", "))
                }),
        }
    }

    /// A fresh task of this name, not yet reset.
    pub fn make(self) -> Box<dyn Task> {
        make(self.0).expect("a TaskName is one of TASKS or OBJECT_STARTS")
    }

    /// The cloth tasks (two arms, the mass-spring garment).
    pub fn is_garment(self) -> bool {
        self.base().ends_with("_garment")
    }
}

impl FromStr for TaskName {
    type Err = UnknownTask;
    fn from_str(s: &str) -> Result<Self, UnknownTask> {
        TASKS
            .iter()
            .chain(OBJECT_STARTS)
            .find(|&&t| t == s)
            .map(|&t| TaskName(t))
            .ok_or_else(|| UnknownTask { name: s.to_owned() })
    }
}

impl fmt::Display for TaskName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.pad(self.0)
    }
}

/// A fresh task of the given name (at its start, [`OBJECT_STARTS`]), not yet reset.
pub fn make(name: &str) -> Result<Box<dyn Task>, UnknownTask> {
    if let Some(base) = name.strip_suffix("@object").filter(|_| OBJECT_STARTS.contains(&name)) {
        let mut task = make(base)?;
        task.set_start(Start::Object);
        return Ok(task);
    }
    match name {
        crate::open_door::NAME => Ok(Box::new(crate::open_door::OpenDoor::new())),
        crate::open_bottle_cap::NAME => Ok(Box::new(crate::open_bottle_cap::OpenBottleCap::new())),
        crate::rotate_triangle::NAME => Ok(Box::new(crate::rotate_triangle::RotateTriangle::new())),
        crate::fold_garment::NAME => Ok(Box::new(crate::fold_garment::FoldGarment::new())),
        crate::fling_garment::NAME => Ok(Box::new(crate::fling_garment::FlingGarment::new())),
        crate::calligraphy::NAME => Ok(Box::new(crate::calligraphy::Calligraphy::new())),
        #[cfg(feature = "example")]
        crate::example_reach::NAME => Ok(Box::new(crate::example_reach::ExampleReach::new())),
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
            assert_eq!((t.base(), t.start()), (t.as_str(), Start::Approach));
            let object = t.at(Start::Object);
            let mut task = t.make();
            task.reset(sim::se3::Pose::identity(), &mut sim::seeds::stream(0, sim::seeds::Purpose::Scene));
            let has_object_start = task.object_start(&mut sim::seeds::stream(0, sim::seeds::Purpose::Start)).is_some();
            assert_eq!(object.is_ok(), has_object_start, "{t}: OBJECT_STARTS lists the tasks with one");
            if let Ok(o) = object {
                assert_eq!((o.base(), o.start(), o.at(Start::Approach)), (t.as_str(), Start::Object, Ok(t)));
                assert_eq!(o.as_str().parse::<TaskName>(), Ok(o));
                assert_eq!(o.make().start(), Start::Object);
                assert_eq!(o.make().spec().name, t.as_str());
            } else {
                assert!(object.unwrap_err().contains(&format!("task {t} has no object start")));
            }
        }
        assert!("calligraphy@object".parse::<TaskName>().is_err());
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
