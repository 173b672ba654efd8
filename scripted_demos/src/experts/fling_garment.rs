//! The flinging expert: both arms take the shirt by its shoulders (read from the
//! cloth's true state: [`FlingGarment::seam_top`], of the particles of each
//! shoulder's seam, coloured in the cloud, the one highest in the pile), lift it to
//! 45 cm held at its shoulder width, fling it forward and back, and lay it down
//! while drawing back, then let go.

use super::Expert;
use super::stages::{Stage, Stages};
use nalgebra::Vector3;
use tasks::Episode;
use tasks::fling_garment::FlingGarment;

const ABOVE: f64 = 0.05;
const GRASP: f64 = 0.004;
const HANG: f64 = 0.45;
/// Lifting a pile fast stretches it: lift and spread at this speed (m/s).
const LIFT_SPEED: f64 = 0.3;
/// Laying down slowly while drawing back drapes the shirt flat (m/s).
const LAY_SPEED: f64 = 0.5;

#[derive(Debug, Default)]
pub struct FlingExpert {
    stages: Stages,
    /// +1 when the left shoulder lay left of the right one (task x) at the grasp,
    /// −1 when the pile had turned it over: the arms then hang the shirt from the
    /// sides where they hold it instead of twisting it half a turn.
    side: Option<f64>,
    /// The particles it grasps, chosen at its first step.
    grasp: Option<(usize, usize)>,
}

impl Expert for FlingExpert {
    type Task = FlingGarment;

    fn act(&mut self, task: &FlingGarment, episode: &Episode) -> Vec<sim::world::ArmCommand> {
        let cloth = task.cloth();
        let (li, ri) = *self.grasp.get_or_insert_with(|| (task.seam_top(0), task.seam_top(1)));
        let grip = |i: usize| {
            let x = cloth.x[i];
            Vector3::new(x.x as f64, x.y as f64, x.z as f64)
        };
        let (l, r) = (grip(li), grip(ri));
        let side = *self.side.get_or_insert(if l.x <= r.x { 1.0 } else { -1.0 });
        // Hold the two points as far apart as they are in the flat shirt.
        let half = 0.5 * (cloth.mesh.rest[ri] - cloth.mesh.rest[li]).norm() * side;
        let at = |x: f64, y: f64, z: f64| Vector3::new(x, y, z);
        self.stages.act(episode, |i| {
            let pair = |a: (Vector3<f64>, f64), b: (Vector3<f64>, f64)| Some(Stage::new(vec![a, b]));
            let line = |y: f64, z: f64, grip: f64| pair((at(-half, y, z), grip), (at(half, y, z), grip));
            match i {
                0 => pair((l + Vector3::z() * ABOVE, 0.0), (r + Vector3::z() * ABOVE, 0.0)),
                1 => pair((at(l.x, l.y, l.z.max(GRASP)), 0.0), (at(r.x, r.y, r.z.max(GRASP)), 0.0)),
                2 => pair((at(l.x, l.y, l.z.max(GRASP)), 1.0), (at(r.x, r.y, r.z.max(GRASP)), 1.0)),
                3 => pair((at(l.x, l.y, HANG), 1.0), (at(r.x, r.y, HANG), 1.0)).map(|s| s.at_speed(LIFT_SPEED)),
                4 => line(-0.05, HANG, 1.0).map(|s| s.at_speed(LIFT_SPEED)),
                5 => line(-0.05, HANG + 0.001, 1.0), // let it hang still for a step
                6 => line(0.25, 0.40, 1.0),
                7 => line(-0.15, 0.20, 1.0),
                8 => line(-0.30, 0.02, 1.0).map(|s| s.at_speed(LAY_SPEED)),
                9 => line(-0.30, 0.02, 0.0),
                10 => line(-0.30, 0.10, 0.0),
                _ => None,
            }
        })
    }
}
