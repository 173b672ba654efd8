//! A triangle-mesh mass-spring cloth, integrated with XPBD ("small steps":
//! many substeps, one constraint pass each, per Macklin et al. 2019).
//!
//! Why XPBD rather than implicit Euler: the springs are stiff (cloth barely
//! stretches) and the control loop wants a fixed, cheap cost per step. XPBD's
//! compliant constraints are unconditionally stable for any stiffness at a given
//! substep, cost one pass over the springs per substep with no linear solve, and
//! with small substeps converge to the implicit solution; stiffness is set as
//! compliance (inverse stiffness), independent of the substep count.
//!
//! - Springs: structural (grid edges), shear (cell diagonals) and bending
//!   (second neighbours along the grid), each with its own compliance.
//! - Damping: a velocity decay per second; aerodynamic drag and lift per triangle
//!   from its velocity relative to still air, so a fling spreads the cloth.
//! - Collisions: the support surface (the task frame's z = 0 plane, exact) and any
//!   rigid shapes given as parry shapes with poses, both with Coulomb friction and
//!   a thickness; positions live in task coordinates, like Rapier's (see `world`).
//! - Self-collision: approximate, particle against particle through a spatial hash
//!   with cell size twice the thickness, skipping rest-neighbours, run once every
//!   `self_collision_every` substeps to keep its cost bounded; it corrects
//!   positions without changing velocities. It is off by default: in a crumpled
//!   pile it fights the bending springs and keeps particles jittering at up to
//!   1 m/s (measured), and neither garment task's metric — a top-down silhouette —
//!   depends on which layer lies above which. `self_collision: true` turns it on.
//! - Pickers pinch: they attach the particle nearest to an end effector, within a
//!   radius (kept at its offset in the effector's frame), and release it; long-range
//!   tethers from every free particle to the nearest held one keep a hanging
//!   garment from stretching near the grip.
//! - Grips slip. Two kinematic grips carried apart would stretch the cloth between
//!   them without bound; a real pinch, held by friction, lets go first. The tethers
//!   pull every free particle toward its own grip, so the stretch of a pull gathers
//!   in the seam between the two grips' regions: the springs whose ends are
//!   tethered to grips of different pickers. When two grips hold the cloth taut
//!   (farther apart than its rest length between them, through the cloth) and a
//!   seam spring passes `slip_stretch` (1.5× its rest length), the grip of the two
//!   that moved away faster in the substep lets go ([`Cloth::substep`] returns it;
//!   both on a tie). A slack cloth never slips: one pass of spring projections
//!   stretches springs, seam or not, 1.4–1.7× for a moment when grips lift a pile
//!   fast (measured on the fling task's reset and expert, whose grips stay at 0.95
//!   of their reach), which no gripper would feel as a pull; the experts' grips
//!   never hold the cloth taut (at most 1.02 of their reach, on the fold).
//! - A watchdog reports what is numerical: a non-finite state or a particle faster
//!   than `max_speed`; nothing is dropped.

use crate::se3::Pose;
use nalgebra::{Point3, Vector2, Vector3};
use rapier3d::parry::shape::Shape;
use std::collections::HashMap;

/// Physical parameters of a cloth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClothParams {
    /// Areal density (kg/m²).
    pub density: f64,
    /// Compliances (m/N) of the three spring families.
    pub stretch_compliance: f64,
    pub shear_compliance: f64,
    pub bend_compliance: f64,
    /// Fraction of velocity lost per second.
    pub damping: f64,
    /// Air density (kg/m³) and the normal drag and tangential drag coefficients.
    pub air_density: f64,
    pub drag: f64,
    pub lift: f64,
    /// Coulomb friction with the support and rigid shapes, and with itself.
    pub friction: f64,
    /// Half the cloth's collision thickness (m).
    pub thickness: f64,
    /// Substeps per control step (10 Hz).
    pub substeps: usize,
    pub self_collision: bool,
    pub self_collision_every: usize,
    /// A grip slips when a seam spring between it and another grip passes this length over rest length.
    pub slip_stretch: f64,
    /// Watchdog limit: particle speed (m/s).
    pub max_speed: f64,
}

impl Default for ClothParams {
    fn default() -> Self {
        Self {
            density: 0.2,
            stretch_compliance: 1e-8,
            shear_compliance: 1e-3,
            bend_compliance: 1.0,
            damping: 0.5,
            air_density: 1.2,
            drag: 1.0,
            lift: 0.2,
            friction: 0.6,
            thickness: 0.002,
            substeps: 80,
            self_collision: false, // see the module comment
            self_collision_every: 4,
            slip_stretch: 1.5,
            max_speed: 30.0,
        }
    }
}

