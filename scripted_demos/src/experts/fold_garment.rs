//! The folding expert: both arms take a sleeve's cuff, carry it across the
//! shoulder line to where the ideal fold puts it, and let go; then both take a
//! corner of the hem and lay it on the underarm line. Grasp points are read from
//! the cloth's true state when each grasp begins.
//!
//! [`with_place_error`] is the same expert with every grasp and drop point moved
//! in the table's plane by an error of known length: what a policy that places
//! its grippers that far off can still fold (`bench calibrate --task fold_garment`).

use super::stages::{Stage, Stages};
use super::{Expert, Typed};
use nalgebra::{Vector2, Vector3};
use rand::Rng;
use sim::seeds::{Purpose, stream};
use tasks::fold_garment::{FOLDS, FoldGarment, folded, grasp_points};
use tasks::{Controller, Episode};

/// Heights of the gripper above the table (m): travelling, carrying, laying down, grasping.
const TRAVEL: f64 = 0.06;
const CARRY: f64 = 0.07;
const LAY: f64 = 0.015;
const GRASP: f64 = 0.004;

#[derive(Debug, Default)]
pub struct FoldExpert {
    stages: Stages,
    /// `None`: the exact points (the demos' expert).
    error: Option<PlaceError>,
}

/// The expert whose grasp and drop points each lie `length` metres off in the
/// table's plane, in directions drawn for each episode from its seed
/// ([`Purpose::Expert`]).
pub fn with_place_error(length: f64) -> Box<dyn Controller> {
    Typed::boxed(FoldExpert { error: Some(PlaceError { length, offsets: None }), ..Default::default() })
}

/// In-plane offsets of one length and independent uniform directions, one per fold,
/// arm and point (grasp, drop).
#[derive(Debug, Clone)]
struct PlaceError {
    length: f64,
    /// `[fold][arm]` = (grasp offset, drop offset); drawn at the episode's first step.
    offsets: Option<[[(Vector2<f64>, Vector2<f64>); 2]; FOLDS]>,
}

impl PlaceError {
    fn draw(length: f64, rng: &mut impl Rng) -> [[(Vector2<f64>, Vector2<f64>); 2]; FOLDS] {
        let mut offset = || {
            let a: f64 = rng.gen_range(0.0..std::f64::consts::TAU);
            length * Vector2::new(a.cos(), a.sin())
        };
        std::array::from_fn(|_| std::array::from_fn(|_| (offset(), offset())))
    }

    /// The (grasp, drop) offsets of `arm` in `fold` (task frame), zero before drawing.
    fn of(&self, fold: usize, arm: usize) -> (Vector2<f64>, Vector2<f64>) {
        self.offsets.map_or((Vector2::zeros(), Vector2::zeros()), |o| o[fold][arm])
    }
}

impl Expert for FoldExpert {
    type Task = FoldGarment;

    fn act(&mut self, task: &FoldGarment, episode: &Episode) -> Vec<sim::world::ArmCommand> {
        if let Some(e) = &mut self.error
            && e.offsets.is_none()
        {
            e.offsets = Some(PlaceError::draw(e.length, &mut stream(episode.seed, Purpose::Expert)));
        }
        let error = &self.error;
        let g = &task.garment;
        let cloth = task.cloth();
        let folds = grasp_points(g);
        self.stages.act(episode, |i| {
            let (fold, step) = (i / 8, i % 8);
            let &(l, r) = folds.get(fold)?;
            // `arm`'s (grasp, drop) offsets in this fold: zero for the demos' expert.
            let offset = |arm: usize| error.as_ref().map_or((Vector2::zeros(), Vector2::zeros()), |e| e.of(fold, arm));
            let shift = |v: Vector3<f64>, d: Vector2<f64>| v + Vector3::new(d.x, d.y, 0.0);
            // Where `arm` grasps rest point `p` (the particle nearest it, now) and drops it.
            let grip = |p: Vector2<f64>, arm: usize| {
                let x = cloth.x[cloth.mesh.nearest(p)];
                shift(Vector3::new(x.x as f64, x.y as f64, x.z as f64), offset(arm).0)
            };
            let drop = |p: Vector2<f64>, arm: usize| shift(task.on_table(folded(g, p)), offset(arm).1);
            // Where `arm` lifts from: the exact expert follows the point it holds; one
            // off its point rises where it closed (following the point it aimed at,
            // which it need not hold, would chase the cloth it drags along).
            let lift = |p: Vector2<f64>, arm: usize| match error {
                None => grip(p, arm),
                Some(_) => episode.world().arms[arm].local.translation.vector,
            };
            let at = |v: Vector3<f64>, z: f64| Vector3::new(v.x, v.y, z);
            let both = |a: (Vector3<f64>, f64), b: (Vector3<f64>, f64)| Some(Stage::new(vec![a, b]));
            match step {
                0 => both((at(grip(l, 0), TRAVEL), 0.0), (at(grip(r, 1), TRAVEL), 0.0)),
                1 => both((at(grip(l, 0), GRASP), 0.0), (at(grip(r, 1), GRASP), 0.0)),
                2 => both((at(grip(l, 0), GRASP), 1.0), (at(grip(r, 1), GRASP), 1.0)),
                3 => both((at(lift(l, 0), CARRY), 1.0), (at(lift(r, 1), CARRY), 1.0)),
                4 => both((at(drop(l, 0), CARRY), 1.0), (at(drop(r, 1), CARRY), 1.0)),
                5 => both((at(drop(l, 0), LAY), 1.0), (at(drop(r, 1), LAY), 1.0)),
                6 => both((at(drop(l, 0), LAY), 0.0), (at(drop(r, 1), LAY), 0.0)),
                _ => both((at(drop(l, 0), TRAVEL), 0.0), (at(drop(r, 1), TRAVEL), 0.0)),
            }
        })
    }
}
