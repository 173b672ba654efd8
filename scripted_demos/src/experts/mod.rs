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

/// Whether two poses are within `metres` and `radians` of each other.
pub(crate) fn near(a: &sim::se3::Pose, b: &sim::se3::Pose, metres: f64, radians: f64) -> bool {
    (a.translation.vector - b.translation.vector).norm() <= metres && a.rotation.angle_to(&b.rotation) <= radians
}
