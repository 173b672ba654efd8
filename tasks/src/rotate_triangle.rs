//! `rotate_triangle`: a flat equilateral triangular prism on a table, pushed by a
//! point-like anchor (a frictionless 8 mm ball on the end effector). The target is
//! the initial pose moved by a fixed transform of the triangle's own frame — turned
//! by [`TARGET_TURN`] (40°) with its centroid carried by [`TARGET_SHIFT`], where
//! one steady push near a corner of edge 0 takes it — shown in the observation as a
//! blue outline on the table. Success: the intersection over union of the
//! triangle's footprint with the target's is at least [`SUCCESS_IOU`] within
//! [`STEP_LIMIT`] steps. Progress: the IoU's way from its initial value to the
//! threshold.
//!
//! The world solves friction per contact point ([`FrictionModel::Coulomb`]):
//! Rapier's default twist constraint would keep the pushed prism from turning.
//!
//! Task frame: the table's surface is z = 0.

use crate::common::{ARM_LIMITS, frame_from_zx, pose};
use crate::task::{Task, TaskSpec, default_rig};
use nalgebra::{Vector2, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use sim::camera::Hit;
use sim::convert::vec_to_glam;
use sim::rapier3d::prelude::{CoefficientCombineRule, ColliderBuilder, ColliderHandle, FrictionModel, RigidBodyHandle};
use sim::se3::Pose;
use sim::world::{ArmCommand, GraspRegion, SimFailure, World, WorldConfig};
use std::any::Any;
use std::f64::consts::PI;

pub const NAME: &str = "rotate_triangle";
/// 0.85 holds the footprint within about 5° or 4 mm of the target (each alone).
pub const SUCCESS_IOU: f64 = 0.85;
pub const STEP_LIMIT: usize = 100;
/// The target's turn, counter-clockwise seen from above (rad).
pub const TARGET_TURN: f64 = 40.0 * PI / 180.0;
/// The target centroid's offset from the initial one, in the initial triangle's
/// frame (m): where the expert's push of edge 0 near corner 1 carries it while
/// turning it by [`TARGET_TURN`] (measured; the spread over seeds is ±2 mm).
pub const TARGET_SHIFT: [f64; 2] = [0.030, 0.003];
/// Side and thickness of the triangle (m).
pub const SIDE: f64 = 0.12;
pub const THICKNESS: f64 = 0.02;
/// Radius of the pusher ball (m).
pub const PUSHER_RADIUS: f64 = 0.008;
/// The expert's main push (the push the target transform was measured from): its
/// contact this far from edge 0's midpoint toward corner 1 (m), the pusher this far
/// from the edge before it (m), at the prism's mid-plane.
pub const PUSH_LEVER: f64 = 0.4 * SIDE;
pub const PUSH_CLEARANCE: f64 = 0.012;
pub const PUSH_Z: f64 = 0.5 * THICKNESS;

/// The triangle's corners in its own frame (centroid at the origin), counter-clockwise.
pub fn corners() -> [Vector2<f64>; 3] {
    let r = SIDE / 3f64.sqrt();
    [90.0f64, 210.0, 330.0].map(|deg| Vector2::new(r * deg.to_radians().cos(), r * deg.to_radians().sin()))
}

/// A planar pose: centroid and yaw, in the task frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Planar {
    pub centre: Vector2<f64>,
    pub yaw: f64,
}

impl Planar {
    /// The footprint's corners, counter-clockwise.
    pub fn footprint(&self) -> [Vector2<f64>; 3] {
        corners().map(|p| self.centre + self.to_task(&p))
    }

    /// The 3-D pose of the prism resting on the table.
    pub fn pose(&self) -> Pose {
        Pose::new(Vector3::new(self.centre.x, self.centre.y, 0.5 * THICKNESS), Vector3::z() * self.yaw)
    }

    /// A vector of the triangle's own frame, in the task frame.
    pub fn to_task(&self, v: &Vector2<f64>) -> Vector2<f64> {
        let (s, c) = self.yaw.sin_cos();
        Vector2::new(c * v.x - s * v.y, s * v.x + c * v.y)
    }