/// A flat mesh in its rest state: particles on a grid in the xy plane.
#[derive(Debug, Clone, PartialEq)]
pub struct ClothMesh {
    /// Rest positions in the garment's plane (m).
    pub rest: Vec<Vector2<f64>>,
    /// Grid coordinates of each particle.
    pub grid: Vec<(i32, i32)>,
    pub triangles: Vec<[u32; 3]>,
    /// Grid spacing (m).
    pub spacing: f64,
    /// The outline the grid was cut from (springs may not cross outside it).
    pub outline: Vec<Vector2<f64>>,
}

impl ClothMesh {
    /// The particles of a regular grid with `spacing` that lie inside `outline`
    /// (a polygon, counter-clockwise or not), triangulated cell by cell.
    pub fn from_outline(outline: &[Vector2<f64>], spacing: f64) -> Self {
        let (mut lo, mut hi) = (Vector2::repeat(f64::MAX), Vector2::repeat(f64::MIN));
        for p in outline {
            lo = lo.inf(p);
            hi = hi.sup(p);
        }
        let (nx, ny) = (((hi.x - lo.x) / spacing).floor() as i32, ((hi.y - lo.y) / spacing).floor() as i32);
        let mut index = HashMap::new();
        let (mut rest, mut grid) = (Vec::new(), Vec::new());
        for j in 0..=ny {
            for i in 0..=nx {
                let p = lo + Vector2::new(i as f64, j as f64) * spacing;
                if point_in_polygon(&p, outline) {
                    index.insert((i, j), rest.len() as u32);
                    rest.push(p);
                    grid.push((i, j));
                }
            }
        }
        let mut triangles = Vec::new();
        for &(i, j) in &grid {
            let at = |di, dj| index.get(&(i + di, j + dj)).copied();
            if let (Some(a), Some(b), Some(c), Some(d)) = (at(0, 0), at(1, 0), at(1, 1), at(0, 1)) {
                triangles.push([a, b, c]);
                triangles.push([a, c, d]);
            } else if let (Some(a), Some(b), Some(c)) = (at(0, 0), at(1, 0), at(1, 1)) {
                triangles.push([a, b, c]);
            } else if let (Some(a), Some(c), Some(d)) = (at(0, 0), at(1, 1), at(0, 1)) {
                triangles.push([a, c, d]);
            }
        }
        Self { rest, grid, triangles, spacing, outline: outline.to_vec() }
    }

    /// The rest area of the mesh (m²).
    pub fn area(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| triangle_area_2d(&self.rest[t[0] as usize], &self.rest[t[1] as usize], &self.rest[t[2] as usize]))
            .sum()
    }

    /// The particle nearest to a rest-plane point.
    pub fn nearest(&self, p: Vector2<f64>) -> usize {
        (0..self.rest.len())
            .min_by(|&a, &b| (self.rest[a] - p).norm_squared().total_cmp(&(self.rest[b] - p).norm_squared()))
            .expect("a mesh has particles")
    }
}

fn triangle_area_2d(a: &Vector2<f64>, b: &Vector2<f64>, c: &Vector2<f64>) -> f64 {
    0.5 * ((b - a).perp(&(c - a))).abs()
}

/// Even-odd rule.
pub fn point_in_polygon(p: &Vector2<f64>, poly: &[Vector2<f64>]) -> bool {
    let mut inside = false;
    for k in 0..poly.len() {
        let (a, b) = (poly[k], poly[(k + 1) % poly.len()]);
        if (a.y > p.y) != (b.y > p.y) && p.x < a.x + (p.y - a.y) / (b.y - a.y) * (b.x - a.x) {
            inside = !inside;
        }
    }
    inside
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Spring {
    i: u32,
    j: u32,
    rest: f32,
    compliance: f32,
}

/// Particles held by one end effector, with their offsets in its frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Picker {
    pub held: Vec<(usize, Vector3<f64>)>,
}

/// Why the cloth watchdog stopped an episode.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ClothFailure {
    #[error("cloth particle {particle} is not finite")]
    NonFinite { particle: usize },
    #[error("cloth particle {particle} moves at {speed:.1} m/s (limit {limit})")]
    TooFast { particle: usize, speed: f64, limit: f64 },
}

