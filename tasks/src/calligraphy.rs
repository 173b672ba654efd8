//! `calligraphy`: paper on the table and a brush held by the end effector, whose
//! tip is the gripper's origin. Where the tip is below the paper's surface, ink
//! is laid in a disc whose radius grows with the press depth
//! ([`ink_radius`]: 1.5 mm plus half the depth, the depth capped at 6 mm), on a
//! 2 mm raster in paper coordinates. The target is 永 ([`STROKES_FILE`]: five
//! strokes that hold the eight basic ones) in a 20 cm box on the paper.
//! Observed: the paper, coloured black where inked.
//!
//! Success: the symmetric chamfer distance between the inked cells' centres and
//! the target strokes (sampled every 2 mm), the mean of the two directed mean
//! distances, is at most [`SUCCESS_CHAMFER`] (2.2 mm), and at least
//! [`SUCCESS_COVERAGE`] (85%) of the target samples have ink within 2 mm (the
//! mean alone would forgive a missing stroke). Progress: that coverage.
//!
//! How the thresholds were set (`bench calibrate`). The rule, from the character
//! alone: ink still reads as 永 while no stroke comes near enough another to merge
//! with it. The closest strokes that do not touch (the long vertical and the short
//! falling stroke on the right) are 16 mm apart and the expert's ink reaches 3 mm
//! either side of the brush, so a path may stray by at most (16 − 2·3)/2 = 5 mm
//! at its worst. A smooth error of 2 mm RMS per axis (the expert's path displaced
//! by `scripted_demos::experts::PathError`, wavelengths 4–20 cm) peaks near 2.5σ =
//! 5 mm over the character, and in depth lifts the brush off the paper on about
//! 7% of it: gaps a reader bridges. The thresholds are those that 90% of 100 such
//! paths pass on each measure (coverage's 10th percentile rounded down to a
//! percent, chamfer's 90th rounded up to 0.1 mm), read off the expert's own paths,
//! never off a method's. With them (100 episodes per error, base seed 0): every
//! path at 0–1.5 mm RMS passes, 90% at 2 mm, 35% at 2.5 mm, 4% at 3 mm, none at
//! 4 mm. The earlier criterion (3 mm, 98%) passed 62% at 1.5 mm and 5% at 2 mm:
//! it asked for near-exact tracing of the whole character.
//!
//! Task frame: the paper's centre at the origin, its surface at z = [`PAPER_TOP`].

use crate::common::{ARM_LIMITS, frame_from_zx, pose};
use crate::task::{Task, TaskSpec, default_rig};
use nalgebra::{UnitQuaternion, Vector2, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use sim::camera::Hit;
use sim::rapier3d::prelude::{ColliderBuilder, ColliderHandle};
use sim::se3::Pose;
use sim::world::{ArmCommand, GraspRegion, SimFailure, World, WorldConfig};
use std::any::Any;
use std::sync::OnceLock;

pub const NAME: &str = "calligraphy";
/// Set by `bench calibrate` (see the module's doc).
pub const SUCCESS_CHAMFER: f64 = 0.0022;
/// Set by `bench calibrate` (see the module's doc).
pub const SUCCESS_COVERAGE: f64 = 0.85;
pub const STEP_LIMIT: usize = 150;
/// Where the character's data lives in the repository (compiled in).
pub const STROKES_FILE: &str = "tasks/data/yong.strokes";
pub const PAPER_HALF: f64 = 0.15;
pub const PAPER_TOP: f64 = 0.002;
/// Side of the character's box on the paper (m).
pub const CHARACTER_SIZE: f64 = 0.2;
/// Ink raster cell (m).
pub const CELL: f64 = 0.002;
const CELLS: usize = (2.0 * PAPER_HALF / CELL) as usize;

/// Ink disc radius for a press depth below the paper's surface (m).
pub fn ink_radius(depth: f64) -> f64 {
    0.0015 + 0.5 * depth.min(0.006)
}

/// The target strokes in paper coordinates (m), parsed once from [`STROKES_FILE`]'s
/// text, which is compiled in.
pub fn strokes() -> &'static [Vec<Vector2<f64>>] {
    static STROKES: OnceLock<Vec<Vec<Vector2<f64>>>> = OnceLock::new();
    STROKES.get_or_init(|| {
        parse_strokes(include_str!("../data/yong.strokes")).expect("data/yong.strokes is well formed (tested)")
    })
}

