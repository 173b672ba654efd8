//! `fling_garment`: a T-shirt (about 1000 particles) crumpled at reset — lifted by
//! a random point 45 cm above the table, let go and left to settle — with air drag
//! on every triangle. Two arms take it by the shoulders, lift it, fling it forward
//! and back and lay it down. Success: normalised coverage, the area of its top-down
//! silhouette over its flat area, at least [`SUCCESS_COVERAGE`]. Progress: the
//! coverage's way from its crumpled value to the threshold.
//!
//! The shirt shows its shoulder seams: the triangles whose corners all lie within
//! [`SEAM_RADIUS`] of a shoulder (at rest) are coloured, the left [`SEAM_COLOURS`]`[0]` and the right `[1]`,
//! on both faces, as a real shirt's seams and collar show a camera where to take it.
//! The expert takes each shoulder at the topmost particle of its seam, so what it
//! grasps lies in the cloud every method reads (`bench demos --grasps`).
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
/// How far from a shoulder landmark (at rest) its seam reaches: the expert grasps
/// within it (m).
pub const SEAM_RADIUS: f64 = 0.03;
/// The seams' colours, left shoulder then right (arm 0 takes the left, arm 1 the right).
pub const SEAM_COLOURS: [[f64; 3]; 2] = [[0.15, 0.25, 0.75], [0.15, 0.6, 0.3]];
/// The shirt's outside and inside.
const FRONT: [f64; 3] = [0.85, 0.3, 0.25];
const BACK: [f64; 3] = [0.95, 0.85, 0.8];

pub struct FlingGarment {
    spec: TaskSpec,
    pub garment: Garment,
    scene: Option<GarmentScene>,
    flat_area: f64,
    crumpled: f64,
    /// Per triangle, the shoulder whose seam it belongs to (0 left, 1 right).
    seams: Vec<Option<usize>>,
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
        Self { spec, garment: t_shirt(), scene: None, flat_area: 1.0, crumpled: 0.0, seams: Vec::new() }
    }

    pub fn scene(&self) -> &GarmentScene {
        self.scene.as_ref().expect("reset before use")
    }

    pub fn cloth(&self) -> &Cloth {
        &self.scene().cloth
    }

    /// The shoulders' landmarks in the flat shirt, arm 0's (the left) first.
    pub fn shoulders(&self) -> [Vector2<f64>; 2] {
        [self.garment.left_shoulder, self.garment.right_shoulder]
    }

    /// The particle of shoulder `k`'s seam (within [`SEAM_RADIUS`] of it at rest)
    /// highest in the pile as the cloth lies now, which no other layer covers: where
    /// the expert takes that shoulder.
    pub fn seam_top(&self, k: usize) -> usize {
        let (cloth, landmark) = (self.cloth(), self.shoulders()[k]);
        (0..cloth.len())
            .filter(|&i| (cloth.mesh.rest[i] - landmark).norm() <= SEAM_RADIUS)
            .max_by(|&a, &b| cloth.x[a].z.total_cmp(&cloth.x[b].z))
            .unwrap_or_else(|| cloth.mesh.nearest(landmark))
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
        let shoulders = self.shoulders();
        self.seams = mesh
            .triangles
            .iter()
            .map(|t| {
                let near = |s: Vector2<f64>| t.iter().all(|&k| (mesh.rest[k as usize] - s).norm() <= SEAM_RADIUS);
                shoulders.iter().position(|&s| near(s))
            })
            .collect();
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
        let scene = self.scene();
        match crate::garment::ClothView::triangle(&scene.cloth, hit).and_then(|t| self.seams[t]) {
            Some(shoulder) => SEAM_COLOURS[shoulder],
            None => scene.colour(hit, FRONT, BACK),
        }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::registry::TaskName;
    use crate::{Episode, Setting};

    /// The seams are part of the cloud, where the seams are: each shoulder's colour is
    /// seen in the reset's capture, every point of it within a centimetre of a
    /// triangle of that seam as the pile lies (so each hit is coloured by the triangle
    /// it landed on), and most of the shirt shows its plain faces.
    #[test]
    fn the_cloud_shows_both_shoulder_seams_where_they_lie() {
        let task: TaskName = NAME.parse().unwrap();
        let mut episode = Episode::new(task.make(), Setting::T, 11);
        let cloud = episode.observe().cloud;
        let fling = episode.task.as_any().downcast_ref::<FlingGarment>().unwrap();
        let cloth = fling.cloth();
        let world = fling.world();
        for (shoulder, colour) in SEAM_COLOURS.iter().enumerate() {
            let centres: Vec<Vector3<f64>> = (0..cloth.mesh.triangles.len())
                .filter(|&t| fling.seams[t] == Some(shoulder))
                .map(|t| {
                    cloth.mesh.triangles[t].iter().map(|&k| cloth.x[k as usize].map(|c| c as f64)).sum::<Vector3<f64>>()
                        / 3.0
                })
                .collect();
            let seam: Vec<_> =
                cloud.iter().filter(|p| (0..3).all(|c| (p[3 + c] - colour[c] as f32).abs() < 1e-3)).collect();
            assert!(!seam.is_empty(), "no point of seam {shoulder} in the cloud");
            for p in seam {
                let at =
                    world.frame.inverse_transform_point(&nalgebra::Point3::new(p[0] as f64, p[1] as f64, p[2] as f64));
                let near = centres.iter().map(|c| (at.coords - c).norm()).fold(f64::INFINITY, f64::min);
                assert!(near < 0.01, "a point of seam {shoulder}'s colour lies {near:.3} m from the seam");
            }
        }
        let plain =
            cloud.iter().filter(|p| (p[3] - FRONT[0] as f32).abs() < 1e-3 || (p[3] - BACK[0] as f32).abs() < 1e-3);
        assert!(plain.count() > cloud.len() / 2, "the seams are a small part of the shirt");
    }
}