/// A rigid shape the cloth collides with, in task coordinates.
pub struct Obstacle {
    pub shape: Box<dyn Shape>,
    pub pose: Pose,
}

pub struct Cloth {
    pub params: ClothParams,
    pub mesh: ClothMesh,
    /// Positions and velocities in task coordinates (m, m/s).
    pub x: Vec<Vector3<f32>>,
    pub v: Vec<Vector3<f32>>,
    inv_mass: Vec<f32>,
    /// Per particle: whether a picker holds it (its inverse mass is then 0).
    pinned: Vec<bool>,
    springs: Vec<Spring>,
    /// Rest-neighbours, excluded from self-collision.
    neighbours: Vec<Vec<u32>>,
    /// Per particle, its structural and shear neighbours with their rest lengths:
    /// the graph that distances through the cloth are measured on.
    rest_graph: Vec<Vec<(u32, f32)>>,
    pub pickers: Vec<Picker>,
    pub obstacles: Vec<Obstacle>,
    /// Long-range attachments: per free particle, the held particle nearest in the
    /// rest state and that rest distance; rebuilt on every grab and release.
    tethers: Vec<(u32, u32, f32)>,
    /// The seam: the springs whose ends are tethered to grips of different pickers,
    /// with those pickers, their held particles and the rest length of the cloth
    /// between the two `(spring, picker a, i, picker b, j, reach)`; rebuilt with the tethers.
    seam: Vec<(u32, usize, u32, usize, u32, f32)>,
    substep_count: usize,
}

impl Cloth {
    /// A cloth with the mesh's particles placed by `place` (rest-plane point → task
    /// coordinates), at rest.
    pub fn new(mesh: ClothMesh, params: ClothParams, place: impl Fn(Vector2<f64>) -> Vector3<f64>) -> Self {
        let n = mesh.rest.len();
        let mut mass = vec![0.0f64; n];
        for t in &mesh.triangles {
            let a = triangle_area_2d(&mesh.rest[t[0] as usize], &mesh.rest[t[1] as usize], &mesh.rest[t[2] as usize]);
            for &k in t {
                mass[k as usize] += params.density * a / 3.0;
            }
        }
        let index: HashMap<(i32, i32), u32> = mesh.grid.iter().enumerate().map(|(k, g)| (*g, k as u32)).collect();
        let mut springs = Vec::new();
        let families = [
            (params.stretch_compliance, [(1, 0), (0, 1)].as_slice()),
            (params.shear_compliance, [(1, 1), (1, -1)].as_slice()),
            (params.bend_compliance, [(2, 0), (0, 2)].as_slice()),
        ];
        for (compliance, offsets) in families {
            for (k, &(i, j)) in mesh.grid.iter().enumerate() {
                for &(di, dj) in offsets {
                    if let Some(&other) = index.get(&(i + di, j + dj)) {
                        // A spring across a notch (a neckline) would sew it shut.
                        if !point_in_polygon(&(0.5 * (mesh.rest[k] + mesh.rest[other as usize])), &mesh.outline) {
                            continue;
                        }
                        let rest = (mesh.rest[k] - mesh.rest[other as usize]).norm();
                        springs.push(Spring {
                            i: k as u32,
                            j: other,
                            rest: rest as f32,
                            compliance: compliance as f32,
                        });
                    }
                }
            }
        }
        let mut neighbours = vec![Vec::new(); n];
        for s in &springs {
            neighbours[s.i as usize].push(s.j);
            neighbours[s.j as usize].push(s.i);
        }
        let mut rest_graph: Vec<Vec<(u32, f32)>> = vec![Vec::new(); n];
        for sp in springs.iter().filter(|sp| sp.compliance as f64 != params.bend_compliance) {
            rest_graph[sp.i as usize].push((sp.j, sp.rest));
            rest_graph[sp.j as usize].push((sp.i, sp.rest));
        }
        let x = mesh.rest.iter().map(|p| place(*p).map(|c| c as f32)).collect();
        Self {
            params,
            x,
            v: vec![Vector3::zeros(); n],
            inv_mass: mass.iter().map(|m| if *m > 0.0 { (1.0 / m) as f32 } else { 0.0 }).collect(),
            pinned: vec![false; n],
            springs,
            neighbours,
            rest_graph,
            pickers: Vec::new(),
            obstacles: Vec::new(),
            tethers: Vec::new(),
            seam: Vec::new(),
            mesh,
            substep_count: 0,
        }
    }

