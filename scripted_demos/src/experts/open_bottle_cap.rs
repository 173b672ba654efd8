//! The cap expert: grasp the cap from above along the bottle axis, twist it
//! counter-clockwise about the axis until the thread lets go, then lift.

use super::{Approach, Expert};
use nalgebra::{UnitQuaternion, Vector3};
use sim::se3::Pose;
use sim::world::ArmCommand;
use tasks::Episode;
use tasks::common::{frame_from_zx, pose};
use tasks::open_bottle_cap::{OpenBottleCap, RELEASE_TWIST};

const STANDOFF: f64 = 0.08;
/// Twist ahead of the current one that each step aims for (rad).
const LEAD: f64 = 25.0 * std::f64::consts::PI / 180.0;
/// Lift target above the seat (m), past the success threshold.
const LIFT: f64 = 0.06;

#[derive(Debug, Default)]
pub struct CapExpert {
    /// Set at the first step from the episode's start.
    approach: Option<Approach>,
    /// Set once the thread has let go: from then on, lift.
    lifting: bool,
}

impl Expert for CapExpert {
    type Task = OpenBottleCap;

    fn act(&mut self, cap: &OpenBottleCap, episode: &Episode) -> Vec<ArmCommand> {
        let world = episode.world();
        let arm = &world.arms[0];
        let ee = arm.local;
        let centre = cap.cap_local().translation.vector;
        let grasp = pose(centre, frame_from_zx(&-Vector3::z(), &Vector3::x()));
        let pregrasp = Pose::translation(0.0, 0.0, STANDOFF) * grasp;
        let approach = self.approach.get_or_insert(Approach::from(episode.start));
        if *approach == Approach::Closed && arm.held.is_none() {
            (*approach, self.lifting) = (Approach::default(), false);
        }
        if !cap.threaded() && cap.twist() >= RELEASE_TWIST {
            self.lifting = true;
        }
        let (target, gripper) = approach.command(&ee, &pregrasp, &grasp).unwrap_or_else(|| {
            if self.lifting {
                (pose(Vector3::new(0.0, 0.0, tasks::open_bottle_cap::CAP_SEAT[2] + LIFT), ee.rotation), 1.0)
            } else {
                // Twist about the bottle axis, a little ahead of where the cap is.
                let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), LEAD);
                (pose(centre, turn * ee.rotation), 1.0)
            }
        });
        vec![ArmCommand { target: world.to_world(&target), gripper }]
    }
}
