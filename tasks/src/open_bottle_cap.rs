//! `open_bottle_cap`: a fixed bottle and a cap held by a thread. The thread is a
//! joint that leaves the cap free to turn about the bottle's axis and lets it
//! rise only as far as the twist allows: [`PITCH`] per turn, counter-clockwise
//! (seen from above) loosening; past [`RELEASE_TWIST`] the thread lets go and the
//! cap is free. Success: the cap lifted at least [`SUCCESS_LIFT`] (3 cm) along the
//! bottle's axis within [`STEP_LIMIT`] steps. Observed: bottle and cap.
//!
//! Task frame: the bottle stands on the table (z = 0) at the origin, 20 cm tall;
//! the cap's seat is its top.

use crate::common::{ARM_LIMITS, frame_from_zx, gripper_region, pose, twist_angle};
use crate::task::{Task, TaskSpec, default_rig};
use nalgebra::{UnitQuaternion, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use sim::camera::Hit;
use sim::convert::pose_to_glam;
use sim::rapier3d::prelude::{
    ColliderBuilder, ColliderHandle, GenericJointBuilder, ImpulseJointHandle, JointAxesMask, JointAxis, RigidBodyHandle,
};
use sim::se3::Pose;
use sim::world::{ArmCommand, Graspable, SimFailure, World, WorldConfig};
use std::any::Any;
use std::f64::consts::PI;

pub const NAME: &str = "open_bottle_cap";
pub const SUCCESS_LIFT: f64 = 0.03;
pub const STEP_LIMIT: usize = 70;
/// Axial travel the thread allows per turn of loosening (m).
pub const PITCH: f64 = 0.004;
/// Twist (rad) after which the thread releases the cap: half a turn.
pub const RELEASE_TWIST: f64 = PI;
pub const BOTTLE_RADIUS: f64 = 0.04;
pub const BOTTLE_HEIGHT: f64 = 0.2;
pub const CAP_RADIUS: f64 = 0.03;
pub const CAP_HEIGHT: f64 = 0.03;
/// The largest turn about the bottle's axis of the object start (rad): 15°.
pub const START_YAW: f64 = 15.0 * PI / 180.0;
/// The cap's seated centre in the task frame.
pub const CAP_SEAT: [f64; 3] = [0.0, 0.0, BOTTLE_HEIGHT + 0.5 * CAP_HEIGHT];

pub struct OpenBottleCap {
    spec: TaskSpec,
    world: World,
    bottle: Option<(RigidBodyHandle, ColliderHandle)>,
    cap: Option<(RigidBodyHandle, ColliderHandle)>,
    thread: Option<Thread>,
    /// Where its episodes start the arm (set by the registry).
    start: crate::task::Start,
}

/// The thread between bottle and cap: its joint while engaged, and the loosening
/// twist, unwrapped across substeps.
#[derive(Debug, Clone)]
struct Thread {
    bottle: RigidBodyHandle,
    cap: RigidBodyHandle,
    joint: Option<ImpulseJointHandle>,
    /// Accumulated loosening twist (rad) and the last raw angle, for unwrapping.
    twist: f64,
    last_raw: f64,
}

impl Thread {
    /// Tracks the twist and opens the axial limit to match; past
    /// [`RELEASE_TWIST`] removes the joint (after each substep).
    fn update(&mut self, world: &mut World) {
        let rel = world.body_pose(self.bottle).rotation.inverse() * world.body_pose(self.cap).rotation;
        // The bottle axis (task z) in the bottle's body frame, where `rel` lives.
        let axis = upright().rotation.inverse() * Vector3::z();
        let raw = twist_angle(&rel, &axis);
        let mut d = raw - self.last_raw;
        d -= (2.0 * PI) * (d / (2.0 * PI)).round();
        self.twist += d;
        self.last_raw = raw;
        let Some(joint) = self.joint else { return };
        if self.twist >= RELEASE_TWIST {
            world.physics.remove_impulse_joint(joint);
            self.joint = None;
            return;
        }
        let travel = (PITCH * self.twist / (2.0 * PI)).max(0.0) as f32;
        if let Some(j) = world.physics.impulse_joints.get_mut(joint, true) {
            j.data.set_limits(JointAxis::LinX, [0.0, travel]);
        }
    }
}

impl Default for OpenBottleCap {
    fn default() -> Self {
        Self::new()
    }
}

/// Cylinders in Rapier stand along y; this turns y into the task's z.
fn upright() -> Pose {
    Pose::from_parts(Vector3::zeros().into(), UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI / 2.0))
}

impl OpenBottleCap {
    pub fn new() -> Self {
        let spec = TaskSpec {
            name: NAME,
            arms: 1,
            step_limit: STEP_LIMIT,
            cloud_points: 512,
            success_threshold: SUCCESS_LIFT,
            success_metric: "cap lift along the bottle axis (m)",
            cameras: default_rig(220.0, 160),
            world: WorldConfig::default(),
        };
        Self {
            start: crate::task::Start::Approach,
            spec,
            world: World::new(Pose::identity(), WorldConfig::default()),
            bottle: None,
            cap: None,
            thread: None,
        }
    }

    /// The cap's pose in the task frame.
    pub fn cap_local(&self) -> Pose {
        self.world.body_local_pose(self.cap.expect("reset before use").0)
    }

    /// How far the cap has risen from its seat along the bottle axis (m).
    pub fn lift(&self) -> f64 {
        self.cap_local().translation.z - CAP_SEAT[2]
    }