    pub fn len(&self) -> usize {
        self.x.len()
    }

    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// Attaches to picker `k` (created if needed) the free particle nearest to the
    /// effector's origin, if one lies within `radius`: a pinch. Holding one point
    /// lets the cloth turn about it as it hangs; holding a rigid patch would keep
    /// whatever twist the patch had in a pile. Returns how many it took (0: a miss).
    pub fn grab(&mut self, k: usize, effector: &Pose, radius: f64) -> usize {
        while self.pickers.len() <= k {
            self.pickers.push(Picker::default());
        }
        let centre = effector.translation.vector;
        let dist = |i: usize| (self.x[i].map(|c| c as f64) - centre).norm();
        let Some(nearest) = (0..self.x.len())
            .filter(|&i| !self.pinned[i] && dist(i) <= radius)
            .min_by(|&a, &b| dist(a).total_cmp(&dist(b)))
        else {
            return 0;
        };
        let offset = effector.inverse_transform_point(&Point3::from(self.x[nearest].map(|c| c as f64))).coords;
        self.pinned[nearest] = true;
        self.pickers[k].held.push((nearest, offset));
        self.rebuild_tethers();
        1
    }

    /// Long-range attachments (Kim et al. 2012): no free particle may be farther
    /// from its nearest held particle than their distance through the cloth at rest
    /// (shortest path over the springs, plus 2%). One pass of spring projections
    /// cannot carry a garment's weight up a long chain within a substep; without
    /// tethers a hanging shirt stretches like rubber near the grip. Distances go
    /// through the cloth, not across it, so a neckline's gap is not bridged.
    fn rebuild_tethers(&mut self) {
        self.tethers.clear();
        self.seam.clear();
        let pinned: Vec<usize> = (0..self.x.len()).filter(|&i| self.pinned[i]).collect();
        if pinned.is_empty() {
            return;
        }
        let paths = self.rest_paths(&pinned);
        for (i, &(d, source)) in paths.iter().enumerate() {
            if !self.pinned[i] && d.is_finite() {
                self.tethers.push((i as u32, source, d * 1.02));
            }
        }
        let picker_of = |held: u32| self.pickers.iter().position(|p| p.held.iter().any(|(i, _)| *i as u32 == held));
        let mut reach = std::collections::HashMap::new();
        for (k, sp) in self.springs.iter().enumerate() {
            let (a, b) = (paths[sp.i as usize].1, paths[sp.j as usize].1);
            if a == u32::MAX || b == u32::MAX || a == b {
                continue;
            }
            if let (Some(pa), Some(pb)) = (picker_of(a), picker_of(b))
                && pa != pb
            {
                let r = *reach.entry((a, b)).or_insert_with(|| self.rest_paths(&[a as usize])[b as usize].0);
                self.seam.push((k as u32, pa, a, pb, b, r));
            }
        }
    }

    /// Per particle, the shortest rest length through the cloth (structural and
    /// shear springs) to the nearest of `sources`, and which source that is
    /// (infinite and `u32::MAX` where none is reachable).
    fn rest_paths(&self, sources: &[usize]) -> Vec<(f32, u32)> {
        use std::cmp::Reverse;
        use std::collections::BinaryHeap;
        let n = self.x.len();
        let mut best: Vec<(f32, u32)> = vec![(f32::INFINITY, u32::MAX); n];
        let mut heap = BinaryHeap::new();
        for &i in sources {
            best[i] = (0.0, i as u32);
            heap.push(Reverse((0u64, i as u32)));
        }
        // Keys are distances in micrometres, so that the heap orders integers.
        while let Some(Reverse((key, i))) = heap.pop() {
            let (d, source) = best[i as usize];
            if key > (d * 1e6) as u64 {
                continue;
            }
            for &(j, len) in &self.rest_graph[i as usize] {
                let nd = d + len;
                if nd < best[j as usize].0 {
                    best[j as usize] = (nd, source);
                    heap.push(Reverse(((nd * 1e6) as u64, j)));
                }
            }
        }
        best
    }

    /// Releases what picker `k` holds.
    pub fn release(&mut self, k: usize) {
        if let Some(p) = self.pickers.get_mut(k) {
            for (i, _) in p.held.drain(..) {
                self.pinned[i] = false;
            }
        }
        self.rebuild_tethers();
    }

