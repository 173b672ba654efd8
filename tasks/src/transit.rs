//! How an arm gets from where it starts to where its task laid it out without
//! touching the scene: the NPO setting's arms start away from the moved cell, and
//! an expert first makes this transit (a policy must find its own way).
//!
//! The scene is a set of axis-aligned boxes in the task frame (each collider's
//! bounds, the cloth's, grown by [`CLEARANCE`]); a path is the shortest one through
//! the boxes' corners whose straight segments enter no box and stay above the
//! cell's floor (task-frame z = [`FLOOR`]). Both are conservative: a box covers
//! more than its body, and corners are not the only way round.

use crate::task::Task;
use nalgebra::Vector3;

/// How far from every body's bounds a transit stays (m): more than any gripper's
/// grasp region (a 4 cm cube) reaches.
pub const CLEARANCE: f64 = 0.04;
/// The cell's floor, task-frame z (m): a transit stays above it, and NPO starts an
/// arm only above it (a robot does not stand under its table). Above the grown
/// bounds of every table top (z = 0).
pub const FLOOR: f64 = 0.05;

/// The control steps NPO adds to a task's limit for the transit: 6 s, 1.5 m at the
/// arms' 0.25 m/s.
pub const TRANSIT_STEPS: usize = 60;

/// An axis-aligned box in the task frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    pub min: Vector3<f64>,
    pub max: Vector3<f64>,
}

impl Bounds {
    fn grown(&self, by: f64) -> Self {
        Self { min: self.min.add_scalar(-by), max: self.max.add_scalar(by) }
    }

    /// Whether `p` lies strictly inside.
    pub fn contains(&self, p: &Vector3<f64>) -> bool {
        (0..3).all(|k| p[k] > self.min[k] && p[k] < self.max[k])
    }

    /// Whether the segment `a`–`b` runs through the interior for more than a point
    /// (a segment along a face or touching a corner does not).
    fn crossed_by(&self, a: &Vector3<f64>, b: &Vector3<f64>) -> bool {
        let (mut enter, mut leave) = (0.0f64, 1.0f64);
        let d = b - a;
        for k in 0..3 {
            if d[k].abs() < 1e-12 {
                if a[k] <= self.min[k] || a[k] >= self.max[k] {
                    return false;
                }
            } else {
                let (t0, t1) = ((self.min[k] - a[k]) / d[k], (self.max[k] - a[k]) / d[k]);
                enter = enter.max(t0.min(t1));
                leave = leave.min(t0.max(t1));
            }
        }
        (leave - enter) * d.norm() > 1e-9
    }

    fn corners(&self) -> impl Iterator<Item = Vector3<f64>> + '_ {
        (0..8).map(|k| {
            Vector3::new(
                if k & 1 == 0 { self.min.x } else { self.max.x },
                if k & 2 == 0 { self.min.y } else { self.max.y },
                if k & 4 == 0 { self.min.z } else { self.max.z },
            )
        })
    }
}

/// What a transit in `task`'s current scene must keep out of: every collider but the
/// arms' own and sensors, and the cloth, each grown by [`CLEARANCE`].
pub fn obstacles(task: &dyn Task) -> Vec<Bounds> {
    let mut boxes: Vec<Bounds> =
        task.world().obstacle_boxes().into_iter().map(|(min, max)| Bounds { min, max }).collect();
    if let Some(cloth) = task.cloth() {
        let (mut min, mut max) = (Vector3::repeat(f64::MAX), Vector3::repeat(f64::MIN));
        for x in &cloth.x {
            let x = x.cast::<f64>();
            min = min.inf(&x);
            max = max.sup(&x);
        }
        boxes.push(Bounds { min, max });
    }
    boxes.iter().map(|b| b.grown(CLEARANCE)).collect()
}

/// Whether `p` is a place an arm may start or pass: above the floor and outside every box.
pub fn is_clear(p: &Vector3<f64>, obstacles: &[Bounds]) -> bool {
    p.z >= FLOOR && !obstacles.iter().any(|b| b.contains(p))
}

/// The shortest path from `from` to `to` through the corners of `obstacles` (each
/// grown by a millimetre, so that a path may run along a face) whose segments cross
/// no box and whose corners are clear: the waypoints after `from`, ending with `to`.
/// `None` when either end is not clear or no such path exists.
pub fn plan(from: &Vector3<f64>, to: &Vector3<f64>, obstacles: &[Bounds]) -> Option<Vec<Vector3<f64>>> {
    if !is_clear(from, obstacles) || !is_clear(to, obstacles) {
        return None;
    }
    let mut nodes = vec![*from, *to];
    nodes.extend(obstacles.iter().flat_map(|b| b.grown(1e-3).corners().collect::<Vec<_>>()));
    nodes.retain(|p| is_clear(p, obstacles));
    let free = |a: &Vector3<f64>, b: &Vector3<f64>| !obstacles.iter().any(|o| o.crossed_by(a, b));
    // Dijkstra on the complete visibility graph (tens of nodes).
    let n = nodes.len();
    let (mut dist, mut prev, mut done) = (vec![f64::INFINITY; n], vec![usize::MAX; n], vec![false; n]);
    dist[0] = 0.0;
    while let Some(u) = (0..n).filter(|&i| !done[i] && dist[i].is_finite()).min_by(|&a, &b| dist[a].total_cmp(&dist[b]))
    {
        done[u] = true;
        if u == 1 {
            break;
        }
        for v in (0..n).filter(|&v| !done[v]) {
            let d = dist[u] + (nodes[v] - nodes[u]).norm();
            if d < dist[v] && free(&nodes[u], &nodes[v]) {
                (dist[v], prev[v]) = (d, u);
            }
        }
    }
    if !dist[1].is_finite() {
        return None;
    }
    let mut path = vec![1];
    while let Some(&last) = path.last().filter(|&&i| prev[i] != 0) {
        path.push(prev[last]);
    }
    Some(path.into_iter().rev().map(|i| nodes[i]).collect())
}

