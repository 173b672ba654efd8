//! `fling_garment`: a T-shirt (about 1000 particles) wrinkled at reset, as the
//! paper's wrinkled dress — laid flat, then folded over itself three times, each time
//! by a random flap of the body or a sleeve (never by a shoulder) — with air drag on
//! every triangle. Two arms take it by the shoulders, lift it, fling it forward and
//! back and lay it down. Success: normalised coverage, the area of its top-down
//! silhouette over its flat area, at least [`SUCCESS_COVERAGE`]. Progress: the
//! coverage's way from its wrinkled value to the threshold.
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
/// Calibrated on the expert and `still` alone (`bench calibrate --task fling_garment
/// --episodes 60 --seed 3 --share 0.95`: 60 T episodes each, run past any success):
/// the expert's best coverage has its 5th percentile at 0.722 (median 0.859), the
/// wrinkled shirt under `still` reaches at most 0.706 (median 0.492); the threshold is
/// the former rounded down, which 97% of the expert's episodes pass and none of still's.
pub const SUCCESS_COVERAGE: f64 = 0.72;
pub const STEP_LIMIT: usize = 100;
/// Folds that wrinkle the shirt at reset: each takes it by a random particle and
/// lays that point down across the shirt, towards its centroid and
/// [`FOLD_REACH`] of the way there.
pub const RESET_FOLDS: usize = 3;
/// The share of the way to the centroid a fold carries its particle: drawn uniformly.
pub const FOLD_REACH: (f64, f64) = (0.8, 1.4);
/// A fold takes a particle at least this far (m) from the centroid in the plane, so
/// that it lays a flap of the shirt over the rest rather than tugging at its middle.
pub const FOLD_FROM: f64 = 0.1;
/// Nor a particle within this distance (m, at rest) of either shoulder: the folds
/// take the shirt by its body and sleeves, never by the points the expert grasps.
pub const FOLD_CLEAR_OF_SHOULDERS: f64 = 0.1;
/// Arm limits for flinging: 1.2 m/s, 4 rad/s.
pub const LIMITS: SpeedLimits = SpeedLimits { linear: 1.2, angular: 4.0 };

pub struct FlingGarment {
    spec: TaskSpec,
    pub garment: Garment,
    scene: Option<GarmentScene>,
    /// The in-plane placement of the flat shirt before the folds: offset and yaw.
    pub placement: (Vector2<f64>, f64),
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
        Self { spec, garment: t_shirt(), scene: None, placement: (Vector2::zeros(), 0.0), flat_area: 1.0, crumpled: 0.0 }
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

    /// Local state: the flat shirt within 3 cm of the origin at a yaw within 10°,
    /// wrinkled by [`RESET_FOLDS`] folds ([`FOLD_REACH`]), then settled for a second.
    fn reset(&mut self, frame: Pose, scene: &mut ChaCha8Rng) {
        let placement = (
            Vector2::new(scene.gen_range(-0.03..0.03), scene.gen_range(-0.03..0.03)),
            scene.gen_range(-10f64..10.0).to_radians(),
        );
        let params = ClothParams::default();
        let mesh = self.garment.mesh(DEFAULT_PARTICLES);
        self.placement = placement;
        let flat: Vec<Vector2<f64>> = mesh.rest.iter().map(|p| place(&placement, *p, 0.0).xy()).collect();
        self.flat_area = silhouette_area(&silhouette(&flat, &mesh.triangles));
        let cloth = Cloth::new(mesh, params, |p| place(&placement, p, params.thickness));
        let down = frame_from_zx(&-Vector3::z(), &Vector3::x());
        let hold = pose(Vector3::new(0.25, -0.3, 0.3), down);
        let away = pose(Vector3::new(-0.25, -0.3, 0.3), down);
        // Arm 0 folds, from above the shirt's middle; both then go to their start poses.
        let mut s = GarmentScene::new(frame, self.spec.world, cloth, &[pose(Vector3::z() * 0.15, down), hold], LIMITS);
        let hold = s.world.to_world(&hold);
        let go = |s: &mut GarmentScene, at: Vector3<f64>, grip: f64, steps: usize| {
            let c = [ArmCommand { target: s.world.to_world(&pose(at, down)), gripper: grip }, ArmCommand {
                target: hold,
                gripper: 0.0,
            }];
            for _ in 0..steps {
                s.setup_step(&c);
            }
        };
        let at = |s: &GarmentScene, i: usize| {
            let p = s.cloth.x[i];
            Vector3::new(p.x as f64, p.y as f64, p.z as f64)
        };
        for _ in 0..RESET_FOLDS {
            let n = s.cloth.len();
            let centre = (0..n).map(|i| at(&s, i)).sum::<Vector3<f64>>() / n as f64;
            let pick = loop {
                let i = scene.gen_range(0..n);
                let rest = s.cloth.mesh.rest[i];
                let clear = [self.garment.left_shoulder, self.garment.right_shoulder]
                    .iter()
                    .all(|sh| (rest - sh).norm() >= FOLD_CLEAR_OF_SHOULDERS);
                if clear && (at(&s, i) - centre).xy().norm() >= FOLD_FROM {
                    break i;
                }
            };
            let reach = scene.gen_range(FOLD_REACH.0..FOLD_REACH.1);
            let from = at(&s, pick);
            let to = from + (centre - from) * reach;
            let to = Vector3::new(to.x, to.y, 0.02);
            go(&mut s, from + Vector3::z() * 0.06, 0.0, 4);
            // Where the particle is now: the cloth may still be settling from the last fold.
            let from = at(&s, pick);
            let from = Vector3::new(from.x, from.y, from.z.max(0.004));
            go(&mut s, from, 0.0, 1);
            go(&mut s, from, 1.0, 1);
            go(&mut s, 0.5 * (from + to) + Vector3::z() * 0.12, 1.0, 3);
            go(&mut s, to, 1.0, 3);
            go(&mut s, to, 0.0, 1);
            go(&mut s, to + Vector3::z() * 0.15, 0.0, 2);
        }
        go(&mut s, away.translation.vector, 0.0, 10);
        s.settle(1.0);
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

#[cfg(test)]
mod tests {
    use super::*;
    use sim::seeds::{Purpose, stream};

    /// The wrinkled reset lies below the threshold (progress 0), and the
    /// same seed wrinkles the shirt the same way, particle for particle.
    #[test]
    fn the_wrinkled_reset_is_below_the_threshold_and_reproducible() {
        let reset = |seed: u64| {
            let mut task = FlingGarment::new();
            task.reset(Pose::identity(), &mut stream(seed, Purpose::Scene));
            task
        };
        let (task, again) = (reset(1), reset(1));
        let coverage = task.coverage();
        assert!(coverage < SUCCESS_COVERAGE, "coverage {coverage:.3} at reset");
        assert_eq!(task.progress(), 0.0);
        assert_eq!(task.cloth().x, again.cloth().x);
    }
}
