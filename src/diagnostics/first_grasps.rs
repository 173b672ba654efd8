//! Whether a dataset's grasps can be read off what a policy sees (`bench demos
//! --grasps`): each demo's first grasp per arm (the target of the first action whose
//! gripper closes), relative to the centroid of the episode's first cloud, predicted
//! leave-one-out from the other demos in two ways — their mean, which needs no
//! observation, and the grasp of the demo whose first cloud is nearest (chamfer
//! distance between the centred clouds). Where the nearest cloud predicts no better than
//! the mean, the cloud does not say where to grasp at the dataset's scale, and no
//! policy reading it can be expected to learn the grasp from those demos. Where the
//! task marks what its expert grasps by a colour per arm (the fling's shoulder seams),
//! a third reading takes, in the demo's own first cloud, the topmost point of that
//! arm's colour: within a grip's pick radius (2 cm) of the grasp, the cloud shows
//! where to grasp.

use anyhow::{Result, bail};
use nalgebra::Vector3;
use policy::data::Demos;
use sim::arm_row;

/// The leave-one-out figures of one dataset (m).
#[derive(Debug, Clone, PartialEq)]
pub struct GraspReport {
    pub demos: usize,
    pub arms: usize,
    /// Points of each first cloud compared (its first, as the policies read them).
    pub points: usize,
    /// RMS distance of a first cloud's points to its centroid, mean over demos.
    pub cloud_radius: f64,
    /// Mean distance of a grasp to the mean grasp (per arm, over demos and arms).
    pub spread: f64,
    /// Mean error of predicting each demo's grasps by the others' mean.
    pub mean_error: f64,
    /// Mean error of predicting them by the demo whose first cloud is nearest.
    pub nearest_error: f64,
    /// With marks: the mean error of the topmost point of each arm's colour in the
    /// demo's own first cloud, over the grasps whose colour the cloud shows, and how
    /// many of the grasps those are.
    pub marked: Option<(f64, usize)>,
}

/// How close a point's colour must be to a mark's (rgb in [0, 1]).
const MARK_TOLERANCE: f32 = 0.01;

