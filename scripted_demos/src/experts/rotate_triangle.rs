//! The pushing expert. Its main move is one steady push of edge 0 (the triangle's
//! own frame), [`LEVER`] from the edge's midpoint toward corner 1, along the edge's
//! inward normal — the push the task's target transform was measured from. It is
//! re-planned from the true pose at every step: the pusher follows the edge as it
//! turns, slides along it to hold the lever (the contact is frictionless, so
//! sliding pushes nothing), and slows as the yaw error falls. What error is left
//! after it (the push's spread over seeds is about 2 mm) is removed by short
//! corrective pushes, each planned from the true pose at its start: while the yaw
//! error (modulo the triangle's 120° symmetry) exceeds [`ANGLE_TOLERANCE`], an edge
//! pushed off the centroid's foot on the side that turns the triangle the right
//! way; then a push through the centroid for the remaining offset. A corrective
//! push is: lift, travel above the pre-contact point, descend, push, back off.

use super::Expert;
use nalgebra::{Vector2, Vector3};
use sim::world::ArmCommand;
use std::f64::consts::PI;
use tasks::Episode;
use tasks::common::{frame_from_zx, pose};
use tasks::rotate_triangle::{
    PUSH_CLEARANCE as CLEARANCE, PUSH_LEVER as LEVER, PUSH_Z, PUSHER_RADIUS, Planar, RotateTriangle, SIDE, THICKNESS,
};

/// Below these the triangle is where the expert wants it (IoU above 0.9).
const ANGLE_TOLERANCE: f64 = 1.0 * PI / 180.0;
const OFFSET_TOLERANCE: f64 = 0.0015;
/// Pusher height while travelling (m); it pushes at [`PUSH_Z`], the prism's mid-plane,
/// [`CLEARANCE`] off an edge before a push, the main one [`LEVER`] from edge 0's
/// midpoint toward corner 1.
const TRAVEL_Z: f64 = THICKNESS + 0.025;
/// A pusher this close to the main push's start begins there, without the travel
/// above it (the object start, [`tasks::Start::Object`]) (m).
const STARTS_THERE: f64 = 0.003;
/// The main push's advance per step per radian of yaw error (m/rad), and its bounds (m).
const ADVANCE_PER_RADIAN: f64 = 0.1;
const ADVANCE_MIN: f64 = 0.0005;
const ADVANCE_MAX: f64 = 0.006;
/// A corrective push's length per radian of yaw error (m/rad), and its bounds (m).
const PUSH_PER_RADIAN: f64 = 0.05;
const PUSH_MIN: f64 = 0.002;
const PUSH_MAX: f64 = 0.025;
/// Centroid offsets above this steer a corrective turn's choice of edge (m).
const CARRY_THRESHOLD: f64 = 0.002;
/// How close counts as arrived at a waypoint (m).
const ARRIVED: f64 = 0.001;

#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// To above the main push's pre-contact point.
    #[default]
    Travel,
    /// Down to it.
    Descend,
    /// The main push, until the yaw error is within tolerance.
    Push,
    /// Corrective pushes through waypoints.
    Correct,
}

/// Where the expert is: its phase, and a corrective push's waypoints (task frame).
#[derive(Debug, Default)]
pub struct PushExpert {
    phase: Phase,
    waypoints: Vec<Vector3<f64>>,
    next: usize,
}

/// The yaw error modulo 120°, in (−60°, 60°].
fn yaw_error(current: &Planar, target: &Planar) -> f64 {
    let period = 2.0 * PI / 3.0;
    let e = (target.yaw - current.yaw).rem_euclid(period);
    if e > 0.5 * period { e - period } else { e }
}

/// The main push's contact point on the boundary, edge 0's tangent and inward normal (task frame).
fn main_contact(current: &Planar) -> (Vector2<f64>, Vector2<f64>, Vector2<f64>) {
    let (mid, t, n) = current.edge(0);
    (mid + t * LEVER, t, n)
}

/// A corrective push as (contact point on the boundary, unit push direction, push length).
fn plan_correction(current: &Planar, target: &Planar) -> Option<(Vector2<f64>, Vector2<f64>, f64)> {
    let e = yaw_error(current, target);
    let d = target.centre - current.centre;
    let fp = current.footprint();
    if e.abs() > ANGLE_TOLERANCE {
        // With an offset below the carry threshold, the choice would follow noise
        // (and differ between a frame and its moved copy): take edge 0, body-fixed.
        let carry = d.norm() > CARRY_THRESHOLD;
        let mut best: Option<(f64, _)> = None;
        for k in 0..3 {
            let (mid, t, n) = current.edge(k);
            let score = match (carry, k) {
                (true, _) => n.dot(&d),
                (false, 0) => 1.0,
                (false, _) => 0.0,
            };
            if best.is_none_or(|(s, _)| score > s) {
                best = Some((score, (mid, t, n)));
            }
        }
        let (_, (mid, t, n)) = best.expect("three edges");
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

impl PushExpert {
    /// The pusher's next position (task frame).
    fn goal(&mut self, ee: Vector3<f64>, current: &Planar, target: &Planar) -> Vector3<f64> {
        let at = |p: Vector2<f64>, z: f64| Vector3::new(p.x, p.y, z);
        let (contact, t, n) = main_contact(current);
        let before = contact - n * (PUSHER_RADIUS + CLEARANCE);
        let (above, down) = (at(before, TRAVEL_Z), at(before, PUSH_Z));
        if self.phase == Phase::Travel && (ee - down).norm() <= STARTS_THERE {
            self.phase = Phase::Descend;
        }
        if self.phase == Phase::Travel && (ee - above).norm() <= ARRIVED {
            self.phase = Phase::Descend;
        }
        if self.phase == Phase::Descend && (ee - down).norm() <= ARRIVED {
            self.phase = Phase::Push;
        }
        match self.phase {
            Phase::Travel => return above,
            Phase::Descend => return down,
            Phase::Push | Phase::Correct => {}
        }
        if self.phase == Phase::Push {
            let e = yaw_error(current, target);
            if e.abs() > ANGLE_TOLERANCE {
                // Push along the normal; slide along the edge back to the lever.
                let lateral = t.dot(&(contact - (ee.xy() + n * PUSHER_RADIUS)));
                let advance = (e.abs() * ADVANCE_PER_RADIAN).clamp(ADVANCE_MIN, ADVANCE_MAX);
                return at(ee.xy() + n * advance + t * lateral, PUSH_Z);
            }
            self.phase = Phase::Correct;
        }
        if self.next < self.waypoints.len() && (ee - self.waypoints[self.next]).norm() <= ARRIVED {
            self.next += 1;
        }
        if self.next >= self.waypoints.len() {
            self.waypoints.clear();
            self.next = 0;
            if let Some((contact, u, length)) = plan_correction(current, target) {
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
        self.waypoints.get(self.next).copied().unwrap_or(ee)
    }
}

impl Expert for PushExpert {
    type Task = RotateTriangle;

    fn act(&mut self, task: &RotateTriangle, episode: &Episode) -> Vec<ArmCommand> {
        let world = episode.world();
        let ee = world.arms[0].local.translation.vector;
        let goal = self.goal(ee, &task.planar(), &task.target());
        let target = pose(goal, frame_from_zx(&-Vector3::z(), &Vector3::x()));
        vec![ArmCommand { target: world.to_world(&target), gripper: 0.0 }]
    }
}
