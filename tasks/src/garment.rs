//! Garments generated from outlines, and what the cloth tasks share: the cloth
//! seen by the cameras, pickers driven by the arms' grippers, top-down
//! silhouettes.
//!
//! Outlines are in metres in the garment's plane: x across the chest, y from the
//! hem up to the collar. A garment is triangulated on a square grid whose spacing
//! is chosen for a requested particle count (about 1000 by default).

use nalgebra::{Vector2, Vector3};
use sim::camera::Hit;
use sim::cloth::{Cloth, ClothMesh};
use sim::rapier3d::prelude::{ColliderBuilder, ColliderHandle, SharedShape};
use sim::se3::Pose;
use sim::world::World;

/// Particles a garment aims for by default.
pub const DEFAULT_PARTICLES: usize = 1000;

/// Named points of a garment's outline, in its plane.
#[derive(Debug, Clone, PartialEq)]
pub struct Garment {
    pub name: &'static str,
    pub outline: Vec<Vector2<f64>>,
    /// Half the body's width; the sleeves start at x = ±`half_width`.
    pub half_width: f64,
    pub hem: f64,
    pub underarm: f64,
    pub left_cuff: Vector2<f64>,
    pub right_cuff: Vector2<f64>,
    pub left_shoulder: Vector2<f64>,
    pub right_shoulder: Vector2<f64>,
}

fn v(x: f64, y: f64) -> Vector2<f64> {
    Vector2::new(x, y)
}

/// A long-sleeved shirt, sleeves straight out (T-pose): 80 cm across, 40 cm long.
pub fn long_sleeved_shirt() -> Garment {
    let right =
        [v(0.15, -0.2), v(0.15, 0.08), v(0.40, 0.09), v(0.40, 0.17), v(0.13, 0.20), v(0.05, 0.20), v(0.0, 0.17)];
    Garment {
        name: "long-sleeved shirt",
        outline: mirrored(&right),
        half_width: 0.15,
        hem: -0.2,
        underarm: 0.08,
        left_cuff: v(-0.395, 0.13),
        right_cuff: v(0.395, 0.13),
        left_shoulder: v(-0.12, 0.195),
        right_shoulder: v(0.12, 0.195),
    }
}

/// A T-shirt with short sleeves: 54 cm across, 42 cm long.
pub fn t_shirt() -> Garment {
    let right =
        [v(0.14, -0.22), v(0.14, 0.06), v(0.24, 0.04), v(0.27, 0.13), v(0.12, 0.20), v(0.05, 0.20), v(0.0, 0.17)];
    Garment {
        name: "T-shirt",
        outline: mirrored(&right),
        half_width: 0.14,
        hem: -0.22,
        underarm: 0.06,
        left_cuff: v(-0.25, 0.09),
        right_cuff: v(0.25, 0.09),
        left_shoulder: v(-0.11, 0.195),
        right_shoulder: v(0.11, 0.195),
    }
}

/// The right half (hem to collar) mirrored into a whole counter-clockwise outline.
fn mirrored(right: &[Vector2<f64>]) -> Vec<Vector2<f64>> {
    let mut out = right.to_vec();
    out.extend(right.iter().rev().filter(|p| p.x != 0.0).map(|p| v(-p.x, p.y)));
    out
}

impl Garment {
    /// The mesh at the grid spacing that gives about `particles` particles.
    pub fn mesh(&self, particles: usize) -> ClothMesh {
        let coarse = ClothMesh::from_outline(&self.outline, 0.02);
        let spacing = (coarse.area() / particles as f64).sqrt();
        ClothMesh::from_outline(&self.outline, spacing)
    }
}

/// Occupancy of a top-down raster (task xy), `CELL` metres a side, over ±`HALF`.
pub const SILHOUETTE_CELL: f64 = 0.005;
pub const SILHOUETTE_HALF: f64 = 0.6;
const SIDE: usize = (2.0 * SILHOUETTE_HALF / SILHOUETTE_CELL) as usize;

