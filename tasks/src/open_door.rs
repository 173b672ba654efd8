//! `open_door`: a fixed cabinet whose door turns on a damped revolute hinge; a
//! handle bar stands off the door's front. Success: the hinge opens to at least
//! [`SUCCESS_ANGLE`] (60°) within [`STEP_LIMIT`] control steps.
//!
//! Task frame: the cabinet's front face is the plane y = 0, the door hangs in
//! front of it (−y side), hinged on its left edge about −z so that a positive
//! angle swings it toward −y. The observed object is the door with its handle.

use crate::common::{ARM_LIMITS, gripper_region, pose, twist_angle};
use crate::task::{Task, TaskSpec, default_rig};
use nalgebra::{UnitQuaternion, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use sim::camera::Hit;
use sim::convert::vec_to_glam;
use sim::rapier3d::prelude::{ColliderBuilder, ColliderHandle, RevoluteJointBuilder, RigidBodyHandle};
use sim::se3::Pose;
use sim::world::{ArmCommand, Graspable, SimFailure, World, WorldConfig};
use std::any::Any;

pub const NAME: &str = "open_door";
pub const SUCCESS_ANGLE: f64 = std::f64::consts::PI / 3.0;
pub const STEP_LIMIT: usize = 60;
/// Door: 40 cm wide, 50 cm high, 2 cm thick, 2 kg; centre 30 cm above the table.
pub const DOOR_HALF: [f64; 3] = [0.2, 0.01, 0.25];
pub const DOOR_CENTRE: [f64; 3] = [0.0, -0.011, 0.3];
/// The hinge line: the door's left edge.
pub const HINGE: [f64; 3] = [-0.2, -0.011, 0.3];
/// The handle bar's centre on the door, in the door's frame: 15 cm from the
/// hinge-free edge's centre line, 4 cm in front of the door.
pub const HANDLE: [f64; 3] = [0.15, -0.05, 0.0];
/// How far along the handle's bar from its centre the object start may hold it (m).
pub const START_ALONG_BAR: f64 = 0.015;
/// The hinge's damping factor (Rapier velocity motor with zero target).
pub const HINGE_DAMPING: f32 = 1.0;

pub struct OpenDoor {
    spec: TaskSpec,
    world: World,
    cabinet: Option<RigidBodyHandle>,
    door: Option<RigidBodyHandle>,
    door_collider: Option<ColliderHandle>,
    handle_collider: Option<ColliderHandle>,
    /// Where its episodes start the arm (set by the registry).
    start: crate::task::Start,
}

impl Default for OpenDoor {
    fn default() -> Self {
        Self::new()
    }
}

impl OpenDoor {
    pub fn new() -> Self {
        let spec = TaskSpec {
            name: NAME,
            arms: 1,
            step_limit: STEP_LIMIT,
            cloud_points: 1024,
            success_threshold: SUCCESS_ANGLE,
            success_metric: "hinge angle (rad)",
            cameras: default_rig(160.0, 160),
            world: WorldConfig::default(),
        };
        Self {
            start: crate::task::Start::Approach,
            spec,
            world: World::new(Pose::identity(), WorldConfig::default()),
            cabinet: None,
            door: None,
            door_collider: None,
            handle_collider: None,
        }
    }

    fn door(&self) -> RigidBodyHandle {
        self.door.expect("reset before use")
    }

    /// The hinge angle (rad): 0 closed, positive open.
    pub fn angle(&self) -> f64 {
        let cab = self.world.body_pose(self.cabinet.expect("reset before use"));
        let door = self.world.body_pose(self.door());
        twist_angle(&(cab.rotation.inverse() * door.rotation), &-Vector3::z())
    }

    /// The door's pose in the task frame.
    pub fn door_local(&self) -> Pose {
        self.world.body_local_pose(self.door())
    }

    /// The gripper pose that holds the handle `along` metres up its bar from the
    /// bar's centre, in the door's frame: z into the door (the handle's inward
    /// normal, +y), x along the bar.
    pub fn grasp_in_door(along: f64) -> Pose {
        pose(Vector3::from(HANDLE) + Vector3::z() * along, crate::common::frame_from_zx(&Vector3::y(), &Vector3::z()))
    }

    /// The door's closed pose turned about the hinge by `angle`, in the task frame.
    pub fn door_at(angle: f64) -> Pose {
        let hinge = Vector3::from(HINGE);
        let turn = UnitQuaternion::from_axis_angle(&-Vector3::z_axis(), angle);
        pose(hinge + turn * (Vector3::from(DOOR_CENTRE) - hinge), turn)
    }
}

impl Task for OpenDoor {
    fn spec(&self) -> &TaskSpec {
        &self.spec
    }

    /// Local state: the door ajar by 0–5°, the gripper 30–40 cm in front of the
    /// door, pointing at it within 10°.
    fn reset(&mut self, frame: Pose, scene: &mut ChaCha8Rng) {
        let mut world = World::new(frame, self.spec.world);
        let (cabinet, _) = world.add_fixed(&Pose::translation(0.0, 0.2, 0.3), ColliderBuilder::cuboid(0.22, 0.2, 0.28));
        let ajar = scene.gen_range(0.0..5f64.to_radians());
        let door_pose = Self::door_at(ajar);
        let d = DOOR_HALF.map(|x| x as f32);
        let (door, door_collider) =
            world.add_dynamic("door", &door_pose, ColliderBuilder::cuboid(d[0], d[1], d[2]).density(500.0));
        let handle_collider = world.add_collider(
            door,
            &Pose::translation(HANDLE[0], HANDLE[1], HANDLE[2]),
            ColliderBuilder::cuboid(0.01, 0.01, 0.06).density(500.0),
        );
        // The hinge anchors: in the cabinet's frame and in the door's (closed) frame.
        let hinge = Vector3::from(HINGE);
        let anchor_cab = hinge - Vector3::new(0.0, 0.2, 0.3);
        let anchor_door = hinge - Vector3::from(DOOR_CENTRE);
        let joint = RevoluteJointBuilder::new(vec_to_glam(&-Vector3::z()))
            .local_anchor1(vec_to_glam(&anchor_cab))
            .local_anchor2(vec_to_glam(&anchor_door))
            .limits([-0.05, 1.75])
            .motor_velocity(0.0, HINGE_DAMPING)
            .contacts_enabled(false);
        world.physics.insert_impulse_joint(cabinet, door, joint);
        world.add_graspable(Graspable { body: door, point: Vector3::from(HANDLE), axis: Vector3::y() });

        let start =
            Vector3::new(scene.gen_range(-0.1..0.1), scene.gen_range(-0.45..-0.35), scene.gen_range(0.25..0.35));
        let tilt =
            Vector3::from_fn(|_, _| scene.gen_range(-1.0..1.0)).normalize() * scene.gen_range(0.0..10f64.to_radians());
        let toward_door = crate::common::frame_from_zx(&Vector3::y(), &Vector3::z());
        let ee = pose(start, UnitQuaternion::from_scaled_axis(tilt) * toward_door);
        world.add_arm(&ee, None, ARM_LIMITS, gripper_region());
        self.world = world;
        self.cabinet = Some(cabinet);
        self.door = Some(door);
        self.door_collider = Some(door_collider);
        self.handle_collider = Some(handle_collider);
    }

    /// The paper's start: the gripper at a point of the handle (up to
    /// [`START_ALONG_BAR`] from the bar's centre, inside the grasp region), facing
    /// along the handle's inward normal, open.
    fn object_start(&self, rng: &mut ChaCha8Rng) -> Option<Vec<Pose>> {
        let along = rng.gen_range(-START_ALONG_BAR..START_ALONG_BAR);
        Some(vec![self.door_local() * Self::grasp_in_door(along)])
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
        self.world.step_control(commands, |_| {})
    }

    fn progress(&self) -> f64 {
        (self.angle() / SUCCESS_ANGLE).clamp(0.0, 1.0)
    }

    fn success(&self) -> bool {
        self.angle() >= SUCCESS_ANGLE
    }

    fn observed(&self) -> Vec<ColliderHandle> {
        vec![self.door_collider.expect("reset before use"), self.handle_collider.expect("reset before use")]
    }

    fn colour(&self, collider: ColliderHandle, _: &Hit) -> [f64; 3] {
        if Some(collider) == self.handle_collider { [0.75, 0.75, 0.78] } else { [0.55, 0.35, 0.2] }
    }

    fn as_any(&self) -> &dyn Any {
        self
    }
}
