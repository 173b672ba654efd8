//! `example_reach`, the example task of ARCHITECTURE.md's "Adding a task" (compiled in
//! only with the `example` feature; `tests/example_guides.rs` runs it end to end): a red
//! ball hangs in front of the arm, which must bring its grasp point to [`HOVER`] above
//! it. Success: within [`SUCCESS_DISTANCE`] of that point within [`STEP_LIMIT`] steps.
//!
//! Task frame: the ball's centre at [`BALL`] shifted by up to [`BALL_SHIFT`] in x and y;
//! the arm starts 25–35 cm in front of it (−y), above it, clear of the ball. The observed
//! object is the ball.

use crate::common::{ARM_LIMITS, gripper_region, pose};
use crate::task::{Task, TaskSpec, default_rig};
use nalgebra::Vector3;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use sim::camera::Hit;
use sim::rapier3d::prelude::{ColliderBuilder, ColliderHandle};
use sim::se3::Pose;
use sim::world::{ArmCommand, SimFailure, World, WorldConfig};
use std::any::Any;

pub const NAME: &str = "example_reach";
pub const STEP_LIMIT: usize = 30;
/// How close the grasp point must come to the hover point (m).
pub const SUCCESS_DISTANCE: f64 = 0.015;
/// The ball's radius (m) and its centre before the shift (task frame).
pub const RADIUS: f64 = 0.05;
pub const BALL: [f64; 3] = [0.0, 0.0, 0.15];
/// The largest shift of the ball's centre along x and along y (m).
pub const BALL_SHIFT: f64 = 0.05;
/// Where the arm must hover: this far above the ball's centre (m).
pub const HOVER: f64 = 0.08;

pub struct ExampleReach {
    spec: TaskSpec,
    world: World,
    ball: Option<ColliderHandle>,
    /// The ball's centre (task frame).
    centre: Vector3<f64>,
}

impl Default for ExampleReach {
    fn default() -> Self {
        Self::new()
    }
}

impl ExampleReach {
    pub fn new() -> Self {
        let spec = TaskSpec {
            name: NAME,
            arms: 1,
            step_limit: STEP_LIMIT,
            cloud_points: 512,
            success_threshold: SUCCESS_DISTANCE,
            success_metric: "distance to the hover point (m)",
            cameras: default_rig(160.0, 160),
            world: WorldConfig::default(),
        };
        let world = World::new(Pose::identity(), WorldConfig::default());
        Self { spec, world, ball: None, centre: Vector3::from(BALL) }
    }

    /// The point the arm must reach, in the task frame.
    pub fn hover_point(&self) -> Vector3<f64> {
        self.centre + Vector3::z() * HOVER
    }

    /// The grasp point's distance to [`Self::hover_point`] (m).
    pub fn distance(&self) -> f64 {
        (self.world.arms[0].local.translation.vector - self.hover_point()).norm()
    }
}

impl Task for ExampleReach {
    fn spec(&self) -> &TaskSpec {
        &self.spec
    }

    fn reset(&mut self, frame: Pose, scene: &mut ChaCha8Rng) {
        let mut world = World::new(frame, self.spec.world);
        let shift =
            Vector3::new(scene.gen_range(-BALL_SHIFT..BALL_SHIFT), scene.gen_range(-BALL_SHIFT..BALL_SHIFT), 0.0);
        self.centre = Vector3::from(BALL) + shift;
        let (_, ball) = world.add_fixed(
            &Pose::translation(self.centre.x, self.centre.y, self.centre.z),
            ColliderBuilder::ball(RADIUS as f32),
        );
        let start =
            Vector3::new(scene.gen_range(-0.1..0.1), scene.gen_range(-0.35..-0.25), scene.gen_range(0.25..0.35));
        // Gripper pointing down (z along −z of the task frame), as a top grasp would.
        let down = crate::common::frame_from_zx(&-Vector3::z(), &Vector3::x());
        world.add_arm(&pose(start, down), None, ARM_LIMITS, gripper_region());
        self.world = world;
        self.ball = Some(ball);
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
        (1.0 - (self.distance() - SUCCESS_DISTANCE) / 0.3).clamp(0.0, 1.0)
    }

    fn success(&self) -> bool {
        self.distance() <= SUCCESS_DISTANCE
    }

    fn observed(&self) -> Vec<ColliderHandle> {
        vec![self.ball.expect("reset before use")]
    }

    fn colour(&self, _: ColliderHandle, _: &Hit) -> [f64; 3] {
        [0.85, 0.15, 0.1]
    }

    fn as_any(&self) -> &dyn Any {
        self
    }
}