    /// One substep of length `dt` with the effectors at `effectors` (task frame, one
    /// per picker; extra pickers without an effector keep their particles still).
    /// Returns the pickers whose grip slipped (see the module doc); they hold nothing now.
    pub fn substep(&mut self, dt: f64, effectors: &[Pose]) -> Vec<usize> {
        let dt32 = dt as f32;
        let g = Vector3::new(0.0f32, 0.0, -crate::world::GRAVITY as f32);
        let decay = (1.0 - self.params.damping * dt).max(0.0) as f32;
        self.apply_aerodynamics(dt32);
        let prev = self.x.clone();
        for i in 0..self.x.len() {
            if self.pinned[i] || self.inv_mass[i] == 0.0 {
                continue;
            }
            self.v[i] = (self.v[i] + g * dt32) * decay;
            self.x[i] += self.v[i] * dt32;
        }
        for (k, picker) in self.pickers.iter().enumerate() {
            let Some(e) = effectors.get(k) else { continue };
            for (i, offset) in &picker.held {
                self.x[*i] = (e * Point3::from(*offset)).coords.map(|c| c as f32);
            }
        }
        let dt2 = dt32 * dt32;
        for s in &self.springs {
            let (i, j) = (s.i as usize, s.j as usize);
            let (wi, wj) = (self.weight(i), self.weight(j));
            let w = wi + wj;
            if w == 0.0 {
                continue;
            }
            let d = self.x[i] - self.x[j];
            let len = d.norm();
            if len < 1e-9 {
                continue;
            }
            let c = len - s.rest;
            let dl = -c / (w + s.compliance / dt2);
            let n = d / len;
            self.x[i] += n * (wi * dl);
            self.x[j] -= n * (wj * dl);
        }
        for &(i, h, max) in &self.tethers {
            let (i, h) = (i as usize, h as usize);
            let d = self.x[i] - self.x[h];
            let len = d.norm();
            if len > max {
                self.x[i] -= d * ((len - max) / len);
            }
        }
        self.collide(&prev);
        for i in 0..self.x.len() {
            self.v[i] = (self.x[i] - prev[i]) / dt32;
        }
        // Self-collision moves positions only: a correction of up to the thickness,
        // applied every few substeps, would otherwise turn into a velocity kick
        // and keep a settled pile jittering.
        self.substep_count += 1;
        if self.params.self_collision && self.substep_count % self.params.self_collision_every.max(1) == 0 {
            self.self_collide();
        }
        let slipped = self.slipping(&prev);
        for &k in &slipped {
            self.release(k);
        }
        slipped
    }

    /// The pickers that must let go after a substep that started from `prev`: for
    /// each seam spring past `slip_stretch` between two grips that hold the cloth
    /// taut, the grip that moved away from the other faster (both on a tie).
    /// Sorted, each once.
    fn slipping(&self, prev: &[Vector3<f32>]) -> Vec<usize> {
        let limit = self.params.slip_stretch as f32;
        let mut out = Vec::new();
        for &(k, a, i, b, j, reach) in &self.seam {
            let sp = &self.springs[k as usize];
            let (i, j) = (i as usize, j as usize);
            let apart = self.x[i] - self.x[j];
            if self.stretch(sp) <= limit || apart.norm() <= reach {
                continue;
            }
            let u = apart.normalize();
            let (away_a, away_b) = ((self.x[i] - prev[i]).dot(&u), -(self.x[j] - prev[j]).dot(&u));
            if away_a >= away_b {
                out.push(a);
            }
            if away_b >= away_a {
                out.push(b);
            }
        }
        out.sort_unstable();
        out.dedup();
        out
    }

    /// The largest distance between the grips of two pickers over the rest length of
    /// the cloth between them (above 1: taut; `None` unless two pickers hold the cloth).
    pub fn grip_stretch(&self) -> Option<f64> {
        self.seam
            .iter()
            .map(|&(.., i, _, j, reach)| ((self.x[i as usize] - self.x[j as usize]).norm() / reach) as f64)
            .reduce(f64::max)
    }

    /// The largest length over rest length of a seam spring (see the module doc;
    /// `None` unless two pickers hold the cloth).
    pub fn seam_stretch(&self) -> Option<f64> {
        self.seam.iter().map(|&(k, ..)| self.stretch(&self.springs[k as usize]) as f64).reduce(f64::max)
    }

    /// A spring's length over its rest length.
    fn stretch(&self, s: &Spring) -> f32 {
        (self.x[s.i as usize] - self.x[s.j as usize]).norm() / s.rest
    }

    /// The largest length over rest length of any spring, and the spring's particles.
    pub fn max_stretch(&self) -> (f64, usize, usize) {
        self.springs
            .iter()
            .map(|s| (self.stretch(s) as f64, s.i as usize, s.j as usize))
            .fold((0.0, 0, 0), |best, x| if x.0 > best.0 { x } else { best })
    }

