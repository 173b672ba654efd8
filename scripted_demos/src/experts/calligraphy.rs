//! The calligraphy expert: for each stroke in order, travel above its start with
//! the brush up, descend to the press depth, trace its polyline, lift.

use super::Expert;
use nalgebra::{Vector2, Vector3};
use sim::world::ArmCommand;
use tasks::Episode;
use tasks::calligraphy::{Calligraphy, PAPER_TOP, strokes};
use tasks::common::{frame_from_zx, pose};

/// Brush tip height while travelling (m above the paper).
const PEN_UP: f64 = 0.02;
/// Press depth while tracing (m below the surface): 3 mm gives 3 mm of ink radius.
const PRESS: f64 = 0.003;
/// A waypoint counts as reached within this distance (m).
const REACHED: f64 = 5e-4;

#[derive(Debug, Default)]
pub struct CalligraphyExpert {
    stroke: usize,
    /// Index into the current stroke's plan: 0 above the start, then the pressed
    /// polyline, then the lift.
    waypoint: usize,
}

/// The waypoints (task frame) of stroke `s`: above its start, its points pressed, above its end.
fn plan(points: &[Vector2<f64>]) -> Vec<Vector3<f64>> {
    let up = PAPER_TOP + PEN_UP;
    let down = PAPER_TOP - PRESS;
    let first = points[0];
    let last = points[points.len() - 1];
    let mut out = vec![Vector3::new(first.x, first.y, up)];
    out.extend(points.iter().map(|p| Vector3::new(p.x, p.y, down)));
    out.push(Vector3::new(last.x, last.y, up));
    out
}

impl Expert for CalligraphyExpert {
    type Task = Calligraphy;

    fn act(&mut self, _task: &Calligraphy, episode: &Episode) -> Vec<ArmCommand> {
        let world = episode.world();
        let tip = world.arms[0].local.translation.vector;
        let all = strokes();
        let brush = frame_from_zx(&-Vector3::z(), &Vector3::x());
        let mut target = None;
        while self.stroke < all.len() {
            let wps = plan(&all[self.stroke]);
            if self.waypoint >= wps.len() {
                self.stroke += 1;
                self.waypoint = 0;
                continue;
            }
            let wp = wps[self.waypoint];
            if (tip - wp).norm() <= REACHED {
                self.waypoint += 1;
                continue;
            }
            target = Some(wp);
            break;
        }
        // Done: hold above the last point.
        let at = target.unwrap_or(Vector3::new(tip.x, tip.y, PAPER_TOP + PEN_UP));
        vec![ArmCommand { target: world.to_world(&pose(at, brush)), gripper: 0.0 }]
    }
}