/// The report of `demos`, comparing the first `points` points of each first cloud;
/// `marks`, one colour per arm, adds the marked reading.
pub fn grasp_report(demos: &Demos, points: usize, marks: Option<&[[f64; 3]]>) -> Result<GraspReport> {
    let dim = demos.dim();
    let (arms, n) = (dim / arm_row::WIDTH, demos.episode_ends.len());
    if n < 3 {
        bail!("{}: {n} demos; leave-one-out needs at least 3", demos.source.display());
    }
    let points = points.min(demos.points());
    let action = Vec::<f32>::try_from(demos.action.reshape([-1])).expect("f32 actions");
    if let Some(m) = marks {
        if m.len() != arms {
            bail!("{}: {} mark colours for {arms} arms", demos.source.display(), m.len());
        }
    }
    let mut clouds = Vec::with_capacity(n);
    let mut grasps = Vec::with_capacity(n);
    let (mut marked_sum, mut marked_seen) = (0.0, 0usize);
    for (k, start) in std::iter::once(0).chain(demos.episode_ends.iter().copied()).take(n).enumerate() {
        let end = demos.episode_ends[k];
        let first = Vec::<f32>::try_from(demos.cloud.get(start as i64).narrow(0, 0, points as i64).reshape([-1]))
            .expect("f32 cloud");
        let xyz: Vec<Vector3<f64>> =
            first.chunks(6).map(|p| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)).collect();
        let centre = xyz.iter().sum::<Vector3<f64>>() / xyz.len() as f64;
        let mut grasp = Vec::with_capacity(arms);
        for arm in 0..arms {
            let at = |t: usize, i: usize| action[t * dim + arm * arm_row::WIDTH + i] as f64;
            let Some(t) = (start..end).find(|&t| at(t, arm_row::GRIPPER) > 0.5) else {
                bail!("{}: demo {k}'s arm {arm} never closes its gripper", demos.source.display());
            };
            let p = arm_row::POSITION.start;
            let target = Vector3::new(at(t, p), at(t, p + 1), at(t, p + 2));
            if let Some(colour) = marks.map(|m| m[arm]) {
                let topmost = first
                    .chunks(6)
                    .filter(|q| (0..3).all(|c| (q[3 + c] - colour[c] as f32).abs() <= MARK_TOLERANCE))
                    .map(|q| Vector3::new(q[0] as f64, q[1] as f64, q[2] as f64))
                    .max_by(|a, b| a.z.total_cmp(&b.z));
                if let Some(q) = topmost {
                    marked_sum += (q - target).norm();
                    marked_seen += 1;
                }
            }
            grasp.push(target - centre);
        }
        clouds.push(xyz.into_iter().map(|p| p - centre).collect::<Vec<_>>());
        grasps.push(grasp);
    }
    let error = |a: &[Vector3<f64>], b: &[Vector3<f64>]| {
        a.iter().zip(b).map(|(x, y)| (x - y).norm()).sum::<f64>() / arms as f64
    };
    // The grasps' sum per arm: the mean of all, and of all but one, follow from it.
    let mut sum = vec![Vector3::zeros(); arms];
    for g in &grasps {
        for (s, p) in sum.iter_mut().zip(g) {
            *s += p;
        }
    }
    let all: Vec<Vector3<f64>> = sum.iter().map(|s| s / n as f64).collect();
    let all_but = |i: usize| sum.iter().zip(&grasps[i]).map(|(s, g)| (s - g) / (n - 1) as f64).collect::<Vec<_>>();
    let (mut mean_error, mut nearest_error) = (0.0, 0.0);
    for i in 0..n {
        mean_error += error(&grasps[i], &all_but(i));
        let nearest = (0..n)
            .filter(|&j| j != i)
            .map(|j| (j, chamfer(&clouds[i], &clouds[j])))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .expect("other demos")
            .0;
        nearest_error += error(&grasps[i], &grasps[nearest]);
    }
    let rms = |c: &[Vector3<f64>]| (c.iter().map(|p| p.norm_squared()).sum::<f64>() / c.len() as f64).sqrt();
    Ok(GraspReport {
        demos: n,
        arms,
        points,
        cloud_radius: clouds.iter().map(|c| rms(c)).sum::<f64>() / n as f64,
        spread: grasps.iter().map(|g| error(g, &all)).sum::<f64>() / n as f64,
        mean_error: mean_error / n as f64,
        nearest_error: nearest_error / n as f64,
        marked: marks.map(|_| (if marked_seen > 0 { marked_sum / marked_seen as f64 } else { f64::NAN }, marked_seen)),
    })
}

/// The symmetric chamfer distance: the mean nearest-point distance each way, summed.
pub fn chamfer(a: &[Vector3<f64>], b: &[Vector3<f64>]) -> f64 {
    let one_way = |from: &[Vector3<f64>], to: &[Vector3<f64>]| {
        from.iter().map(|p| to.iter().map(|q| (p - q).norm_squared()).fold(f64::INFINITY, f64::min).sqrt()).sum::<f64>()
            / from.len() as f64
    };
    one_way(a, b) + one_way(b, a)
}