    fn weight(&self, i: usize) -> f32 {
        if self.pinned[i] { 0.0 } else { self.inv_mass[i] }
    }

    /// Drag along each triangle's normal and a weaker tangential drag, from its
    /// velocity relative to still air; the force is shared by its three particles.
    fn apply_aerodynamics(&mut self, dt: f32) {
        let p = &self.params;
        if p.air_density == 0.0 {
            return;
        }
        let (rho, cd, cl) = (p.air_density as f32, p.drag as f32, p.lift as f32);
        let mut dv = vec![Vector3::zeros(); self.x.len()];
        for t in &self.mesh.triangles {
            let [a, b, c] = t.map(|k| k as usize);
            let cross = (self.x[b] - self.x[a]).cross(&(self.x[c] - self.x[a]));
            let area2 = cross.norm();
            if area2 < 1e-12 {
                continue;
            }
            let n = cross / area2;
            let area = 0.5 * area2;
            let vel = (self.v[a] + self.v[b] + self.v[c]) / 3.0;
            let vn = vel.dot(&n);
            let vt = vel - n * vn;
            let force = -(n * (cd * vn * vn.abs()) + vt * (cl * vt.norm())) * (0.5 * rho * area);
            for k in [a, b, c] {
                dv[k] += force / 3.0;
            }
        }
        for (i, f) in dv.iter().enumerate() {
            if !self.pinned[i] {
                self.v[i] += f * (self.inv_mass[i] * dt);
            }
        }
    }

    /// The support plane z = 0 and the obstacles, with friction against the motion
    /// of the substep.
    fn collide(&mut self, prev: &[Vector3<f32>]) {
        let h = self.params.thickness as f32;
        let mu = self.params.friction as f32;
        for i in 0..self.x.len() {
            if self.pinned[i] {
                continue;
            }
            if self.x[i].z < h {
                let depth = h - self.x[i].z;
                self.x[i].z = h;
                // Friction: cancel tangential motion up to μ times the normal correction.
                let mut slide = self.x[i] - prev[i];
                slide.z = 0.0;
                let s = slide.norm();
                if s > 0.0 {
                    self.x[i] -= slide * (mu * depth / s).min(1.0);
                }
            }
            for o in &self.obstacles {
                let p = Point3::from(self.x[i].map(|c| c as f64));
                let proj = o.shape.project_point(
                    &crate::convert::pose_to_glam(&o.pose),
                    crate::convert::vec_to_glam(&p.coords),
                    false,
                );
                let q = crate::convert::vec_from_glam(proj.point);
                let d = (p.coords - q).norm();
                if proj.is_inside || d < h as f64 {
                    let normal =
                        if proj.is_inside { (q - p.coords).normalize() } else { (p.coords - q) / d.max(1e-12) };
                    let target = q + normal * h as f64;
                    let depth = (target - p.coords).norm() as f32;
                    self.x[i] = target.map(|c| c as f32);
                    // Friction as on the table, against the motion along the surface.
                    let n = normal.map(|c| c as f32);
                    let step = self.x[i] - prev[i];
                    let slide = step - n * step.dot(&n);
                    let s = slide.norm();
                    if s > 0.0 {
                        self.x[i] -= slide * (mu * depth / s).min(1.0);
                    }
                }
            }
        }
    }

