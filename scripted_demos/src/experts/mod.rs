//! One scripted expert per task. Experts plan from the true state (they may read
//! what policies cannot), in the task frame, and map their plan to the world
//! through the frame: a scene moved by `g` gets a plan moved by `g`. In NPO, where
//! the arms start away from the moved cell, every expert first makes the transit
//! to the cell (`transit`).

mod calligraphy;
#[cfg(feature = "example")]
#[path = "../../../tests/example/example_reach_expert.rs"]
mod example_reach;
mod fling_garment;
mod fold_garment;
mod open_bottle_cap;
mod open_door;
mod rotate_triangle;
mod stages;
mod transit;

pub use calligraphy::{ErrorAxes, PathError, with_path_error as calligraphy_expert_with_path_error};
pub use fold_garment::with_place_error as fold_expert_with_place_error;
use sim::world::ArmCommand;
use tasks::{Controller, Episode, Observation, Setting, Task, TaskName};

/// The expert of a task.
pub fn expert_for(task: TaskName) -> Box<dyn Controller> {
    match task.base() {
        tasks::open_door::NAME => Typed::boxed(open_door::DoorExpert::default()),
        tasks::open_bottle_cap::NAME => Typed::boxed(open_bottle_cap::CapExpert::default()),
        tasks::rotate_triangle::NAME => Typed::boxed(rotate_triangle::PushExpert::default()),
        tasks::fold_garment::NAME => Typed::boxed(fold_garment::FoldExpert::default()),
        tasks::fling_garment::NAME => Typed::boxed(fling_garment::FlingExpert::default()),
        tasks::calligraphy::NAME => Typed::boxed(calligraphy::CalligraphyExpert::default()),
        #[cfg(feature = "example")]
        tasks::example_reach::NAME => Typed::boxed(example_reach::ReachExpert),
        other => unreachable!("task {other} has no expert: add it here"),
    }
}

/// The revision of a task's expert, part of its datasets' hash
/// ([`crate::dataset::config_hash`]): raised when the expert's demos change, so that
/// datasets recorded by the earlier expert are recorded anew rather than reused.
pub fn revision(task: TaskName) -> u32 {
    match task.base() {
        // 2: strokes traced through points 1 cm apart instead of corner to corner.
        // 3: demos recorded through the last stroke's lift, past the criterion's pass.
        tasks::calligraphy::NAME => 3,
        // 2: the cloth's faces coloured by the triangle each ray hits (they had taken
        // the orientation of triangle 0 or 1), and the fling's shoulder seams coloured.
        tasks::fling_garment::NAME | tasks::fold_garment::NAME => 2,
        _ => 1,
    }
}

/// An expert of one task type: it plans from that task's true state (never from
/// the observation, so no camera runs for it).
pub(crate) trait Expert {
    type Task: Task + 'static;
    /// One command per arm for the next control step.
    fn act(&mut self, task: &Self::Task, episode: &Episode) -> Vec<ArmCommand>;
    /// Whether part of the script is still to run ([`Controller::script_left`]).
    fn script_left(&self) -> bool {
        false
    }
}

/// An [`Expert`] as a [`Controller`]: the one place that reads an episode's task
/// as the expert's type, and that runs the NPO transit before it. [`expert_for`]
/// pairs each expert with its own task.
struct Typed<E> {
    expert: E,
    /// NPO: `None` before the first step, then the transit (done once every arm arrived).
    transit: Option<transit::Transit>,
}

impl<E: Expert + 'static> Typed<E> {
    fn boxed(expert: E) -> Box<dyn Controller> {
        Box::new(Self { expert, transit: None })
    }
}

impl<E: Expert> Controller for Typed<E> {
    fn needs_observation(&self) -> bool {
        false
    }

    fn act(&mut self, episode: &Episode, _: Option<&Observation>) -> Vec<ArmCommand> {
        if episode.setting == Setting::NPO
            && let Some(commands) = self.transit.get_or_insert_with(|| transit::Transit::plan(episode)).act(episode)
        {
            return commands;
        }
        let Some(task) = episode.task.as_any().downcast_ref::<E::Task>() else {
            panic!(
                "the {} expert was given an episode of {}",
                std::any::type_name::<E::Task>(),
                episode.task.spec().name
            )
        };
        self.expert.act(task, episode)
    }

    fn script_left(&self) -> bool {
        self.expert.script_left()
    }
}

/// The first phases of a grasping expert: to the pre-grasp pose with the gripper
/// open, then to the grasp pose, closing on arrival.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub(crate) enum Approach {
    #[default]
    ToPregrasp,
    ToGrasp,
    Closed,
}

impl Approach {
    /// Where an episode's approach begins: from the task's start, at the pre-grasp
    /// pose; from the object start, which holds the grasp region over the grasp point
    /// already, at the grasp.
    pub(crate) fn from(start: tasks::Start) -> Self {
        match start {
            tasks::Start::Approach => Approach::ToPregrasp,
            tasks::Start::Object => Approach::ToGrasp,
        }
    }

    /// The (target, gripper) while approaching; `None` once closed, when the
    /// expert's own phases take over.
    pub(crate) fn command(
        &mut self,
        ee: &sim::se3::Pose,
        pregrasp: &sim::se3::Pose,
        grasp: &sim::se3::Pose,
    ) -> Option<(sim::se3::Pose, f64)> {
        let tolerance = 2f64.to_radians();
        match self {
            Approach::ToPregrasp => {
                if near(ee, pregrasp, 0.005, tolerance) {
                    *self = Approach::ToGrasp;
                }
                Some((*pregrasp, 0.0))
            }
            Approach::ToGrasp if near(ee, grasp, 0.003, tolerance) => {
                *self = Approach::Closed;
                Some((*grasp, 1.0))
            }
            Approach::ToGrasp => Some((*grasp, 0.0)),
            Approach::Closed => None,
        }
    }
}

/// Whether two poses are within `metres` and `radians` of each other.
pub(crate) fn near(a: &sim::se3::Pose, b: &sim::se3::Pose, metres: f64, radians: f64) -> bool {
    (a.translation.vector - b.translation.vector).norm() <= metres && a.rotation.angle_to(&b.rotation) <= radians
}