/// The top-down silhouette of triangles (xy of task coordinates).
pub fn silhouette(points: &[Vector2<f64>], triangles: &[[u32; 3]]) -> Vec<bool> {
    let mut grid = vec![false; SIDE * SIDE];
    let cell = |x: f64| ((x + SILHOUETTE_HALF) / SILHOUETTE_CELL).floor();
    for t in triangles {
        let [a, b, c] = t.map(|k| points[k as usize]);
        let area = (b - a).perp(&(c - a));
        if area.abs() < 1e-12 {
            continue;
        }
        let (lo, hi) = (a.inf(&b).inf(&c), a.sup(&b).sup(&c));
        let (i0, i1) = (cell(lo.x).max(0.0) as usize, (cell(hi.x) as usize).min(SIDE - 1));
        let (j0, j1) = (cell(lo.y).max(0.0) as usize, (cell(hi.y) as usize).min(SIDE - 1));
        for i in i0..=i1 {
            for j in j0..=j1 {
                let p = v(
                    (i as f64 + 0.5) * SILHOUETTE_CELL - SILHOUETTE_HALF,
                    (j as f64 + 0.5) * SILHOUETTE_CELL - SILHOUETTE_HALF,
                );
                let s = |u: Vector2<f64>, w: Vector2<f64>| (w - u).perp(&(p - u)) * area.signum() >= 0.0;
                if s(a, b) && s(b, c) && s(c, a) {
                    grid[i * SIDE + j] = true;
                }
            }
        }
    }
    grid
}

/// Area of a silhouette (m²).
pub fn silhouette_area(s: &[bool]) -> f64 {
    s.iter().filter(|&&x| x).count() as f64 * SILHOUETTE_CELL * SILHOUETTE_CELL
}

/// Intersection over union of two silhouettes.
pub fn silhouette_iou(a: &[bool], b: &[bool]) -> f64 {
    let inter = a.iter().zip(b).filter(|(x, y)| **x && **y).count();
    let union = a.iter().zip(b).filter(|(x, y)| **x || **y).count();
    if union == 0 { 0.0 } else { inter as f64 / union as f64 }
}

/// The cloth as the world and the cameras see it: a sensor collider on a fixed
/// body whose triangle mesh is refreshed before each observation.
pub struct ClothView {
    pub collider: ColliderHandle,
}

impl ClothView {
    pub fn new(world: &mut World, cloth: &Cloth) -> Self {
        let body = world.add_fixed_body(&Pose::identity());
        let mesh = cloth.trimesh().expect("a garment mesh is valid");
        let collider =
            world.add_collider(body, &Pose::identity(), ColliderBuilder::new(SharedShape::new(mesh)).sensor(true));
        Self { collider }
    }

    /// Replaces the collider's mesh by the cloth's current one.
    pub fn refresh(&self, world: &mut World, cloth: &Cloth) {
        if let Some(mesh) = cloth.trimesh() {
            world.physics.colliders[self.collider].set_shape(SharedShape::new(mesh));
        }
    }

    /// The cloth triangle a hit landed on: the ray cast's sub-shape (parry reports the
    /// triangle's own feature, front or back face, in `feature`).
    pub fn triangle(cloth: &Cloth, hit: &Hit) -> Option<usize> {
        let t = hit.subshape as usize;
        (t < cloth.mesh.triangles.len()).then_some(t)
    }

    /// Front (the garment's outside, triangles counter-clockwise seen from +z at
    /// rest) or back colour of a hit on the cloth.
    pub fn colour(&self, world: &World, cloth: &Cloth, hit: &Hit, front: [f64; 3], back: [f64; 3]) -> [f64; 3] {
        let Some(f) = Self::triangle(cloth, hit) else { return front };
        let t = cloth.mesh.triangles[f].map(|k| cloth.x[k as usize].map(|c| c as f64));
        let normal = (t[1] - t[0]).cross(&(t[2] - t[0]));
        let ray = world.frame.inverse_transform_vector(&hit.ray_dir);
        if normal.dot(&ray) < 0.0 { front } else { back }
    }
}

/// The rest-plane point of a cloth particle mapped by an in-plane placement.
pub fn place(placement: &(Vector2<f64>, f64), p: Vector2<f64>, z: f64) -> Vector3<f64> {
    let (s, c) = placement.1.sin_cos();
    Vector3::new(placement.0.x + c * p.x - s * p.y, placement.0.y + s * p.x + c * p.y, z)
}

/// Particle positions projected on the task's xy plane.
pub fn top_down(cloth: &Cloth) -> Vec<Vector2<f64>> {
    cloth.x.iter().map(|p| v(p.x as f64, p.y as f64)).collect()
}

/// What both cloth tasks hold: the world (two arms, no rigid objects but the
/// implicit table z = 0), the cloth, its view, and the grippers' last states.
pub struct GarmentScene {
    pub world: World,
    pub cloth: Cloth,
    pub view: ClothView,
    closed: Vec<bool>,
    /// A failure of the simulator while the task set the scene up (settling,
    /// crumpling): kept, and reported by the episode's first step.
    setup_failure: Option<sim::world::SimFailure>,
}

