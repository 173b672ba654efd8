//! The door expert: approach the handle along its negative surface normal, grasp,
//! then pull along the hinge's arc while turning with the door, re-planned every
//! step from the true hinge angle. A lost grasp sends it back to the approach.

use super::{Approach, Expert};
use sim::se3::Pose;
use sim::world::ArmCommand;
use tasks::Episode;
use tasks::open_door::OpenDoor;

/// How far in front of the handle the approach stops (m).
const STANDOFF: f64 = 0.08;
/// How far ahead of the current hinge angle each pull aims (rad).
const LEAD: f64 = 15.0 * std::f64::consts::PI / 180.0;
/// The expert keeps pulling to this angle, past the success threshold.
const TARGET_ANGLE: f64 = 75.0 * std::f64::consts::PI / 180.0;

#[derive(Debug, Default)]
pub struct DoorExpert {
    /// Set at the first step from the episode's start.
    approach: Option<Approach>,
}

/// The gripper pose that holds the handle at its centre, in the door's frame.
fn grasp_in_door() -> Pose {
    OpenDoor::grasp_in_door(0.0)
}

impl Expert for DoorExpert {
    type Task = OpenDoor;

    fn act(&mut self, door: &OpenDoor, episode: &Episode) -> Vec<ArmCommand> {
        let world = episode.world();
        let arm = &world.arms[0];
        let ee = arm.local;
        let grasp = door.door_local() * grasp_in_door();
        let pregrasp = grasp * Pose::translation(0.0, 0.0, -STANDOFF);
        let approach = self.approach.get_or_insert(Approach::from(episode.start));
        if *approach == Approach::Closed && arm.held.is_none() {
            *approach = Approach::default();
        }
        let (target, gripper) = approach.command(&ee, &pregrasp, &grasp).unwrap_or_else(|| {
            // Pull: aim a little ahead of the hinge's current angle.
            let aim = (door.angle() + LEAD).min(TARGET_ANGLE);
            (OpenDoor::door_at(aim) * grasp_in_door(), 1.0)
        });
        vec![ArmCommand { target: world.to_world(&target), gripper }]
    }
}
