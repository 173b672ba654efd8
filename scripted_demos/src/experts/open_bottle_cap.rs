//! The cap expert: grasp the cap from above along the bottle axis, twist it
//! counter-clockwise about the axis until the thread lets go, then lift.

use super::near;
use nalgebra::{UnitQuaternion, Vector3};
use sim::se3::Pose;
use sim::world::ArmCommand;
use tasks::common::{frame_from_zx, pose};
use tasks::open_bottle_cap::{OpenBottleCap, RELEASE_TWIST};
use tasks::{Controller, Episode, Observation};

const STANDOFF: f64 = 0.08;
/// Twist ahead of the current one that each step aims for (rad).
const LEAD: f64 = 25.0 * std::f64::consts::PI / 180.0;
/// Lift target above the seat (m), past the success threshold.
const LIFT: f64 = 0.06;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
enum Phase {
    #[default]
    Approach,
    Reach,
    Twist,
    Lift,
}

#[derive(Debug, Default)]
pub struct CapExpert {
    phase: Phase,
}

impl Controller for CapExpert {
    fn needs_observation(&self) -> bool {
        false
    }

    fn act(&mut self, episode: &Episode, _: Option<&Observation>) -> Vec<ArmCommand> {
        let cap = episode.task.as_any().downcast_ref::<OpenBottleCap>().expect("the cap expert drives open_bottle_cap");
        let world = episode.world();
        let arm = &world.arms[0];
        let ee = arm.local;
        let centre = cap.cap_local().translation.vector;
        let grasp = pose(centre, frame_from_zx(&-Vector3::z(), &Vector3::x()));
        let pregrasp = Pose::translation(0.0, 0.0, STANDOFF) * grasp;
        if matches!(self.phase, Phase::Twist | Phase::Lift) && arm.held.is_none() {
            self.phase = Phase::Approach;
        }
        let (target, gripper) = match self.phase {
            Phase::Approach => {
                if near(&ee, &pregrasp, 0.005, 2f64.to_radians()) {
                    self.phase = Phase::Reach;
                }
                (pregrasp, 0.0)
            }
            Phase::Reach => {
                if near(&ee, &grasp, 0.003, 2f64.to_radians()) {
                    self.phase = Phase::Twist;
                    (grasp, 1.0)
                } else {
                    (grasp, 0.0)
                }
            }
            Phase::Twist => {
                if !cap.threaded() && cap.twist() >= RELEASE_TWIST {
                    self.phase = Phase::Lift;
                }
                let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), LEAD);
                (pose(centre, turn * ee.rotation), 1.0)
            }
            Phase::Lift => (pose(Vector3::new(0.0, 0.0, tasks::open_bottle_cap::CAP_SEAT[2] + LIFT), ee.rotation), 1.0),
        };
        vec![ArmCommand { target: world.to_world(&target), gripper }]
    }
}
