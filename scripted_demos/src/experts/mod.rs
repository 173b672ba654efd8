//! One scripted expert per task. Experts plan from the true state (they may read
//! what policies cannot), in the task frame, and map their plan to the world
//! through the frame: a scene moved by `g` gets a plan moved by `g`.

mod calligraphy;
mod fling_garment;
mod fold_garment;
mod open_bottle_cap;
mod open_door;
mod rotate_triangle;
mod stages;

use tasks::Controller;

/// The expert of a task, by the task's name.
pub fn expert_for(task: &str) -> Result<Box<dyn Controller>, tasks::UnknownTask> {
    match task {
        tasks::open_door::NAME => Ok(Box::new(open_door::DoorExpert::default())),
        tasks::open_bottle_cap::NAME => Ok(Box::new(open_bottle_cap::CapExpert::default())),
        tasks::rotate_triangle::NAME => Ok(Box::new(rotate_triangle::PushExpert::default())),
        tasks::fold_garment::NAME => Ok(Box::new(fold_garment::FoldExpert::default())),
        tasks::fling_garment::NAME => Ok(Box::new(fling_garment::FlingExpert::default())),
        tasks::calligraphy::NAME => Ok(Box::new(calligraphy::CalligraphyExpert::default())),
        _ => Err(tasks::UnknownTask { name: task.to_owned() }),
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