    /// Edge `k` of the footprint, from corner k to k+1: (midpoint, unit tangent,
    /// inward normal ẑ × tangent).
    pub fn edge(&self, k: usize) -> (Vector2<f64>, Vector2<f64>, Vector2<f64>) {
        let fp = self.footprint();
        let (a, b) = (fp[k], fp[(k + 1) % 3]);
        let t = (b - a).normalize();
        (0.5 * (a + b), t, Vector2::new(-t.y, t.x))
    }

    /// Where the pusher waits before the main push (task frame): [`PUSH_CLEARANCE`]
    /// off edge 0 at its contact [`PUSH_LEVER`] from the midpoint, at [`PUSH_Z`].
    pub fn main_push_start(&self) -> Vector3<f64> {
        let (mid, t, n) = self.edge(0);
        let before = mid + t * PUSH_LEVER - n * (PUSHER_RADIUS + PUSH_CLEARANCE);
        Vector3::new(before.x, before.y, PUSH_Z)
    }

    /// The pose moved by the task's fixed transform of the triangle's frame.
    pub fn target(&self) -> Planar {
        Planar { centre: self.centre + self.to_task(&Vector2::from(TARGET_SHIFT)), yaw: self.yaw + TARGET_TURN }
    }

    /// The planar part of a 3-D pose (yaw about the table normal).
    pub fn of(p: &Pose) -> Planar {
        let x = p.rotation * Vector3::x();
        Planar { centre: p.translation.vector.xy(), yaw: x.y.atan2(x.x) }
    }
}

fn area(poly: &[Vector2<f64>]) -> f64 {
    let n = poly.len();
    0.5 * (0..n).map(|i| poly[i].perp(&poly[(i + 1) % n])).sum::<f64>()
}

/// The intersection of two convex counter-clockwise polygons (Sutherland–Hodgman).
fn clip(subject: &[Vector2<f64>], clipper: &[Vector2<f64>]) -> Vec<Vector2<f64>> {
    let mut out = subject.to_vec();
    for i in 0..clipper.len() {
        let (a, b) = (clipper[i], clipper[(i + 1) % clipper.len()]);
        let inside = |p: &Vector2<f64>| (b - a).perp(&(p - a)) >= 0.0;
        let input = std::mem::take(&mut out);
        for j in 0..input.len() {
            let (p, q) = (input[j], input[(j + 1) % input.len()]);
            let cross = |p: &Vector2<f64>, q: &Vector2<f64>| {
                let (d1, d2) = ((b - a).perp(&(p - a)), (b - a).perp(&(q - a)));
                p + (q - p) * (d1 / (d1 - d2))
            };
            match (inside(&p), inside(&q)) {
                (true, true) => out.push(q),
                (true, false) => out.push(cross(&p, &q)),
                (false, true) => {
                    out.push(cross(&p, &q));
                    out.push(q);
                }
                (false, false) => {}
            }
        }
        if out.is_empty() {
            break;
        }
    }
    out
}

/// Intersection over union of two footprints.
pub fn iou(a: &Planar, b: &Planar) -> f64 {
    let (pa, pb) = (a.footprint(), b.footprint());
    let inter = area(&clip(&pa, &pb)).max(0.0);
    inter / (area(&pa) + area(&pb) - inter)
}

pub struct RotateTriangle {
    spec: TaskSpec,
    world: World,
    triangle: Option<(RigidBodyHandle, ColliderHandle)>,
    outline: Vec<ColliderHandle>,
    target: Planar,
    start_iou: f64,
    /// Where its episodes start the arm (set by the registry).
    start: crate::task::Start,
}

impl Default for RotateTriangle {
    fn default() -> Self {
        Self::new()
    }
}

impl RotateTriangle {
    pub fn new() -> Self {
        let spec = TaskSpec {
            name: NAME,
            arms: 1,
            step_limit: STEP_LIMIT,
            cloud_points: 100,
            success_threshold: SUCCESS_IOU,
            success_metric: "footprint IoU with the target",
            cameras: default_rig(260.0, 160),
            world: WorldConfig { friction: FrictionModel::Coulomb, ..WorldConfig::default() },
        };
        let zero = Planar { centre: Vector2::zeros(), yaw: 0.0 };
        Self {
            start: crate::task::Start::Approach,
            spec,
            world: World::new(Pose::identity(), WorldConfig::default()),
            triangle: None,
            outline: Vec::new(),
            target: zero,
            start_iou: 0.0,
        }
    }