/// Particles within this distance of a closing gripper's origin are picked (m).
pub const PICK_RADIUS: f64 = 0.02;
/// The radius of the ball an arm's gripper stops at the table with (m): the cloth's
/// thickness, so a gripper reaches down to a cloth lying flat (the experts grasp 4 mm up).
pub const FINGERTIP: f64 = 0.002;
/// Half the depth of the table's slab under z = 0 (m).
const TABLE_DEPTH: f64 = 0.05;

impl GarmentScene {
    /// `arms` start at the given task-frame poses.
    pub fn new(
        frame: Pose,
        config: sim::world::WorldConfig,
        cloth: Cloth,
        arms: &[Pose],
        limits: sim::world::SpeedLimits,
    ) -> Self {
        let mut world = World::new(frame, config);
        // The table, for the arms to stop at (the cloth meets its plane z = 0 itself;
        // the cameras see only the cloth).
        world.add_fixed(
            &Pose::translation(0.0, 0.0, -TABLE_DEPTH),
            ColliderBuilder::cuboid(1.0, 1.0, TABLE_DEPTH as f32),
        );
        let none = sim::world::GraspRegion { half_extents: Vector3::zeros(), max_axis_angle: 0.0 };
        for a in arms {
            world.add_arm(a, Some(ColliderBuilder::ball(FINGERTIP as f32)), limits, none);
        }
        let view = ClothView::new(&mut world, &cloth);
        Self { world, cloth, view, closed: vec![false; arms.len()], setup_failure: None }
    }

    /// The arms' poses in the task frame.
    pub fn effectors(&self) -> Vec<Pose> {
        self.world.arms.iter().map(|a| a.local).collect()
    }

    /// A control step while setting the scene up at reset; after a failure it does
    /// nothing, and the failure waits for the episode's first [`step`](Self::step).
    pub fn setup_step(&mut self, commands: &[sim::world::ArmCommand]) {
        if self.setup_failure.is_none() {
            self.setup_failure = self.advance(commands).err();
        }
    }

    /// Simulates `seconds` with the arms still (settling at reset).
    pub fn settle(&mut self, seconds: f64) {
        let steps = (seconds * sim::world::CONTROL_HZ).round() as usize;
        let hold: Vec<_> =
            self.world.arms.iter().map(|a| sim::world::ArmCommand { target: a.pose, gripper: 0.0 }).collect();
        for _ in 0..steps {
            self.setup_step(&hold);
        }
    }

    /// One control step of the episode (see [`advance`](Self::advance)); the first
    /// reports a failure met while setting up.
    pub fn step(&mut self, commands: &[sim::world::ArmCommand]) -> Result<(), sim::world::SimFailure> {
        match self.setup_failure.take() {
            Some(e) => Err(e),
            None => self.advance(commands),
        }
    }

    /// What the cameras see: the cloth's collider.
    pub fn observed(&self) -> Vec<ColliderHandle> {
        vec![self.view.collider]
    }

    /// Brings the cameras' mesh up to date.
    pub fn refresh_view(&mut self) {
        self.view.refresh(&mut self.world, &self.cloth);
    }

    /// The colour of a hit: `front` on the garment's outside, `back` inside.
    pub fn colour(&self, hit: &Hit, front: [f64; 3], back: [f64; 3]) -> [f64; 3] {
        self.view.colour(&self.world, &self.cloth, hit, front, back)
    }

    /// One control step: arms move, grippers that close pick the particles within
    /// [`PICK_RADIUS`] (or nothing), grippers that open release; the cloth runs its
    /// substeps between the world's, and a grip that would overstretch it slips
    /// (`sim::cloth`); both watchdogs run at the end.
    fn advance(&mut self, commands: &[sim::world::ArmCommand]) -> Result<(), sim::world::SimFailure> {
        self.world.begin_control(commands)?;
        for (k, arm) in self.world.arms.iter().enumerate() {
            if arm.closed && !self.closed[k] {
                self.cloth.grab(k, &arm.local, PICK_RADIUS);
            } else if !arm.closed && self.closed[k] {
                self.cloth.release(k);
            }
            self.closed[k] = arm.closed;
        }
        let per_world = (self.cloth.params.substeps / self.world.substeps()).max(1);
        let dt = 1.0 / sim::world::CONTROL_HZ / (per_world * self.world.substeps()) as f64;
        for _ in 0..self.world.substeps() {
            self.world.substep();
            let effectors = self.effectors();
            for _ in 0..per_world {
                for k in self.cloth.substep(dt, &effectors) {
                    self.world.slip(k);
                    self.closed[k] = false;
                }
            }
        }
        self.world.watchdog()?;
        self.cloth.check()?;
        Ok(())
    }

    /// How many particles arm `k` holds.
    pub fn held(&self, k: usize) -> usize {
        self.cloth.pickers.get(k).map_or(0, |p| p.held.len())
    }
}
