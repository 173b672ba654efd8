//! `fold_garment`: a long-sleeved shirt (about 1000 particles) on the table,
//! placed with a small random offset and yaw and randomly deformed at reset; two
//! arms fold both sleeves onto the body, then lift the hem up to the underarm
//! line. Success: the intersection over union of the shirt's top-down silhouette
//! (task frame) with the ideal folded silhouette — the rest mesh folded exactly
//! along those lines, placed as the shirt was — is at least [`SUCCESS_IOU`].
//! Progress: the IoU's way from its value for the flat shirt to the threshold.
//!
//! Task frame: the table is z = 0; the shirt's collar points along +y.

use crate::common::{frame_from_zx, pose};
use crate::garment::{
    DEFAULT_PARTICLES, Garment, GarmentScene, long_sleeved_shirt, place, silhouette, silhouette_iou, top_down,
};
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

pub const NAME: &str = "fold_garment";
pub const SUCCESS_IOU: f64 = 0.7;
pub const STEP_LIMIT: usize = 150;
/// Arm limits for cloth handling: 0.5 m/s, 3 rad/s.
pub const LIMITS: SpeedLimits = SpeedLimits { linear: 0.5, angular: 3.0 };

pub struct FoldGarment {
    spec: TaskSpec,
    pub garment: Garment,
    scene: Option<GarmentScene>,
    /// The in-plane placement of the shirt: offset and yaw.
    pub placement: (Vector2<f64>, f64),
    ideal: Vec<bool>,
    flat_iou: f64,
}

impl Default for FoldGarment {
    fn default() -> Self {
        Self::new()
    }
}

/// The rest point folded as the ideal fold does: sleeves across the shoulder
/// lines, then everything below the fold line up across it.
pub fn folded(g: &Garment, p: Vector2<f64>) -> Vector2<f64> {
    let mut q = p;
    if q.x.abs() > g.half_width {
        q.x = q.x.signum() * (2.0 * g.half_width - q.x.abs());
    }
    let fold = 0.5 * (g.hem + g.underarm);
    if q.y < fold {
        q.y = 2.0 * fold - q.y;
    }
    q
}

/// The folds, in order.
pub const FOLDS: usize = 2;

/// The rest points each fold takes the shirt by, (left arm's, right arm's): the
/// cuffs, laid across the shoulder lines; then the hem's corners, 1 cm in, laid on
/// the underarm line. [`folded`] maps each to where the ideal fold lays it.
pub fn grasp_points(g: &Garment) -> [(Vector2<f64>, Vector2<f64>); FOLDS] {
    [
        (g.left_cuff, g.right_cuff),
        (Vector2::new(-g.half_width + 0.01, g.hem + 0.01), Vector2::new(g.half_width - 0.01, g.hem + 0.01)),
    ]
}

impl FoldGarment {
    pub fn new() -> Self {
        let spec = TaskSpec {
            name: NAME,
            arms: 2,
            step_limit: STEP_LIMIT,
            cloud_points: 1024,
            success_threshold: SUCCESS_IOU,
            success_metric: "top-down silhouette IoU with the ideal fold",
            cameras: default_rig(160.0, 200),
            world: sim::world::WorldConfig::default(),
        };
        Self {
            spec,
            garment: long_sleeved_shirt(),
            scene: None,
            placement: (Vector2::zeros(), 0.0),
            ideal: Vec::new(),
            flat_iou: 0.0,
        }
    }

    pub fn scene(&self) -> &GarmentScene {
        self.scene.as_ref().expect("reset before use")
    }

    pub fn cloth(&self) -> &Cloth {
        &self.scene().cloth
    }

    /// Where a rest-plane point of the shirt lies on the table (task frame, z = 0).
    pub fn on_table(&self, p: Vector2<f64>) -> Vector3<f64> {
        place(&self.placement, p, 0.0)
    }

    pub fn iou(&self) -> f64 {
        let c = self.cloth();
        silhouette_iou(&silhouette(&top_down(c), &c.mesh.triangles), &self.ideal)
    }
}

impl Task for FoldGarment {
    fn spec(&self) -> &TaskSpec {
        &self.spec
    }

    /// Local state: offset within 2 cm, yaw within 10°, then three random bumps
    /// (up to 3 cm high, 5 cm wide, shifting the cloth up to 1 cm in the plane),
    /// settled for half a second.
    fn reset(&mut self, frame: Pose, scene: &mut ChaCha8Rng) {
        let g = &self.garment;
        let placement = (
            Vector2::new(scene.gen_range(-0.02..0.02), scene.gen_range(-0.02..0.02)),
            scene.gen_range(-10f64..10.0).to_radians(),
        );
        let params = ClothParams::default();
        let mesh = g.mesh(DEFAULT_PARTICLES);
        let bumps: Vec<(Vector2<f64>, f64, Vector2<f64>)> = (0..3)
            .map(|_| {
                let at = mesh.rest[scene.gen_range(0..mesh.rest.len())];
                (
                    at,
                    scene.gen_range(0.0..0.03),
                    Vector2::new(scene.gen_range(-0.01..0.01), scene.gen_range(-0.01..0.01)),
                )
            })
            .collect();
        let cloth = Cloth::new(mesh, params, |p| {
            let (mut shift, mut lift) = (Vector2::zeros(), 0.0);
            for (at, h, s) in &bumps {
                let w = (-(p - at).norm_squared() / (2.0 * 0.05f64.powi(2))).exp();
                lift += h * w;
                shift += s * w;
            }
            place(&placement, p + shift, params.thickness + lift)
        });
        let down = frame_from_zx(&-Vector3::z(), &Vector3::x());
        let arms = [pose(Vector3::new(-0.25, 0.0, 0.25), down), pose(Vector3::new(0.25, 0.0, 0.25), down)];
        let mut s = GarmentScene::new(frame, self.spec.world, cloth, &arms, LIMITS);
        s.settle(0.5);
        let rest = &s.cloth.mesh.rest;
        let ideal_points: Vec<Vector2<f64>> = rest.iter().map(|p| place(&placement, folded(g, *p), 0.0).xy()).collect();
        let flat_points: Vec<Vector2<f64>> = rest.iter().map(|p| place(&placement, *p, 0.0).xy()).collect();
        self.ideal = silhouette(&ideal_points, &s.cloth.mesh.triangles);
        self.flat_iou = silhouette_iou(&silhouette(&flat_points, &s.cloth.mesh.triangles), &self.ideal);
        self.placement = placement;
        self.scene = Some(s);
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
        ((self.iou() - self.flat_iou) / (SUCCESS_IOU - self.flat_iou)).clamp(0.0, 1.0)
    }

    fn success(&self) -> bool {
        self.iou() >= SUCCESS_IOU
    }

    fn observed(&self) -> Vec<ColliderHandle> {
        self.scene().observed()
    }

    fn colour(&self, _: ColliderHandle, hit: &Hit) -> [f64; 3] {
        self.scene().colour(hit, [0.2, 0.45, 0.85], [0.9, 0.9, 0.95])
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