    /// The loosening twist so far (rad).
    pub fn twist(&self) -> f64 {
        self.thread.as_ref().map_or(0.0, |t| t.twist)
    }

    /// Whether the thread still holds the cap.
    pub fn threaded(&self) -> bool {
        self.thread.as_ref().is_some_and(|t| t.joint.is_some())
    }
}

impl Task for OpenBottleCap {
    fn spec(&self) -> &TaskSpec {
        &self.spec
    }

    /// Local state: the gripper 30–40 cm above the table within 10 cm of the bottle's
    /// axis, pointing down within 10°.
    fn reset(&mut self, frame: Pose, scene: &mut ChaCha8Rng) {
        let mut world = World::new(frame, self.spec.world);
        let bottle = world.add_fixed(
            &(Pose::translation(0.0, 0.0, 0.5 * BOTTLE_HEIGHT) * upright()),
            ColliderBuilder::cylinder((0.5 * BOTTLE_HEIGHT) as f32, BOTTLE_RADIUS as f32),
        );
        let seat = Vector3::from(CAP_SEAT);
        let cap = world.add_dynamic(
            "cap",
            &(Pose::translation(seat.x, seat.y, seat.z) * upright()),
            ColliderBuilder::cylinder((0.5 * CAP_HEIGHT) as f32, CAP_RADIUS as f32).density(1000.0).friction(1.0),
        );
        // The joint's x axis is the bottle axis, expressed in each body's own frame.
        let axis_frame = |body_pose: &Pose, point: Vector3<f64>| {
            let along_z = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -PI / 2.0); // x → z
            body_pose.inverse() * Pose::from_parts(point.into(), along_z)
        };
        let bottle_pose = world.body_local_pose(bottle.0);
        let cap_pose = world.body_local_pose(cap.0);
        let top = Vector3::new(0.0, 0.0, BOTTLE_HEIGHT);
        let thread = GenericJointBuilder::new(
            JointAxesMask::LIN_Y | JointAxesMask::LIN_Z | JointAxesMask::ANG_Y | JointAxesMask::ANG_Z,
        )
        .local_frame1(pose_to_glam(&axis_frame(&bottle_pose, top)))
        .local_frame2(pose_to_glam(&axis_frame(&cap_pose, top)))
        .limits(JointAxis::LinX, [0.0, 0.0])
        .motor_velocity(JointAxis::AngX, 0.0, 0.05)
        .contacts_enabled(false);
        let thread = world.physics.insert_impulse_joint(bottle.0, cap.0, thread);
        // Grasp the cap's centre with the gripper's z pointing down the bottle axis.
        let down_in_cap = cap_pose.rotation.inverse() * -Vector3::z();
        world.add_graspable(Graspable { body: cap.0, point: Vector3::zeros(), axis: down_in_cap });

        let start = Vector3::new(scene.gen_range(-0.1..0.1), scene.gen_range(-0.1..0.1), scene.gen_range(0.3..0.4));
        let tilt =
            Vector3::from_fn(|_, _| scene.gen_range(-1.0..1.0)).normalize() * scene.gen_range(0.0..10f64.to_radians());
        let down = frame_from_zx(&-Vector3::z(), &Vector3::x());
        world.add_arm(&pose(start, UnitQuaternion::from_scaled_axis(tilt) * down), None, ARM_LIMITS, gripper_region());
        self.world = world;
        self.bottle = Some(bottle);
        self.cap = Some(cap);
        self.thread = Some(Thread { bottle: bottle.0, cap: cap.0, joint: Some(thread), twist: 0.0, last_raw: 0.0 });
    }

    /// The paper's start (the official environment's end effector at the bottle
    /// top): the gripper at the cap's centre pointing down the bottle's axis, turned
    /// about it by up to [`START_YAW`], open.
    fn object_start(&self, rng: &mut ChaCha8Rng) -> Option<Vec<Pose>> {
        let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), rng.gen_range(-START_YAW..START_YAW));
        let down = frame_from_zx(&-Vector3::z(), &Vector3::x());
        Some(vec![pose(self.cap_local().translation.vector, yaw * down)])
    }

    fn start(&self) -> crate::task::Start {
        self.start
    }

    fn set_start(&mut self, start: crate::task::Start) {
        self.start = start;
    }

    fn world(&self) -> &World {
        &self.world
    }

    fn world_mut(&mut self) -> &mut World {
        &mut self.world
    }

    fn step(&mut self, commands: &[ArmCommand]) -> Result<(), SimFailure> {
        let thread = self.thread.as_mut().expect("reset before use");
        self.world.step_control(commands, |w| thread.update(w))
    }

    fn progress(&self) -> f64 {
        // Half for loosening, half for lifting.
        let loosen = (self.twist() / RELEASE_TWIST).clamp(0.0, 1.0);
        let lift = (self.lift() / SUCCESS_LIFT).clamp(0.0, 1.0);
        0.5 * loosen + 0.5 * lift
    }

    fn success(&self) -> bool {
        self.lift() >= SUCCESS_LIFT
    }

    fn observed(&self) -> Vec<ColliderHandle> {
        vec![self.bottle.expect("reset before use").1, self.cap.expect("reset before use").1]
    }

    fn colour(&self, collider: ColliderHandle, _: &Hit) -> [f64; 3] {
        if Some(collider) == self.cap.map(|c| c.1) { [0.85, 0.15, 0.15] } else { [0.2, 0.6, 0.35] }
    }

    fn as_any(&self) -> &dyn Any {
        self
    }
}