    /// The triangle's planar pose in the task frame.
    pub fn planar(&self) -> Planar {
        Planar::of(&self.world.body_local_pose(self.triangle.expect("reset before use").0))
    }

    pub fn target(&self) -> Planar {
        self.target
    }

    pub fn iou(&self) -> f64 {
        iou(&self.planar(), &self.target)
    }
}

impl Task for RotateTriangle {
    fn spec(&self) -> &TaskSpec {
        &self.spec
    }

    /// Local state: the triangle within 3 cm of the origin at any yaw; the pusher
    /// 10–15 cm above the table within 10 cm of the origin.
    fn reset(&mut self, frame: Pose, scene: &mut ChaCha8Rng) {
        let mut world = World::new(frame, self.spec.world);
        world.add_fixed(&Pose::translation(0.0, 0.0, -0.01), ColliderBuilder::cuboid(0.3, 0.3, 0.01).friction(0.4));
        let start = Planar {
            centre: Vector2::new(scene.gen_range(-0.03..0.03), scene.gen_range(-0.03..0.03)),
            yaw: scene.gen_range(0.0..2.0 * PI / 3.0),
        };
        let half = (0.5 * THICKNESS) as f32;
        let hull: Vec<_> = corners()
            .iter()
            .flat_map(|c| [-half, half].map(|z| vec_to_glam(&Vector3::new(c.x, c.y, z as f64))))
            .collect();
        let collider = ColliderBuilder::convex_hull(&hull).expect("a prism").density(500.0).friction(0.4);
        let triangle = world.add_dynamic("triangle", &start.pose(), collider);
        self.target = start.target();
        // The target's outline: three thin bars along its edges, sensors (no contact).
        let outline_body = world.add_fixed_body(&Pose::identity());
        let fp = self.target.footprint();
        self.outline = (0..3)
            .map(|i| {
                let (a, b) = (fp[i], fp[(i + 1) % 3]);
                let mid = 0.5 * (a + b);
                let dir = b - a;
                let bar = Pose::new(Vector3::new(mid.x, mid.y, 0.001), Vector3::z() * dir.y.atan2(dir.x));
                world.add_collider(
                    outline_body,
                    &bar,
                    ColliderBuilder::cuboid((0.5 * SIDE) as f32, 0.002, 0.001).sensor(true),
                )
            })
            .collect();
        let ee_start = Vector3::new(scene.gen_range(-0.1..0.1), scene.gen_range(-0.1..0.1), scene.gen_range(0.1..0.15));
        // Frictionless against everything (a combined coefficient is the mean by default).
        let pusher = ColliderBuilder::ball(PUSHER_RADIUS as f32)
            .friction(0.0)
            .friction_combine_rule(CoefficientCombineRule::Min);
        let no_grasp = GraspRegion { half_extents: Vector3::zeros(), max_axis_angle: 0.0 };
        world.add_arm(
            &pose(ee_start, frame_from_zx(&-Vector3::z(), &Vector3::x())),
            Some(pusher),
            ARM_LIMITS,
            no_grasp,
        );
        self.world = world;
        self.triangle = Some(triangle);
        self.start_iou = iou(&start, &self.target);
    }

    /// The official environment drives the triangle with no robot, so the paper has
    /// no start for it; this one is where the expert's approach ends: the pusher
    /// at the main push's start ([`Planar::main_push_start`]).
    fn object_start(&self, _rng: &mut ChaCha8Rng) -> Option<Vec<Pose>> {
        Some(vec![pose(self.planar().main_push_start(), frame_from_zx(&-Vector3::z(), &Vector3::x()))])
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
        ((self.iou() - self.start_iou) / (SUCCESS_IOU - self.start_iou)).clamp(0.0, 1.0)
    }

    fn success(&self) -> bool {
        self.iou() >= SUCCESS_IOU
    }

    fn observed(&self) -> Vec<ColliderHandle> {
        let mut v = vec![self.triangle.expect("reset before use").1];
        v.extend(&self.outline);
        v
    }

