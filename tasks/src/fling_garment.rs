//! `fling_garment`: a T-shirt (about 1000 particles) crumpled at reset — lifted by
//! a random point 45 cm above the table, let go and left to settle — with air drag
//! on every triangle. Two arms take it by the shoulders, lift it, fling it forward
//! and back and lay it down. Success: normalised coverage, the area of its top-down
//! silhouette over its flat area, at least [`SUCCESS_COVERAGE`]. Progress: the
//! coverage's way from its crumpled value to the threshold.
//!
//! Task frame: the table is z = 0.

use crate::common::{frame_from_zx, pose};
use crate::garment::{DEFAULT_PARTICLES, Garment, GarmentScene, place, silhouette, silhouette_area, t_shirt, top_down};
use crate::task::{Task, TaskSpec, default_rig};
use nalgebra::{Vector2, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use sim::camera::Hit;
use sim::cloth::{Cloth, ClothParams};
use sim::rapier3d::prelude::ColliderHandle;
use sim::se3::Pose;
use sim::world::{ArmCommand, SimFailure, SpeedLimits, World};
use std::any::Any;

pub const NAME: &str = "fling_garment";
/// Calibrated on 60 episodes per controller (evaluation base seed 3, T; `bench
/// calibrate --task fling_garment --episodes 60 --seed 3`): the expert's best coverage
/// fell below 0.6 in 3 (5th percentile 0.590, median 0.800), the crumpled shirt under
/// `still` never reached it (at most 0.560, 95th percentile 0.412).
pub const SUCCESS_COVERAGE: f64 = 0.6;
pub const STEP_LIMIT: usize = 100;
/// Arm limits for flinging: 1.2 m/s, 4 rad/s.
pub const LIMITS: SpeedLimits = SpeedLimits { linear: 1.2, angular: 4.0 };

pub struct FlingGarment {
    spec: TaskSpec,
    pub garment: Garment,
    scene: Option<GarmentScene>,
    flat_area: f64,
    crumpled: f64,
}

impl Default for FlingGarment {
    fn default() -> Self {
        Self::new()
    }
}

impl FlingGarment {
    pub fn new() -> Self {
        let spec = TaskSpec {
            name: NAME,
            arms: 2,
            step_limit: STEP_LIMIT,
            cloud_points: 1024,
            success_threshold: SUCCESS_COVERAGE,
            success_metric: "normalised coverage (top-down area / flat area)",
            cameras: default_rig(160.0, 200),
            world: sim::world::WorldConfig::default(),
        };
        Self { spec, garment: t_shirt(), scene: None, flat_area: 1.0, crumpled: 0.0 }
    }

    pub fn scene(&self) -> &GarmentScene {
        self.scene.as_ref().expect("reset before use")
    }

    pub fn cloth(&self) -> &Cloth {
        &self.scene().cloth
    }

    pub fn coverage(&self) -> f64 {
        let c = self.cloth();
        silhouette_area(&silhouette(&top_down(c), &c.mesh.triangles)) / self.flat_area
    }
}

impl Task for FlingGarment {
    fn spec(&self) -> &TaskSpec {
        &self.spec
    }

    /// Local state: the flat shirt within 3 cm of the origin at a yaw within 30°,
    /// picked up by a random particle to 45 cm (clear of the table) over 1 s, let
    /// go, settled for 1.5 s.
    fn reset(&mut self, frame: Pose, scene: &mut ChaCha8Rng) {
        let placement = (
            Vector2::new(scene.gen_range(-0.03..0.03), scene.gen_range(-0.03..0.03)),
            scene.gen_range(-30f64..30.0).to_radians(),
        );
        let params = ClothParams::default();
        let mesh = self.garment.mesh(DEFAULT_PARTICLES);
        let flat: Vec<Vector2<f64>> = mesh.rest.iter().map(|p| place(&placement, *p, 0.0).xy()).collect();
        self.flat_area = silhouette_area(&silhouette(&flat, &mesh.triangles));
        let lift_at = scene.gen_range(0..mesh.rest.len());
        let cloth = Cloth::new(mesh, params, |p| place(&placement, p, params.thickness));
        let down = frame_from_zx(&-Vector3::z(), &Vector3::x());
        let start = cloth.x[lift_at];
        let start = Vector3::new(start.x as f64, start.y as f64, 0.004);
        // Arm 0 does the crumpling; both then go to their start poses.
        let arms = [pose(start, down), pose(Vector3::new(0.25, -0.3, 0.3), down)];
        let mut s = GarmentScene::new(frame, self.spec.world, cloth, &arms, LIMITS);
        let lifted = pose(start + Vector3::new(scene.gen_range(-0.05..0.05), scene.gen_range(-0.05..0.05), 0.45), down);
        let hold1 = s.world.to_world(&arms[1]);
        let cmd = |target: &Pose, g: f64, s: &GarmentScene| {
            [ArmCommand { target: s.world.to_world(target), gripper: g }, ArmCommand { target: hold1, gripper: 0.0 }]
        };
        let away = pose(Vector3::new(-0.25, -0.3, 0.3), down);
        let script = std::iter::once((arms[0], 1.0))
            .chain(std::iter::repeat_n((lifted, 1.0), 12))
            .chain(std::iter::once((lifted, 0.0)))
            .chain(std::iter::repeat_n((away, 0.0), 15));
        for (target, grip) in script {
            let c = cmd(&target, grip, &s);
            s.setup_step(&c);
        }
        self.scene = Some(s);
        self.crumpled = self.coverage();
    }

    fn world(&self) -> &World {
        &self.scene().world
    }

    fn world_mut(&mut self) -> &mut World {
        &mut self.scene.as_mut().expect("reset before use").world
    }

    fn step(&mut self, commands: &[ArmCommand]) -> Result<(), SimFailure> {
        self.scene.as_mut().expect("reset before use").step(commands)
    }

    fn progress(&self) -> f64 {
        ((self.coverage() - self.crumpled) / (SUCCESS_COVERAGE - self.crumpled)).clamp(0.0, 1.0)
    }

    fn success(&self) -> bool {
        self.coverage() >= SUCCESS_COVERAGE
    }

    fn observed(&self) -> Vec<ColliderHandle> {
        self.scene().observed()
    }

    fn colour(&self, _: ColliderHandle, hit: &Hit) -> [f64; 3] {
        self.scene().colour(hit, [0.85, 0.3, 0.25], [0.95, 0.85, 0.8])
    }

    fn prepare_observation(&mut self) {
        self.scene.as_mut().expect("reset before use").refresh_view();
    }

    fn cloth(&self) -> Option<&Cloth> {
        Some(self.cloth())
    }

    fn as_any(&self) -> &dyn Any {
        self
    }
}