/// Parses the stroke format: one stroke per line, `x,y` pairs in a unit box.
pub fn parse_strokes(text: &str) -> Result<Vec<Vec<Vector2<f64>>>, String> {
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut stroke = Vec::new();
        for pair in line.split_whitespace() {
            let (x, y) = pair.split_once(',').ok_or(format!("line {}: '{pair}' is not x,y", n + 1))?;
            let p = |v: &str| v.parse::<f64>().map_err(|_| format!("line {}: '{v}' is not a number", n + 1));
            let (x, y) = (p(x)?, p(y)?);
            if !(0.0..=1.0).contains(&x) || !(0.0..=1.0).contains(&y) {
                return Err(format!("line {}: ({x}, {y}) lies outside the unit box", n + 1));
            }
            stroke.push(Vector2::new((x - 0.5) * CHARACTER_SIZE, (y - 0.5) * CHARACTER_SIZE));
        }
        if stroke.len() < 2 {
            return Err(format!("line {}: a stroke needs at least two points", n + 1));
        }
        out.push(stroke);
    }
    Ok(out)
}

/// The point of the segment from `a` to `b` nearest to `p` (2-D).
fn nearest_on_segment(p: Vector2<f64>, a: Vector2<f64>, b: Vector2<f64>) -> Vector2<f64> {
    let ab = b - a;
    let t = ((p - a).dot(&ab) / ab.norm_squared().max(1e-18)).clamp(0.0, 1.0);
    a + ab * t
}

/// The distance from `p` to the segment from `a` to `b` (2-D).
pub fn segment_distance(p: Vector2<f64>, a: Vector2<f64>, b: Vector2<f64>) -> f64 {
    (nearest_on_segment(p, a, b) - p).norm()
}

/// The point of the target strokes nearest to `p` (paper coordinates).
pub fn nearest_on_strokes(p: Vector2<f64>) -> Vector2<f64> {
    strokes()
        .iter()
        .flat_map(|s| s.windows(2).map(|w| nearest_on_segment(p, w[0], w[1])))
        .min_by(|a, b| (a - p).norm_squared().total_cmp(&(b - p).norm_squared()))
        .expect("the character has strokes")
}

/// The lateral distance (m) from `p` (paper coordinates) to the nearest target stroke.
pub fn stroke_distance(p: Vector2<f64>) -> f64 {
    (nearest_on_strokes(p) - p).norm()
}

/// The target sampled every 2 mm along each stroke (paper coordinates), the points
/// that coverage and chamfer read.
pub fn target_samples() -> &'static [Vector2<f64>] {
    static SAMPLES: OnceLock<Vec<Vector2<f64>>> = OnceLock::new();
    SAMPLES.get_or_init(|| {
        let mut out = Vec::new();
        for stroke in strokes() {
            for seg in stroke.windows(2) {
                let n = ((seg[1] - seg[0]).norm() / CELL).ceil().max(1.0) as usize;
                out.extend((0..n).map(|i| seg[0] + (seg[1] - seg[0]) * (i as f64 / n as f64)));
            }
            out.push(*stroke.last().expect("two points"));
        }
        out
    })
}

pub struct Calligraphy {
    spec: TaskSpec,
    world: World,
    paper: Option<ColliderHandle>,
    /// `[CELLS * CELLS]`, row-major in (x, y) cells.
    ink: Vec<bool>,
}

impl Default for Calligraphy {
    fn default() -> Self {
        Self::new()
    }
}

fn cell_of(p: Vector2<f64>) -> Option<(usize, usize)> {
    let i = ((p.x + PAPER_HALF) / CELL).floor();
    let j = ((p.y + PAPER_HALF) / CELL).floor();
    (i >= 0.0 && j >= 0.0 && (i as usize) < CELLS && (j as usize) < CELLS).then_some((i as usize, j as usize))
}

fn cell_centre(i: usize, j: usize) -> Vector2<f64> {
    Vector2::new((i as f64 + 0.5) * CELL - PAPER_HALF, (j as f64 + 0.5) * CELL - PAPER_HALF)
}