/// [`plan`] to an arm's laid-out start pose `start`. A start at the object lies
/// inside its grown bounds: the path then ends at the first clear point behind it
/// along the gripper's approach axis (its z, 1 cm steps, up to [`ENTRY_REACH`]) and
/// goes straight in from there, as an approach does.
pub fn plan_to_start(from: &Vector3<f64>, start: &sim::se3::Pose, obstacles: &[Bounds]) -> Option<Vec<Vector3<f64>>> {
    let to = start.translation.vector;
    if is_clear(&to, obstacles) {
        return plan(from, &to, obstacles);
    }
    let back = start.rotation * -Vector3::z();
    let entry = (1..=(ENTRY_REACH * 100.0).round() as usize)
        .map(|cm| to + back * (cm as f64 * 0.01))
        .find(|p| is_clear(p, obstacles))?;
    let mut path = plan(from, &entry, obstacles)?;
    path.push(to);
    Some(path)
}

/// How far behind a start at the object [`plan_to_start`] looks for a clear entry (m).
pub const ENTRY_REACH: f64 = 0.3;

/// The length of a path that starts at `from`.
pub fn length(from: &Vector3<f64>, waypoints: &[Vector3<f64>]) -> f64 {
    std::iter::once(from).chain(waypoints).zip(waypoints).map(|(a, b)| (b - a).norm()).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cube(c: [f64; 3], half: f64) -> Bounds {
        let c = Vector3::from(c);
        Bounds { min: c.add_scalar(-half), max: c.add_scalar(half) }
    }

    #[test]
    fn a_free_straight_line_is_the_path() {
        let boxes = [cube([0.0, 0.0, 0.3], 0.1)];
        let (a, b) = (Vector3::new(-0.5, 0.0, 0.1), Vector3::new(0.5, 0.0, 0.1));
        assert_eq!(plan(&a, &b, &boxes), Some(vec![b]));
    }

    #[test]
    fn a_box_in_the_way_is_passed_over_an_edge_and_the_path_is_the_shortest() {
        let boxes = [cube([0.0, 0.0, 0.3], 0.1)];
        let (a, b) = (Vector3::new(-0.5, 0.0, 0.3), Vector3::new(0.5, 0.0, 0.3));
        let path = plan(&a, &b, &boxes).unwrap();
        assert_eq!(path.last(), Some(&b));
        for (p, q) in std::iter::once(&a).chain(&path).zip(&path) {
            assert!(!boxes[0].crossed_by(p, q), "{p:?} → {q:?} enters the box");
        }
        // Along one edge of the grown box (its corners 0.101 off the centre in every axis):
        // 2·√(0.399² + 2·0.101²) + 0.202.
        let expected = 2.0 * (0.399f64.powi(2) + 2.0 * 0.101f64.powi(2)).sqrt() + 0.202;
        assert!((length(&a, &path) - expected).abs() < 1e-9, "{} vs {expected}", length(&a, &path));
    }

    #[test]
    fn ends_inside_a_box_or_below_the_floor_have_no_path() {
        let boxes = [cube([0.0, 0.0, 0.3], 0.1)];
        let outside = Vector3::new(0.5, 0.0, 0.3);
        assert_eq!(plan(&Vector3::new(0.0, 0.0, 0.3), &outside, &boxes), None);
        assert_eq!(plan(&Vector3::new(0.5, 0.0, 0.0), &outside, &boxes), None);
    }

    #[test]
    fn a_path_goes_round_a_wall_that_meets_the_floor() {
        // A wall from the floor up to 0.5 m: the path must go over or round its ends.
        let wall = Bounds { min: Vector3::new(-0.3, -0.02, -0.1), max: Vector3::new(0.3, 0.02, 0.5) };
        let (a, b) = (Vector3::new(0.0, -0.3, 0.1), Vector3::new(0.0, 0.3, 0.1));
        let path = plan(&a, &b, &[wall]).unwrap();
        assert!(path.iter().all(|p| p.z >= FLOOR));
        for (p, q) in std::iter::once(&a).chain(&path).zip(&path) {
            assert!(!wall.crossed_by(p, q));
        }
        assert!(length(&a, &path) > 0.6);
    }
}