    /// Pushes apart particles closer than twice the thickness that are not
    /// rest-neighbours, using a spatial hash.
    fn self_collide(&mut self) {
        let r = 2.0 * self.params.thickness as f32;
        let cell = |p: &Vector3<f32>| ((p.x / r).floor() as i32, (p.y / r).floor() as i32, (p.z / r).floor() as i32);
        let mut hash: HashMap<(i32, i32, i32), Vec<u32>> = HashMap::with_capacity(self.x.len());
        for (i, p) in self.x.iter().enumerate() {
            hash.entry(cell(p)).or_default().push(i as u32);
        }
        for i in 0..self.x.len() {
            let (cx, cy, cz) = cell(&self.x[i]);
            for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        let Some(list) = hash.get(&(cx + dx, cy + dy, cz + dz)) else { continue };
                        for &j in list {
                            let j = j as usize;
                            if j <= i || self.neighbours[i].contains(&(j as u32)) {
                                continue;
                            }
                            let d = self.x[i] - self.x[j];
                            let len = d.norm();
                            if len >= r || len < 1e-9 {
                                continue;
                            }
                            let (wi, wj) = (self.weight(i), self.weight(j));
                            if wi + wj == 0.0 {
                                continue;
                            }
                            let corr = d * ((r - len) / len / (wi + wj));
                            self.x[i] += corr * wi;
                            self.x[j] -= corr * wj;
                        }
                    }
                }
            }
        }
    }

    /// The watchdog: fails on a non-finite particle or a particle too fast.
    pub fn check(&self) -> Result<(), ClothFailure> {
        for (i, (p, v)) in self.x.iter().zip(&self.v).enumerate() {
            if !(p.iter().chain(v.iter()).all(|c| c.is_finite())) {
                return Err(ClothFailure::NonFinite { particle: i });
            }
            let speed = v.norm() as f64;
            if speed > self.params.max_speed {
                return Err(ClothFailure::TooFast { particle: i, speed, limit: self.params.max_speed });
            }
        }
        Ok(())
    }

    /// Kinetic energy (J).
    pub fn kinetic_energy(&self) -> f64 {
        self.v
            .iter()
            .zip(&self.inv_mass)
            .map(|(v, w)| if *w > 0.0 { 0.5 * (v.norm_squared() / w) as f64 } else { 0.0 })
            .sum()
    }

    /// A triangle mesh of the current state for ray casting (task coordinates).
    pub fn trimesh(&self) -> Option<rapier3d::parry::shape::TriMesh> {
        let verts = self.x.iter().map(|p| rapier3d::math::Vector::new(p.x, p.y, p.z)).collect();
        let idx = self.mesh.triangles.clone();
        rapier3d::parry::shape::TriMesh::new(verts, idx).ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(side: f64, spacing: f64) -> ClothMesh {
        let h = side / 2.0;
        ClothMesh::from_outline(
            &[Vector2::new(-h, -h), Vector2::new(h, -h), Vector2::new(h, h), Vector2::new(-h, h)],
            spacing,
        )
    }

    #[test]
    fn grid_meshes_have_the_outline_area() {
        let m = square(0.3 + 1e-9, 0.01);
        assert_eq!(m.rest.len(), 31 * 31);
        assert!((m.area() - 0.09).abs() < 1e-6, "{}", m.area());
    }

    #[test]
    fn a_flat_cloth_at_rest_on_the_table_stays_flat() {
        let p = ClothParams::default();
        let mut c = Cloth::new(square(0.3, 0.01), p, |q| Vector3::new(q.x, q.y, p.thickness));
        let dt = 0.1 / p.substeps as f64;
        for _ in 0..(100 * p.substeps) {
            c.substep(dt, &[]); // 10 s
        }
        c.check().unwrap();
        let worst = c.x.iter().map(|x| (x.z as f64 - p.thickness).abs()).fold(0.0, f64::max);
        println!("flat cloth: worst height deviation {worst:.2e} m after 10 s");
        assert!(worst < 1e-3, "height deviation {worst} m after 10 s");
    }

    #[test]
    fn a_hanging_cloth_stretches_little_and_a_picker_holds_it() {
        let p = ClothParams::default();
        // Slightly off vertical: a perfectly plumb sheet would land on its edge and stand.
        let mut c = Cloth::new(square(0.2, 0.01), p, |q| Vector3::new(q.x, 0.2 * q.y, 0.5 + q.y));
        let top = Pose::translation(0.0, 0.02, 0.6);
        let held = c.grab(0, &top, 0.015);
        assert!(held > 0);
        let dt = 0.1 / p.substeps as f64;
        for _ in 0..(20 * p.substeps) {
            c.substep(dt, &[top]);
        }
        c.check().unwrap();
        let worst = c
            .springs
            .iter()
            .filter(|s| s.compliance as f64 == p.stretch_compliance)
            .map(|s| (c.x[s.i as usize] - c.x[s.j as usize]).norm() / s.rest)
            .fold(0.0f32, f32::max);
        assert!(worst < 1.1, "structural stretch {worst}");
        assert!(c.x.iter().all(|x| x.z > 0.3), "held from its top centre, the cloth hangs off the table");
        c.release(0);
        for _ in 0..(20 * p.substeps) {
            c.substep(dt, &[]);
        }
        let top = c.x.iter().map(|x| x.z).fold(0.0f32, f32::max);
        assert!(top < 0.05, "released, it falls to the table (highest particle at {top} m)");
    }

    #[test]
    fn grips_carried_apart_slip_before_the_cloth_stretches() {
        let p = ClothParams::default();
        let mut c = Cloth::new(square(0.2, 0.01), p, |q| Vector3::new(q.x, q.y, p.thickness));
        let (a, b) = (Pose::translation(-0.09, -0.09, 0.005), Pose::translation(0.09, 0.09, 0.005));
        assert_eq!((c.grab(0, &a, 0.015), c.grab(1, &b, 0.015)), (1, 1));
        // Arm 0 holds still, arm 1 pulls away along the diagonal and up at 0.5 m/s for 1 s.
        let dt = 0.1 / p.substeps as f64;
        let away = Vector3::new(1.0, 1.0, 1.0).normalize() * (0.5 * dt);
        let (mut e1, mut slips, mut worst) = (b, Vec::new(), 0.0f64);
        for n in 0..(10 * p.substeps) {
            e1 = Pose::translation(away.x, away.y, away.z) * e1;
            for k in c.substep(dt, &[a, e1]) {
                slips.push((n, k));
            }
            worst = worst.max(c.max_stretch().0);
        }
        c.check().unwrap();
        assert_eq!(slips.iter().map(|s| s.1).collect::<Vec<_>>(), [1], "the pulling grip slips, once: {slips:?}");
        assert!(c.pickers[1].held.is_empty() && c.pickers[0].held.len() == 1, "the still grip keeps its hold");
        assert!(worst < 1.6, "the cloth stretched to {worst}× a spring's rest length");
    }

    #[test]
    fn self_collision_keeps_a_layer_off_the_one_below() {
        // Two separate 10 cm squares in one cloth (grids far apart in rest space),
        // the second dropped from 6 mm onto the first.
        let one = square(0.1, 0.01);
        let mut two = one.clone();
        let n = one.rest.len() as u32;
        two.rest.extend(one.rest.iter().map(|p| p + Vector2::new(1.0, 0.0)));
        two.grid.extend(one.grid.iter().map(|(i, j)| (i + 1000, *j)));
        two.triangles.extend(one.triangles.iter().map(|t| t.map(|k| k + n)));
        two.outline =
            vec![Vector2::new(-0.1, -0.1), Vector2::new(1.1, -0.1), Vector2::new(1.1, 0.1), Vector2::new(-0.1, 0.1)];
        let gap = |self_collision: bool| {
            let p = ClothParams { self_collision, self_collision_every: 1, ..ClothParams::default() };
            let mut c = Cloth::new(two.clone(), p, |q| {
                if q.x < 0.5 {
                    Vector3::new(q.x, q.y, p.thickness)
                } else {
                    Vector3::new(q.x - 1.0, q.y, 3.0 * p.thickness)
                }
            });
            let dt = 0.1 / p.substeps as f64;
            for _ in 0..(10 * p.substeps) {
                c.substep(dt, &[]);
            }
            let (lower, upper) = (0..n as usize, n as usize..c.len());
            lower
                .flat_map(|i| upper.clone().map(move |j| (i, j)))
                .map(|(i, j)| (c.x[i] - c.x[j]).norm())
                .fold(f32::MAX, f32::min) as f64
        };
        let (with, without) = (gap(true), gap(false));
        assert!(with > 0.003, "with self-collision the layers are {with} m apart");
        assert!(without < 0.001, "without it one sinks into the other ({without} m)");
    }

    #[test]
    fn a_cloth_drapes_over_a_rigid_obstacle_instead_of_passing_through() {
        let p = ClothParams::default();
        let mut c = Cloth::new(square(0.3, 0.01), p, |q| Vector3::new(q.x, q.y, 0.2));
        let ball = rapier3d::parry::shape::Ball::new(0.06);
        c.obstacles.push(Obstacle { shape: Box::new(ball), pose: Pose::translation(0.0, 0.0, 0.06) });
        let dt = 0.1 / p.substeps as f64;
        for _ in 0..(20 * p.substeps) {
            c.substep(dt, &[]);
        }
        c.check().unwrap();
        let centre = c.mesh.nearest(Vector2::zeros());
        let top = c.x[centre].z as f64;
        assert!((top - (0.12 + p.thickness)).abs() < 2e-3, "the cloth's centre rests on the ball's top, at {top} m");
        let inside =
            c.x.iter().filter(|x| (x.map(|v| v as f64) - Vector3::new(0.0, 0.0, 0.06)).norm() < 0.06 - 1e-3).count();
        assert_eq!(inside, 0, "no particle inside the ball");
    }
}