impl Calligraphy {
    pub fn new() -> Self {
        let spec = TaskSpec {
            name: NAME,
            arms: 1,
            step_limit: STEP_LIMIT,
            cloud_points: 1024,
            success_threshold: SUCCESS_CHAMFER,
            success_metric: "symmetric chamfer distance, ink to target (m)",
            cameras: default_rig(200.0, 200),
            world: WorldConfig::default(),
        };
        Self {
            spec,
            world: World::new(Pose::identity(), WorldConfig::default()),
            paper: None,
            ink: vec![false; CELLS * CELLS],
        }
    }

    /// The centres of the inked cells, in paper coordinates.
    pub fn ink(&self) -> Vec<Vector2<f64>> {
        (0..CELLS)
            .flat_map(|i| (0..CELLS).map(move |j| (i, j)))
            .filter(|&(i, j)| self.ink[i * CELLS + j])
            .map(|(i, j)| cell_centre(i, j))
            .collect()
    }

    /// The symmetric chamfer distance (m): the mean of [`Self::chamfer_parts`]'s two;
    /// infinite with no ink.
    pub fn chamfer(&self) -> f64 {
        let (stray, missing) = self.chamfer_parts();
        0.5 * (stray + missing)
    }

    /// The chamfer's two directed mean distances (m): of the ink to the strokes (ink
    /// laid off them) and of the strokes to the ink (strokes left bare); both
    /// infinite with no ink.
    pub fn chamfer_parts(&self) -> (f64, f64) {
        let ink = self.ink();
        let target = target_samples();
        if ink.is_empty() {
            return (f64::INFINITY, f64::INFINITY);
        }
        let directed = |from: &[Vector2<f64>], to: &[Vector2<f64>]| {
            from.iter().map(|a| to.iter().map(|b| (a - b).norm_squared()).fold(f64::MAX, f64::min).sqrt()).sum::<f64>()
                / from.len() as f64
        };
        (directed(&ink, target), directed(target, &ink))
    }

    /// The fraction of target samples with an inked cell centre within 2 mm.
    pub fn coverage(&self) -> f64 {
        let target = target_samples();
        let covered = target
            .iter()
            .filter(|t| {
                let Some((ci, cj)) = cell_of(**t) else { return false };
                let near = |k: usize| k.saturating_sub(1)..=(k + 1).min(CELLS - 1);
                near(ci).any(|i| near(cj).any(|j| self.ink[i * CELLS + j] && (cell_centre(i, j) - *t).norm() <= 0.002))
            })
            .count();
        covered as f64 / target.len() as f64
    }
}

/// Lays ink under the brush tip into the raster (after each substep).
fn lay_ink(ink: &mut [bool], world: &World) {
    let tip = world.arms[0].local.translation.vector;
    let depth = PAPER_TOP - tip.z;
    if depth <= 0.0 {
        return;
    }
    let r = ink_radius(depth);
    let centre = Vector2::new(tip.x, tip.y);
    let span = (r / CELL).ceil() as isize + 1;
    let Some((ci, cj)) = cell_of(centre) else { return };
    for di in -span..=span {
        for dj in -span..=span {
            let (i, j) = (ci as isize + di, cj as isize + dj);
            if i < 0 || j < 0 || i as usize >= CELLS || j as usize >= CELLS {
                continue;
            }
            if (cell_centre(i as usize, j as usize) - centre).norm() <= r {
                ink[i as usize * CELLS + j as usize] = true;
            }
        }
    }
}

impl Task for Calligraphy {
    fn spec(&self) -> &TaskSpec {
        &self.spec
    }

    /// Local state: the brush 10–20 cm above the paper within 5 cm of its centre,
    /// pointing down within 10°.
    fn reset(&mut self, frame: Pose, scene: &mut ChaCha8Rng) {
        let mut world = World::new(frame, self.spec.world);
        let (_, paper) = world.add_fixed(
            &Pose::translation(0.0, 0.0, 0.5 * PAPER_TOP),
            ColliderBuilder::cuboid(PAPER_HALF as f32, PAPER_HALF as f32, (0.5 * PAPER_TOP) as f32),
        );
        let start = Vector3::new(scene.gen_range(-0.05..0.05), scene.gen_range(-0.05..0.05), scene.gen_range(0.1..0.2));
        let tilt =
            Vector3::from_fn(|_, _| scene.gen_range(-1.0..1.0)).normalize() * scene.gen_range(0.0..10f64.to_radians());
        let down = frame_from_zx(&-Vector3::z(), &Vector3::x());
        // The brush holds nothing: a region no point can lie in.
        let no_grasp = GraspRegion { half_extents: Vector3::zeros(), max_axis_angle: 0.0 };
        world.add_arm(&pose(start, UnitQuaternion::from_scaled_axis(tilt) * down), None, ARM_LIMITS, no_grasp);
        self.world = world;
        self.paper = Some(paper);
        self.ink = vec![false; CELLS * CELLS];
    }