impl std::fmt::Display for GraspReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let cm = |x: f64| x * 100.0;
        write!(
            f,
            "first grasps of {} demos ({} arm{}), relative to the first cloud's centroid: the cloud's RMS radius {:.1} cm, \
             the grasps' spread about their mean {:.1} cm; predicted leave-one-out by the others' mean: {:.1} cm off, \
             by the demo whose first cloud ({} points) is nearest: {:.1} cm off",
            self.demos,
            self.arms,
            if self.arms == 1 { "" } else { "s" },
            cm(self.cloud_radius),
            cm(self.spread),
            cm(self.mean_error),
            self.points,
            cm(self.nearest_error)
        )?;
        if let Some((error, seen)) = self.marked {
            write!(
                f,
                "; by the topmost point of the arm's mark in the demo's own first cloud: {:.1} cm off ({seen} of {} grasps marked in it)",
                cm(error),
                self.demos * self.arms
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Demos of one arm whose first cloud is a 5-point cross at `offsets[k]`, turned so
    /// that its long arm points along x or y by `turns[k]`, and whose grasp is at the
    /// long arm's tip, marked red: the cloud says where to grasp exactly.
    fn crosses(turns: &[bool]) -> Demos {
        let (points, dim, len) = (5usize, arm_row::WIDTH, 3usize);
        let (mut cloud, mut action) = (Vec::new(), Vec::new());
        for (k, &turned) in turns.iter().enumerate() {
            let offset = Vector3::new(0.1 * k as f64, -0.05 * k as f64, 0.0);
            let tip = if turned { Vector3::new(0.0, 0.2, 0.0) } else { Vector3::new(0.2, 0.0, 0.0) };
            let side = Vector3::new(tip.y, tip.x, 0.0) * 0.25;
            let cross = [Vector3::zeros(), tip, -tip * 0.25, side, -side];
            let grasp = offset + tip;
            for t in 0..len {
                for (i, p) in cross.iter().enumerate() {
                    let q = offset + p;
                    let rgb = if i == 1 { [1.0, 0.0, 0.0] } else { [0.5, 0.5, 0.5] };
                    cloud.extend([q.x as f32, q.y as f32, q.z as f32, rgb[0], rgb[1], rgb[2]]);
                }
                let mut row = vec![0f32; dim];
                row[arm_row::POSITION.start..arm_row::POSITION.start + 3].copy_from_slice(&[
                    grasp.x as f32,
                    grasp.y as f32,
                    grasp.z as f32,
                ]);
                row[arm_row::GRIPPER] = if t >= 1 { 1.0 } else { 0.0 };
                action.extend(row);
            }
        }
        let ends = (1..=turns.len()).map(|k| k * len).collect();
        let state = action.clone();
        Demos::new(std::path::Path::new("crosses"), cloud, points, state, action, dim, ends).unwrap()
    }

    #[test]
    fn a_grasp_the_cloud_shows_is_predicted_by_the_nearest_cloud_and_not_by_the_mean() {
        let r = grasp_report(&crosses(&[false, true, false, true, false, true]), 128, None).unwrap();
        assert_eq!((r.demos, r.arms, r.points), (6, 1, 5));
        // Grasps relative to the centroid: half at the x tip, half at the y tip.
        assert!(r.nearest_error < 1e-6, "{r}");
        assert!(r.mean_error > 0.1 && r.spread > 0.1, "{r}");
        assert!(r.to_string().contains("6 demos (1 arm)"), "{r}");
        assert_eq!(r.marked, None);
    }

    #[test]
    fn a_marked_grasp_is_read_off_its_own_cloud_and_an_unseen_mark_counts_none() {
        let demos = crosses(&[false, true, false, true]);
        let r = grasp_report(&demos, 5, Some(&[[1.0, 0.0, 0.0]])).unwrap();
        let (error, seen) = r.marked.unwrap();
        assert!(error < 1e-6 && seen == 4, "{r}");
        assert!(r.to_string().contains("0.0 cm off (4 of 4 grasps marked in it)"), "{r}");
        let (error, seen) = grasp_report(&demos, 5, Some(&[[0.0, 0.0, 1.0]])).unwrap().marked.unwrap();
        assert!(error.is_nan() && seen == 0);
        let err = grasp_report(&demos, 5, Some(&[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])).unwrap_err().to_string();
        assert!(err.contains("2 mark colours for 1 arms"), "{err}");
    }

    #[test]
    fn chamfer_closed_forms() {
        let a = [Vector3::zeros(), Vector3::x()];
        assert_eq!(chamfer(&a, &a), 0.0);
        let b = [Vector3::new(0.0, 0.5, 0.0), Vector3::new(1.0, 0.5, 0.0)];
        assert!((chamfer(&a, &b) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn too_few_demos_and_a_demo_without_a_grasp_are_named() {
        let err = grasp_report(&crosses(&[false, true]), 5, None).unwrap_err().to_string();
        assert!(err.contains("crosses: 2 demos"), "{err}");
        let d = crosses(&[false, true, false]);
        let never = Demos::new(
            &d.source,
            Vec::<f32>::try_from(d.cloud.reshape([-1])).unwrap(),
            5,
            Vec::<f32>::try_from(d.state.reshape([-1])).unwrap(),
            vec![0.0; d.steps() * arm_row::WIDTH],
            arm_row::WIDTH,
            d.episode_ends.clone(),
        )
        .unwrap();
        let err = grasp_report(&never, 5, None).unwrap_err().to_string();
        assert!(err.contains("demo 0's arm 0 never closes its gripper"), "{err}");
    }
}
