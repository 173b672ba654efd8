//! The pushing expert. At each contact it re-plans from the true pose: while the
//! yaw error (modulo the triangle's 120° symmetry) exceeds 2°, it pushes an edge
//! along its inward normal at a point off the centroid's foot, on the side that
//! turns the triangle the right way, choosing the edge whose push also carries
//! the centroid toward the target; then it pushes through the centroid to remove
//! the remaining offset. A push is: lift, travel above the pre-contact point,
//! descend, push, back off.

use nalgebra::{Vector2, Vector3};
use sim::world::ArmCommand;
use std::f64::consts::PI;
use tasks::common::{frame_from_zx, pose};
use tasks::rotate_triangle::{PUSHER_RADIUS, Planar, RotateTriangle, SIDE, THICKNESS};
use tasks::{Controller, Episode, Observation};

const ANGLE_TOLERANCE: f64 = 2.0 * PI / 180.0;
const OFFSET_TOLERANCE: f64 = 0.003;
/// Pusher height while pushing (the prism's mid-plane) and while travelling (m).
const PUSH_Z: f64 = 0.5 * THICKNESS;
const TRAVEL_Z: f64 = THICKNESS + 0.025;
/// Clearance between the pusher and the edge before a push (m).
const CLEARANCE: f64 = 0.012;
/// Push length per radian of yaw error (m/rad), and the bounds of a push (m).
const PUSH_PER_RADIAN: f64 = 0.05;
const PUSH_MIN: f64 = 0.004;
const PUSH_MAX: f64 = 0.025;
/// Centroid offsets above this steer a rotation push's choice of edge (m).
const CARRY_THRESHOLD: f64 = 0.002;
/// How close counts as arrived at a waypoint (m).
const ARRIVED: f64 = 0.001;

/// The waypoints (task frame) of one push, and how far through them the pusher is.
#[derive(Debug, Default)]
pub struct PushExpert {
    waypoints: Vec<Vector3<f64>>,
    next: usize,
}

/// The yaw error modulo 120°, in (−60°, 60°].
fn yaw_error(current: &Planar, target: &Planar) -> f64 {
    let period = 2.0 * PI / 3.0;
    let e = (target.yaw - current.yaw).rem_euclid(period);
    if e > 0.5 * period { e - period } else { e }
}

/// A push as (contact point on the boundary, unit push direction, push length).
fn plan_push(current: &Planar, target: &Planar) -> Option<(Vector2<f64>, Vector2<f64>, f64)> {
    let e = yaw_error(current, target);
    let d = target.centre - current.centre;
    let fp = current.footprint();
    if e.abs() > ANGLE_TOLERANCE {
        // Edge k from corner k to k+1 (counter-clockwise): inward normal n = ẑ × t.
        // With an offset below the carry threshold, the choice would follow noise
        // (and differ between a frame and its moved copy): take edge 0, body-fixed.
        let carry = d.norm() > CARRY_THRESHOLD;
        let mut best = None;
        for k in 0..3 {
            let (a, b) = (fp[k], fp[(k + 1) % 3]);
            let t = (b - a).normalize();
            let n = Vector2::new(-t.y, t.x);
            let score = if carry {
                n.dot(&d)
            } else if k == 0 {
                1.0
            } else {
                0.0
            };
            if best.is_none_or(|(s, _, _, _)| score > s) {
                best = Some((score, 0.5 * (a + b), t, n));
            }
        }
        let (_, mid, t, n) = best.expect("three edges");
        // Torque of a push along n at mid + s·t about the centroid is s·(t × n) = s:
        // s > 0 turns counter-clockwise.
        let s = e.signum() * 0.3 * SIDE;
        let length = (e.abs() * PUSH_PER_RADIAN).clamp(PUSH_MIN, PUSH_MAX);
        return Some((mid + t * s, n, length));
    }
    if d.norm() > OFFSET_TOLERANCE {
        let u = d.normalize();
        // Where the ray from the centroid along −u leaves the triangle.
        let exit = (0..3)
            .filter_map(|k| {
                let (a, b) = (fp[k], fp[(k + 1) % 3]);
                let (o, w, e) = (current.centre, -u, b - a);
                let den = w.perp(&e);
                if den.abs() < 1e-12 {
                    return None;
                }
                let s = (a - o).perp(&e) / den;
                let r = (a - o).perp(&w) / den;
                (s > 0.0 && (0.0..=1.0).contains(&r)).then_some(s)
            })
            .fold(f64::MAX, f64::min);
        return Some((current.centre - u * exit, u, d.norm().clamp(PUSH_MIN, PUSH_MAX)));
    }
    None
}

impl Controller for PushExpert {
    fn needs_observation(&self) -> bool {
        false
    }

    fn act(&mut self, episode: &Episode, _: Option<&Observation>) -> Vec<ArmCommand> {
        let task =
            episode.task.as_any().downcast_ref::<RotateTriangle>().expect("the push expert drives rotate_triangle");
        let world = episode.world();
        let ee = world.arms[0].local.translation.vector;
        if self.next < self.waypoints.len() && (ee - self.waypoints[self.next]).norm() <= ARRIVED {
            self.next += 1;
        }
        if self.next >= self.waypoints.len() {
            self.waypoints.clear();
            self.next = 0;
            if let Some((contact, u, length)) = plan_push(&task.planar(), &task.target()) {
                let at = |p: Vector2<f64>, z: f64| Vector3::new(p.x, p.y, z);
                let before = contact - u * (PUSHER_RADIUS + CLEARANCE);
                let after = contact - u * PUSHER_RADIUS + u * length;
                let back = after - u * CLEARANCE;
                self.waypoints = vec![
                    at(ee.xy(), TRAVEL_Z.max(ee.z)),
                    at(before, TRAVEL_Z),
                    at(before, PUSH_Z),
                    at(after, PUSH_Z),
                    at(back, PUSH_Z),
                    at(back, TRAVEL_Z),
                ];
            }
        }
        let goal = self.waypoints.get(self.next).copied().unwrap_or(ee);
        let target = pose(goal, frame_from_zx(&-Vector3::z(), &Vector3::x()));
        vec![ArmCommand { target: world.to_world(&target), gripper: 0.0 }]
    }
}
