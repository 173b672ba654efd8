//! The folding expert: both arms take a sleeve's cuff, carry it across the
//! shoulder line to where the ideal fold puts it, and let go; then both take a
//! corner of the hem and lay it on the underarm line. Grasp points are read from
//! the cloth's true state when each grasp begins.

use super::Expert;
use super::stages::{Stage, Stages};
use nalgebra::{Vector2, Vector3};
use tasks::Episode;
use tasks::fold_garment::{FoldGarment, folded};

/// Heights of the gripper above the table (m): travelling, carrying, laying down, grasping.
const TRAVEL: f64 = 0.06;
const CARRY: f64 = 0.07;
const LAY: f64 = 0.015;
const GRASP: f64 = 0.004;

#[derive(Debug, Default)]
pub struct FoldExpert {
    stages: Stages,
}

impl Expert for FoldExpert {
    type Task = FoldGarment;

    fn act(&mut self, task: &FoldGarment, episode: &Episode) -> Vec<sim::world::ArmCommand> {
        let g = &task.garment;
        let cloth = task.cloth();
        // Each fold: (left arm's rest point, right arm's rest point).
        let folds = [
            (g.left_cuff, g.right_cuff),
            (Vector2::new(-g.half_width + 0.01, g.hem + 0.01), Vector2::new(g.half_width - 0.01, g.hem + 0.01)),
        ];
        self.stages.act(episode, |i| {
            let (fold, step) = (i / 8, i % 8);
            let &(l, r) = folds.get(fold)?;
            let grip = |p: Vector2<f64>| {
                let x = cloth.x[cloth.mesh.nearest(p)];
                Vector3::new(x.x as f64, x.y as f64, x.z as f64)
            };
            let drop = |p: Vector2<f64>| task.on_table(folded(g, p));
            let at = |v: Vector3<f64>, z: f64| Vector3::new(v.x, v.y, z);
            let both = |a: (Vector3<f64>, f64), b: (Vector3<f64>, f64)| Some(Stage::new(vec![a, b]));
            match step {
                0 => both((at(grip(l), TRAVEL), 0.0), (at(grip(r), TRAVEL), 0.0)),
                1 => both((at(grip(l), GRASP), 0.0), (at(grip(r), GRASP), 0.0)),
                2 => both((at(grip(l), GRASP), 1.0), (at(grip(r), GRASP), 1.0)),
                3 => both((at(grip(l), CARRY), 1.0), (at(grip(r), CARRY), 1.0)),
                4 => both((at(drop(l), CARRY), 1.0), (at(drop(r), CARRY), 1.0)),
                5 => both((at(drop(l), LAY), 1.0), (at(drop(r), LAY), 1.0)),
                6 => both((at(drop(l), LAY), 0.0), (at(drop(r), LAY), 0.0)),
                _ => both((at(drop(l), TRAVEL), 0.0), (at(drop(r), TRAVEL), 0.0)),
            }
        })
    }
}