    fn colour(&self, collider: ColliderHandle, _: &Hit) -> [f64; 3] {
        if self.outline.contains(&collider) { [0.15, 0.35, 0.9] } else { [0.95, 0.55, 0.1] }
    }

    fn as_any(&self) -> &dyn Any {
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn the_target_is_the_fixed_transform_of_the_triangles_frame() {
        let start = Planar { centre: Vector2::new(0.01, -0.02), yaw: 0.5 };
        let shift = Vector2::from(TARGET_SHIFT);
        let target = start.target();
        assert!((target.yaw - start.yaw - TARGET_TURN).abs() < 1e-12);
        // The offset has the shift's length and turns with the start pose's yaw.
        let d = target.centre - start.centre;
        assert!((d.norm() - shift.norm()).abs() < 1e-12);
        assert!((d.y.atan2(d.x) - shift.y.atan2(shift.x) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn an_off_centre_push_turns_the_prism() {
        // Under Rapier's default friction (a twist constraint per contact manifold)
        // this push turned the prism by 1° (23° here), sliding it instead.
        let mut task = RotateTriangle::new();
        task.reset(Pose::identity(), &mut ChaCha8Rng::seed_from_u64(3));
        let start = task.planar();
        let (mid, t, n) = start.edge(0);
        let before = mid + t * (0.4 * SIDE) - n * (PUSHER_RADIUS + 0.01);
        let down = frame_from_zx(&-Vector3::z(), &Vector3::x());
        let at = |p: Vector2<f64>, z: f64| ArmCommand { target: pose(Vector3::new(p.x, p.y, z), down), gripper: 0.0 };
        // Above the contact, down beside edge 0, then 4 cm along its initial normal.
        let path = (0..15)
            .map(|_| at(before, 0.05))
            .chain((0..5).map(|_| at(before, 0.5 * THICKNESS)))
            .chain((1..=20).map(|i| at(before + n * (0.0025 * i as f64), 0.5 * THICKNESS)));
        for command in path {
            task.step(&[command]).unwrap();
        }
        let turned = (task.planar().yaw - start.yaw).to_degrees();
        assert!(turned > 15.0, "turned {turned:.1}°");
    }

    #[test]
    fn a_triangle_pushed_off_the_table_ends_the_episode_as_a_fall_not_a_simulator_failure() {
        use crate::task::{Episode, Outcome};
        let mut episode = Episode::new(Box::new(RotateTriangle::new()), crate::Setting::T, 5);
        let world = episode.task.world_mut();
        let dynamic: Vec<_> = world.physics.bodies.iter().filter(|(_, b)| b.is_dynamic()).map(|(h, _)| h).collect();
        assert_eq!(dynamic.len(), 1, "the triangle");
        // Past the table's edge, 5 cm up: it falls 1.05 m in 0.46 s.
        world.physics.bodies[dynamic[0]].set_translation(sim::rapier3d::math::Vector::new(0.8, 0.0, 0.05), true);
        let hold: Vec<ArmCommand> = world.arms.iter().map(|a| ArmCommand { target: a.pose, gripper: 0.0 }).collect();
        for _ in 0..10 {
            episode.step(&hold);
        }
        assert_eq!((episode.outcome(), episode.steps), (Some(Outcome::Fell("triangle".into())), 5));
    }

    #[test]
    fn iou_closed_forms() {
        let a = Planar { centre: Vector2::zeros(), yaw: 0.3 };
        assert!((iou(&a, &a) - 1.0).abs() < 1e-12);
        // The 120° symmetry: a third of a turn is the same footprint.
        assert!((iou(&a, &Planar { yaw: 0.3 + 2.0 * PI / 3.0, ..a }) - 1.0).abs() < 1e-9);
        // Half a turn of an equilateral triangle about its centroid: the overlap is a
        // regular hexagon of 2/3 the triangle's area, so IoU = (2/3)/(4/3) = 1/2.
        assert!((iou(&a, &Planar { yaw: 0.3 + PI, ..a }) - 0.5).abs() < 1e-9);
        let far = Planar { centre: Vector2::new(1.0, 0.0), yaw: 0.0 };
        assert_eq!(iou(&a, &far), 0.0);
    }
}