    fn world(&self) -> &World {
        &self.world
    }

    fn world_mut(&mut self) -> &mut World {
        &mut self.world
    }

    fn step(&mut self, commands: &[ArmCommand]) -> Result<(), SimFailure> {
        let ink = &mut self.ink;
        self.world.step_control(commands, |w| lay_ink(ink, w))
    }

    fn progress(&self) -> f64 {
        self.coverage()
    }

    fn success(&self) -> bool {
        self.coverage() >= SUCCESS_COVERAGE && self.chamfer() <= SUCCESS_CHAMFER
    }

    fn observed(&self) -> Vec<ColliderHandle> {
        vec![self.paper.expect("reset before use")]
    }

    fn colour(&self, _: ColliderHandle, hit: &Hit) -> [f64; 3] {
        let local = self.world.frame.inverse_transform_point(&hit.point);
        let on_top = local.z > 0.5 * PAPER_TOP;
        match cell_of(Vector2::new(local.x, local.y)) {
            Some((i, j)) if on_top && self.ink[i * CELLS + j] => [0.05, 0.05, 0.05],
            _ => [0.95, 0.95, 0.9],
        }
    }

    fn as_any(&self) -> &dyn Any {
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_character_parses_into_five_strokes_inside_the_paper() {
        let s = strokes();
        assert_eq!(s.len(), 5);
        assert!(s.iter().flatten().all(|p| p.x.abs() <= CHARACTER_SIZE / 2.0 && p.y.abs() <= CHARACTER_SIZE / 2.0));
        assert!(parse_strokes("0.1,0.2 1.5,0.3").unwrap_err().contains("outside the unit box"));
        assert!(parse_strokes("0.1,0.2").unwrap_err().contains("at least two points"));
        assert!(parse_strokes("0.1;0.2 0.3,0.4").unwrap_err().contains("is not x,y"));
    }

    #[test]
    fn every_target_sample_lies_on_a_stroke_and_a_point_off_them_is_as_far_as_measured() {
        assert!(target_samples().iter().all(|&t| stroke_distance(t) < 1e-12));
        // The middle of the first stroke's first segment, moved 7 mm at right angles
        // to it (no other stroke comes that near).
        let s = &strokes()[0];
        let along = (s[1] - s[0]).normalize();
        let off = s[0] + 0.5 * (s[1] - s[0]) + Vector2::new(-along.y, along.x) * 0.007;
        assert!((stroke_distance(off) - 0.007).abs() < 1e-12, "{}", stroke_distance(off));
    }

    #[test]
    fn perfect_ink_scores_zero_and_no_ink_scores_infinity() {
        let mut c = Calligraphy::new();
        assert_eq!(c.chamfer(), f64::INFINITY);
        for t in target_samples() {
            let (i, j) = cell_of(*t).unwrap();
            c.ink[i * CELLS + j] = true;
        }
        assert!(c.chamfer() < CELL, "{}", c.chamfer());
        assert_eq!(c.coverage(), 1.0);
        // One cell inked in the paper's corner, far from every stroke: the ink's part
        // grows by its distance shared among the inked cells, the strokes' part keeps.
        let (stray, missing) = c.chamfer_parts();
        let inked = c.ink().len() as f64;
        c.ink[0] = true;
        let corner = target_samples().iter().map(|t| (t - cell_centre(0, 0)).norm()).fold(f64::MAX, f64::min);
        let (stray_after, missing_after) = c.chamfer_parts();
        assert_eq!(missing_after, missing);
        let want = (stray * inked + corner) / (inked + 1.0);
        assert!((stray_after - want).abs() < 1e-12, "{stray_after} against {want}");
    }
}
