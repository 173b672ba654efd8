//! `bench calibrate`: calligraphy's success thresholds, set from the expert's own
//! paths traced with smooth errors of known size
//! ([`scripted_demos::experts::PathError`]), never from a method's results. See
//! `tasks::calligraphy` for the rule that names the tolerated error.
//!
//! It also says where a path's ink went missing ([`Trace`]): the same measures for
//! the perturbed experts and for a trained policy's rollouts put a policy's errors
//! on the scale of errors of known size and axis.

use crate::cell::Cell;
use crate::rollouts::{EpisodeLog, EpisodeLogs};
use nalgebra::{Vector2, Vector3};
use policy::config::Method;
use policy::data::{Demos, Windows};
use policy::policy::{DiffusionPolicy, Policy};
use policy::random::Noise;
use rayon::prelude::*;
use scripted_demos::experts::ErrorAxes;
use serde_json::json;
use sim::se3::Pose;
use std::path::{Path, PathBuf};
use tasks::calligraphy::{
    Calligraphy, PAPER_TOP, SUCCESS_CHAMFER, SUCCESS_COVERAGE, nearest_on_strokes, segment_distance, stroke_distance,
    target_samples,
};
use tasks::{Episode, Outcome, Rollout, Setting, eval_seed, rollout};
use tch::Tensor;

/// A target sample within this lateral distance (m) of the pressed tip's path is
/// reached: the expert's ink radius at its 3 mm press.
pub const REACH: f64 = 0.003;
/// A sample the path passes no nearer than [`REACH`] but within this distance (m)
/// was strayed from; beyond it, missed (a stroke left out or cut short).
pub const NEAR: f64 = 0.01;

/// How a brush path ran against the target, read off the tip's position after
/// each control step (task frame) with straight moves between them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trace {
    /// Control steps the episode took.
    pub steps: usize,
    /// Share of the steps that end with the tip below the paper's surface.
    pub pressed: f64,
    /// RMS lateral distance (m) of those pressed tips to the nearest stroke
    /// (NaN with none pressed).
    pub lateral_rms: f64,
    /// The same after the rigid motion of the paper's plane that brings the
    /// pressed tips nearest the strokes ([`rigid_fit`]): what is left once a
    /// character drawn whole but misplaced is put back.
    pub lateral_rigid_rms: f64,
    /// That motion's shift (m) and turn (rad): how far the character was misplaced.
    pub misplaced_by: f64,
    pub misturned_by: f64,
    /// Mean press depth (m) of the pressed tips (NaN with none).
    pub depth: f64,
    /// Shares of the target's samples, summing to 1: passed within [`REACH`] by a
    /// move pressed at both ends; passed within it only with the brush up (lifted);
    /// within [`NEAR`] only (strayed); farther (missed).
    pub reached: f64,
    pub lifted: f64,
    pub strayed: f64,
    pub missed: f64,
}

/// The [`Trace`] of tip positions `tips` (task frame, one per step, the initial first).
pub fn trace(tips: &[Vector3<f64>]) -> Trace {
    let depth = |p: &Vector3<f64>| PAPER_TOP - p.z;
    let flat = |p: &Vector3<f64>| Vector2::new(p.x, p.y);
    let pressed: Vec<&Vector3<f64>> = tips[1..].iter().filter(|p| depth(p) > 0.0).collect();
    let n = pressed.len() as f64;
    let lateral_rms = (pressed.iter().map(|p| stroke_distance(flat(p)).powi(2)).sum::<f64>() / n).sqrt();
    let fit = rigid_fit(&pressed.iter().map(|p| flat(p)).collect::<Vec<_>>());
    let mean_depth = pressed.iter().map(|p| depth(p)).sum::<f64>() / n;
    let (mut reached, mut lifted, mut strayed, mut missed) = (0, 0, 0, 0);
    let samples = target_samples();
    for &t in samples {
        let (mut any, mut down) = (f64::INFINITY, f64::INFINITY);
        for w in tips.windows(2) {
            let d = segment_distance(t, flat(&w[0]), flat(&w[1]));
            any = any.min(d);
            if depth(&w[0]) > 0.0 && depth(&w[1]) > 0.0 {
                down = down.min(d);
            }
        }
        match () {
            _ if down <= REACH => reached += 1,
            _ if any <= REACH => lifted += 1,
            _ if any <= NEAR => strayed += 1,
            _ => missed += 1,
        }
    }
    let share = |k: usize| k as f64 / samples.len() as f64;
    Trace {
        steps: tips.len() - 1,
        pressed: n / (tips.len() - 1).max(1) as f64,
        lateral_rms,
        lateral_rigid_rms: fit.rms,
        misplaced_by: fit.shift.norm(),
        misturned_by: fit.angle.abs(),
        depth: mean_depth,
        reached: share(reached),
        lifted: share(lifted),
        strayed: share(strayed),
        missed: share(missed),
    }
}

/// A rigid motion of the paper's plane, `p ↦ R(angle) p + shift`, and the RMS
/// distance (m) to the strokes that it leaves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidFit {
    pub angle: f64,
    pub shift: Vector2<f64>,
    pub rms: f64,
}

/// The rigid motion that brings `points` (paper coordinates) nearest the target
/// strokes: iterative closest points from the identity, each step the 2-D
/// Procrustes solution for the current nearest points. NaNs for no points.
pub fn rigid_fit(points: &[Vector2<f64>]) -> RigidFit {
    let rms = |angle: f64, shift: Vector2<f64>| {
        let r = nalgebra::Rotation2::new(angle);
        (points.iter().map(|&p| stroke_distance(r * p + shift).powi(2)).sum::<f64>() / points.len() as f64).sqrt()
    };
    if points.is_empty() {
        return RigidFit { angle: f64::NAN, shift: Vector2::new(f64::NAN, f64::NAN), rms: f64::NAN };
    }
    let n = points.len() as f64;
    let pc = points.iter().sum::<Vector2<f64>>() / n;
    let (mut angle, mut shift) = (0.0, Vector2::zeros());
    for _ in 0..200 {
        let r = nalgebra::Rotation2::new(angle);
        let targets: Vec<Vector2<f64>> = points.iter().map(|&p| nearest_on_strokes(r * p + shift)).collect();
        let qc = targets.iter().sum::<Vector2<f64>>() / n;
        let (mut dot, mut cross) = (0.0, 0.0);
        for (p, q) in points.iter().zip(&targets) {
            let (a, b) = (p - pc, q - qc);
            dot += a.dot(&b);
            cross += a.x * b.y - a.y * b.x;
        }
        let next = cross.atan2(dot);
        let next_shift = qc - nalgebra::Rotation2::new(next) * pc;
        let converged = (next - angle).abs() < 1e-9 && (next_shift - shift).norm() < 1e-9;
        (angle, shift) = (next, next_shift);
        if converged {
            break;
        }
    }
    RigidFit { angle, shift, rms: rms(angle, shift) }
}

/// A policy's error on its own demos' observations, no rollout involved: what it
/// would do where a demo was, against what the demo did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActionError {
    /// Windows predicted (one per demo step, as training draws them).
    pub windows: usize,
    /// RMS (m) over the executed actions of arm 0's target position: in the paper's
    /// plane (x, y of the world, which T turns about z only) and in height.
    pub lateral_rms: f64,
    pub height_rms: f64,
}

impl ActionError {
    /// The `teacher_forced` object of `bench calibrate --json`, lengths in mm.
    pub fn to_json(&self) -> serde_json::Value {
        json!({
            "windows": self.windows,
            "lateral_rms_mm": 1e3 * self.lateral_rms,
            "height_rms_mm": 1e3 * self.height_rms,
        })
    }
}

/// [`ActionError`] of `policy` on `demos`: every training window's executed
/// actions, predicted from its observations (noise of plan `w` from stream
/// `(seed, w)`), against the demo's.
pub fn teacher_forced(policy: &mut dyn Policy, demos: &Demos, seed: u64) -> ActionError {
    let h = policy.horizons();
    let windows = Windows::new(&demos.episode_ends, h);
    let (mut lateral, mut height, mut n) = (0.0, 0.0, 0usize);
    let all: Vec<i64> = (0..windows.len() as i64).collect();
    for chunk in all.chunks(64) {
        let batch = windows.batch(demos, chunk);
        let mut noise = Noise::new(chunk.iter().map(|&w| sim::seeds::plan_stream(seed, w as usize)).collect());
        let predicted = policy.act(&batch.obs, &mut noise); // [B, Ta, D]
        let wanted = batch.action.narrow(1, h.first_exec() as i64, h.exec() as i64);
        let err = (predicted - wanted).narrow(2, 0, 3); // arm 0's target position, [B, Ta, 3]
        let sq = |t: Tensor| t.square().sum(tch::Kind::Double).double_value(&[]);
        lateral += sq(err.narrow(2, 0, 2));
        height += sq(err.narrow(2, 2, 1));
        n += (err.size()[0] * err.size()[1]) as usize;
    }
    ActionError {
        windows: windows.len(),
        lateral_rms: (lateral / n as f64).sqrt(),
        height_rms: (height / n as f64).sqrt(),
    }
}

/// Where a trained policy's calibration rollouts run, and its error on its own demos.
#[derive(Debug, Clone)]
pub struct PolicyScenes {
    /// The episode seeds: new T scenes, or its demos' own.
    pub seeds: Vec<u64>,
    /// Whose scenes they are, for the printout.
    pub scenes: &'static str,
    pub forced: ActionError,
}

/// `episodes` T scenes for `policy` (the cell's): new ones or, with `demo_scenes`,
/// those of the demos it was trained on (the dataset its checkpoint names, which
/// also gives its teacher-forced error).
pub fn policy_scenes(
    policy: &mut DiffusionPolicy,
    cell: &Cell<Method>,
    demo_scenes: bool,
    episodes: usize,
) -> anyhow::Result<PolicyScenes> {
    let dataset = policy.meta.provenance["dataset"]
        .as_str()
        .map(PathBuf::from)
        .ok_or_else(|| anyhow::anyhow!("the checkpoint names no dataset (provenance.dataset)"))?;
    let ds = scripted_demos::dataset::read(&dataset)?;
    let demo_seeds = ds.attrs["episode_seeds"].clone();
    let demos = crate::demos::demos_of(ds, cell.task)?;
    let forced = teacher_forced(policy, &demos, cell.seed);
    let seeds: Vec<u64> = if demo_scenes {
        let seeds: Vec<u64> = serde_json::from_value(demo_seeds)
            .map_err(|e| anyhow::anyhow!("{}: .zattrs episode_seeds is not a list of seeds: {e}", dataset.display()))?;
        seeds.into_iter().take(episodes).collect()
    } else {
        crate::eval::episode_seeds(cell.seed, episodes)
    };
    let scenes = if demo_scenes { "its demos' T scenes" } else { "new T scenes" };
    Ok(PolicyScenes { seeds, scenes, forced })
}

/// A trained policy's calligraphy paths beside its teacher-forced error.
#[derive(Debug)]
pub struct PolicyPaths {
    pub method: Method,
    /// Whose scenes the rollouts ran in, for the printout.
    pub scenes: &'static str,
    pub rollouts: Vec<Rollout>,
    /// One per rollout, in order.
    pub traces: Vec<Trace>,
    pub timelines: Vec<InkTimeline>,
    pub forced: ActionError,
}

/// `episodes` T rollouts of `policy` (the cell's) in the scenes of [`policy_scenes`],
/// and their traces.
pub fn policy_paths(
    policy: &mut DiffusionPolicy,
    cell: &Cell<Method>,
    demo_scenes: bool,
    episodes: usize,
) -> anyhow::Result<PolicyPaths> {
    let PolicyScenes { seeds, scenes, forced } = policy_scenes(policy, cell, demo_scenes, episodes)?;
    let mut logs = EpisodeLogs::<InkLog>::new(seeds.len());
    let rollouts = crate::rollouts::rollouts_observed(policy, cell.task, Setting::T, &seeds, Some(&mut logs));
    let traces = policy_traces(&rollouts, Setting::T, &seeds);
    let timelines = logs.0.iter().map(InkLog::timeline).collect();
    Ok(PolicyPaths { method: cell.driver, scenes, rollouts, traces, timelines, forced })
}

impl PolicyPaths {
    pub fn success(&self) -> f64 {
        let n = self.rollouts.iter().filter(|r| r.outcome == Outcome::Success).count();
        n as f64 / self.rollouts.len() as f64
    }

    /// The `q`-quantile of the episodes' coverage (their progress).
    pub fn coverage_quantile(&self, q: f64) -> f64 {
        quantile(self.rollouts.iter().map(|r| r.progress), q)
    }

    /// The row `bench calibrate --json` prints for the policy of run folder `run`.
    pub fn to_json(&self, run: &Path) -> serde_json::Value {
        json!({
            "method": self.method.as_str(),
            "run": run.display().to_string(),
            "scenes": self.scenes,
            "episodes": self.rollouts.len(),
            "success": self.success(),
            "coverage_p10": self.coverage_quantile(0.1),
            "coverage_median": self.coverage_quantile(0.5),
            "path": median_trace(&self.traces).to_json(),
            "ink": ink_summary(&self.timelines).to_json(),
            "teacher_forced": self.forced.to_json(),
        })
    }
}

/// The tip's path of arm 0 of `rollout` in the task frame `frame`.
pub fn tips(rollout: &Rollout, frame: &Pose) -> Vec<Vector3<f64>> {
    let inverse = frame.inverse();
    rollout.ee_trajectory.iter().map(|arms| (inverse * arms[0]).translation.vector).collect()
}

/// One episode's ink, as the criterion reads it.
#[derive(Debug, Clone, Copy)]
pub struct Ink {
    /// Fraction of the target with ink within 2 mm.
    pub coverage: f64,
    /// Symmetric chamfer distance, ink to target (m).
    pub chamfer: f64,
}

impl Ink {
    /// Whether it passes `thresholds` (coverage at least, chamfer at most).
    pub fn passes(&self, thresholds: Thresholds) -> bool {
        self.coverage >= thresholds.coverage && self.chamfer <= thresholds.chamfer
    }
}

/// A success criterion of the calligraphy task.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Thresholds {
    pub coverage: f64,
    /// m.
    pub chamfer: f64,
}

impl Thresholds {
    /// The task's present criterion.
    pub fn present() -> Self {
        Self { coverage: SUCCESS_COVERAGE, chamfer: SUCCESS_CHAMFER }
    }
}

/// What the criterion reads at one moment of an episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InkAt {
    /// Fraction of the target with ink within 2 mm.
    pub coverage: f64,
    /// The chamfer's two parts (m, `Calligraphy::chamfer_parts`): the ink's mean
    /// distance to the strokes (ink laid off them) and the strokes' to the ink.
    pub stray: f64,
    pub missing: f64,
}

impl InkAt {
    pub fn of(c: &Calligraphy) -> Self {
        let (stray, missing) = c.chamfer_parts();
        Self { coverage: c.coverage(), stray, missing }
    }

    pub fn chamfer(&self) -> f64 {
        0.5 * (self.stray + self.missing)
    }
}

/// The ink before every control step and at the end (an [`EpisodeLog`]; entry k
/// after k steps): whether and when an episode that failed met the criterion's parts.
#[derive(Debug, Clone, Default)]
pub struct InkLog(pub Vec<InkAt>);

impl EpisodeLog for InkLog {
    fn observe(&mut self, episode: &Episode) {
        let c = episode.task.as_any().downcast_ref::<Calligraphy>().expect("a calligraphy episode");
        self.0.push(InkAt::of(c));
    }
}

/// One episode's [`InkLog`] read against the task's criterion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InkTimeline {
    /// The first step after which the coverage reached [`SUCCESS_COVERAGE`], and the ink then.
    pub covered: Option<(usize, InkAt)>,
    /// The least chamfer (m) after any step at that coverage (infinite if none): what
    /// the episode would have scored had it stopped at its best moment.
    pub best_covered_chamfer: f64,
    /// The ink at the end.
    pub end: InkAt,
}

impl InkLog {
    pub fn timeline(&self) -> InkTimeline {
        let covered = |i: &InkAt| i.coverage >= SUCCESS_COVERAGE;
        InkTimeline {
            covered: self.0.iter().enumerate().find(|(_, i)| covered(i)).map(|(k, i)| (k, *i)),
            best_covered_chamfer: self
                .0
                .iter()
                .filter(|i| covered(i))
                .map(InkAt::chamfer)
                .fold(f64::INFINITY, f64::min),
            end: *self.0.last().expect("observed at least at the start and the end"),
        }
    }
}

/// Over episodes' [`InkTimeline`]s: the share whose coverage reached the criterion's,
/// the medians of the step it did and of the chamfer's parts then (over those
/// episodes), the share a stop at its best covered step would pass, and the medians
/// of the parts at the end.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InkSummary {
    pub covered: f64,
    pub covered_at: f64,
    pub stray_then: f64,
    pub missing_then: f64,
    pub best_stop_passes: f64,
    pub stray_end: f64,
    pub missing_end: f64,
}

pub fn ink_summary(timelines: &[InkTimeline]) -> InkSummary {
    let share = |f: &dyn Fn(&InkTimeline) -> bool| {
        timelines.iter().filter(|t| f(t)).count() as f64 / timelines.len().max(1) as f64
    };
    let then = |f: fn(&InkAt) -> f64| quantile(timelines.iter().filter_map(|t| t.covered).map(|(_, i)| f(&i)), 0.5);
    InkSummary {
        covered: share(&|t| t.covered.is_some()),
        covered_at: quantile(timelines.iter().filter_map(|t| t.covered).map(|(k, _)| k as f64), 0.5),
        stray_then: then(|i| i.stray),
        missing_then: then(|i| i.missing),
        best_stop_passes: share(&|t| t.best_covered_chamfer <= SUCCESS_CHAMFER),
        stray_end: quantile(timelines.iter().map(|t| t.end.stray), 0.5),
        missing_end: quantile(timelines.iter().map(|t| t.end.missing), 0.5),
    }
}

impl InkSummary {
    pub fn to_json(&self) -> serde_json::Value {
        json!({
            "covered": self.covered,
            "covered_at_step": self.covered_at,
            "stray_then_mm": 1e3 * self.stray_then,
            "missing_then_mm": 1e3 * self.missing_then,
            "best_stop_passes": self.best_stop_passes,
            "stray_end_mm": 1e3 * self.stray_end,
            "missing_end_mm": 1e3 * self.missing_end,
        })
    }
}

/// The expert's episodes at one error size.
#[derive(Debug, Clone)]
pub struct Level {
    /// Path error, RMS per axis (m).
    pub rms: f64,
    pub axes: ErrorAxes,
    pub inks: Vec<Ink>,
    /// The episodes' paths and their ink step by step, in the same order.
    pub traces: Vec<Trace>,
    pub timelines: Vec<InkTimeline>,
}

/// Episodes `0 … episodes − 1` of base seed `seed` (T), traced by the expert with
/// a path error of `rms` metres on each of `axes`, drawn from its episode's seed.
pub fn level(rms: f64, axes: ErrorAxes, episodes: usize, seed: u64) -> Level {
    let (inks, paths): (Vec<Ink>, Vec<(Trace, InkTimeline)>) = (0..episodes)
        .into_par_iter()
        .map(|i| {
            let mut ep = Episode::new(Box::new(Calligraphy::new()), Setting::T, eval_seed(seed, i));
            let mut expert = scripted_demos::experts::calligraphy_expert_with_path_error(rms, axes);
            let mut log = InkLog::default();
            let r = rollout(&mut ep, &mut *expert, false, |ep, _, _| log.observe(ep));
            log.observe(&ep);
            let c = ep.task.as_any().downcast_ref::<Calligraphy>().expect("a calligraphy episode");
            (
                Ink { coverage: c.coverage(), chamfer: c.chamfer() },
                (trace(&tips(&r, &ep.world().frame)), log.timeline()),
            )
        })
        .unzip();
    let (traces, timelines) = paths.into_iter().unzip();
    Level { rms, axes, inks, traces, timelines }
}

/// The traces of a policy's calligraphy rollouts (`rollouts[i]` of episode seed
/// `seeds[i]` in `setting`), each in its episode's task frame.
pub fn policy_traces(rollouts: &[Rollout], setting: Setting, seeds: &[u64]) -> Vec<Trace> {
    rollouts
        .iter()
        .zip(seeds)
        .map(|(r, &s)| trace(&tips(r, &Episode::new(Box::new(Calligraphy::new()), setting, s).world().frame)))
        .collect()
}

/// Medians over episodes of each of a trace's measures, the row `bench calibrate` prints.
pub fn median_trace(traces: &[Trace]) -> Trace {
    let m = |f: fn(&Trace) -> f64| quantile(traces.iter().map(f).filter(|v| !v.is_nan()), 0.5);
    Trace {
        steps: m(|t| t.steps as f64) as usize,
        pressed: m(|t| t.pressed),
        lateral_rms: m(|t| t.lateral_rms),
        lateral_rigid_rms: m(|t| t.lateral_rigid_rms),
        misplaced_by: m(|t| t.misplaced_by),
        misturned_by: m(|t| t.misturned_by),
        depth: m(|t| t.depth),
        reached: m(|t| t.reached),
        lifted: m(|t| t.lifted),
        strayed: m(|t| t.strayed),
        missed: m(|t| t.missed),
    }
}

impl Trace {
    /// The measures as JSON, lengths in mm.
    pub fn to_json(&self) -> serde_json::Value {
        json!({
            "steps": self.steps,
            "pressed": self.pressed,
            "lateral_rms_mm": 1e3 * self.lateral_rms,
            "lateral_rigid_rms_mm": 1e3 * self.lateral_rigid_rms,
            "misplaced_by_mm": 1e3 * self.misplaced_by,
            "misturned_by_deg": self.misturned_by.to_degrees(),
            "depth_mm": 1e3 * self.depth,
            "reached": self.reached,
            "lifted": self.lifted,
            "strayed": self.strayed,
            "missed": self.missed,
        })
    }
}

/// The `q`-quantile (0 ≤ q ≤ 1) of `v`, the nearest rank below; NaN when `v` is empty.
pub fn quantile(v: impl Iterator<Item = f64>, q: f64) -> f64 {
    let mut v: Vec<f64> = v.collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).floor() as usize]
}

impl Level {
    pub fn coverage_quantile(&self, q: f64) -> f64 {
        quantile(self.inks.iter().map(|i| i.coverage), q)
    }

    pub fn chamfer_quantile(&self, q: f64) -> f64 {
        quantile(self.inks.iter().map(|i| i.chamfer), q)
    }

    /// The share of episodes that pass `thresholds`.
    pub fn pass_rate(&self, thresholds: Thresholds) -> f64 {
        self.inks.iter().filter(|i| i.passes(thresholds)).count() as f64 / self.inks.len() as f64
    }

    /// The thresholds this level's paths pass in `share` of episodes on each
    /// measure alone: coverage at its (1 − share)-quantile, rounded down to a
    /// percent, and chamfer at its share-quantile, rounded up to 0.1 mm.
    pub fn thresholds(&self, share: f64) -> Thresholds {
        Thresholds {
            // The 1e-9 keeps a quantile that is already a round figure from moving by a
            // step on its rounding error.
            coverage: (100.0 * self.coverage_quantile(1.0 - share) + 1e-9).floor() / 100.0,
            chamfer: (1e4 * self.chamfer_quantile(share) - 1e-9).ceil() / 1e4,
        }
    }

    /// The row `bench calibrate --json` prints, with the pass rate under each of `criteria`.
    pub fn to_json(&self, criteria: &[(&str, Thresholds)]) -> serde_json::Value {
        let mut v = json!({
            "rms_mm": 1e3 * self.rms,
            "axes": self.axes.as_str(),
            "path": median_trace(&self.traces).to_json(),
            "ink": ink_summary(&self.timelines).to_json(),
            "episodes": self.inks.len(),
            "coverage_p10": self.coverage_quantile(0.1),
            "coverage_median": self.coverage_quantile(0.5),
            "chamfer_median_mm": 1e3 * self.chamfer_quantile(0.5),
            "chamfer_p90_mm": 1e3 * self.chamfer_quantile(0.9),
        });
        for (name, t) in criteria {
            v[format!("pass_{name}")] = self.pass_rate(*t).into();
        }
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The criterion holds what its calibration says (`tasks::calligraphy`): on 20
    /// episodes of seeds it was not read off, the exact expert always passes, paths
    /// 2 mm RMS off pass about 90% of the time (at least 14 of 20: a binomial floor
    /// at p = 0.9, z ≈ 2.2) and paths 4 mm off almost never (at most 2 of 20).
    #[test]
    fn the_criterion_passes_the_tolerated_error_and_fails_twice_it() {
        let t = Thresholds::present();
        let passes = |rms: f64| {
            let l = level(rms, ErrorAxes::All, 20, 7);
            l.inks.iter().filter(|i| i.passes(t)).count()
        };
        assert_eq!(passes(0.0), 20);
        let tolerated = passes(0.002);
        assert!(tolerated >= 14, "{tolerated} of 20 at 2 mm");
        let twice = passes(0.004);
        assert!(twice <= 2, "{twice} of 20 at 4 mm");
    }

    /// A path along the first stroke reaches its samples pressed, lifts over them 1 cm
    /// up, strays from them 5 mm aside, and misses every other stroke's.
    #[test]
    fn a_trace_names_where_each_target_sample_went() {
        let stroke = &tasks::calligraphy::strokes()[0];
        let share = {
            let on = target_samples().iter().filter(|&&t| segment_distance(t, stroke[0], stroke[1]) < 1e-9).count();
            on as f64 / target_samples().len() as f64
        };
        let along = (stroke[1] - stroke[0]).normalize();
        let path = |offset: f64, z: f64| {
            let side = Vector2::new(-along.y, along.x) * offset;
            let mut tips = vec![Vector3::new(stroke[0].x, stroke[0].y, 0.1)];
            tips.extend((0..=20).map(|i| {
                let p = stroke[0] + (stroke[1] - stroke[0]) * (i as f64 / 20.0) + side;
                Vector3::new(p.x, p.y, z)
            }));
            trace(&tips)
        };
        let pressed = path(0.0, PAPER_TOP - 0.003);
        assert!((pressed.reached - share).abs() < 0.02, "{pressed:?} against {share}");
        assert_eq!((pressed.steps, pressed.pressed), (21, 1.0));
        assert!(pressed.lateral_rms < 1e-9 && (pressed.depth - 0.003).abs() < 1e-12);
        let lifted = path(0.0, PAPER_TOP + 0.01);
        assert_eq!((lifted.reached, lifted.pressed), (0.0, 0.0));
        assert!((lifted.lifted - pressed.reached).abs() < 1e-12 && lifted.lateral_rms.is_nan());
        let aside = path(0.005, PAPER_TOP - 0.003);
        assert!((aside.lateral_rms - 0.005).abs() < 1e-9, "{aside:?}");
        assert!(aside.reached < 0.02 && (aside.strayed - pressed.reached).abs() < 0.02, "{aside:?}");
        for t in [pressed, lifted, aside] {
            assert!((t.reached + t.lifted + t.strayed + t.missed - 1.0).abs() < 1e-12);
            assert!(t.missed > 0.5, "the other strokes are missed: {t:?}");
        }
    }

    /// Target samples moved by a known rigid motion are put back by the fit: the
    /// motion found is its inverse and nothing is left.
    #[test]
    fn the_rigid_fit_undoes_a_misplaced_character() {
        let (angle, shift) = (3f64.to_radians(), Vector2::new(0.004, -0.003));
        let r = nalgebra::Rotation2::new(angle);
        let moved: Vec<_> = target_samples().iter().map(|&p| r * p + shift).collect();
        let fit = rigid_fit(&moved);
        assert!((fit.angle + angle).abs() < 1e-6, "{fit:?}");
        assert!((fit.shift + r.inverse() * shift).norm() < 1e-6, "{fit:?}");
        assert!(fit.rms < 1e-6, "{fit:?}");
        assert!(rigid_fit(&[]).rms.is_nan());
    }

    /// The exact expert's trace agrees with the task's own coverage.
    #[test]
    fn the_exact_expert_reaches_every_sample() {
        // The episode ends as the criterion passes, so the rest of the last stroke
        // stays unreached.
        let l = level(0.0, ErrorAxes::All, 4, 7);
        for (ink, t) in l.inks.iter().zip(&l.traces) {
            assert!(ink.passes(Thresholds::present()), "{ink:?}");
            assert!((t.reached - ink.coverage).abs() < 0.03, "{t:?} against {ink:?}");
            assert!(t.lateral_rms < 5e-4 && (t.depth - 0.003).abs() < 5e-4, "{t:?}");
            assert!(t.lateral_rigid_rms <= t.lateral_rms + 1e-9 && t.misplaced_by < 5e-4, "{t:?}");
        }
        // Its ink log ends where the episode did, on a passing chamfer.
        for (ink, t) in l.inks.iter().zip(&l.timelines) {
            assert_eq!((t.end.coverage, t.end.chamfer()), (ink.coverage, ink.chamfer));
            assert!(t.best_covered_chamfer <= SUCCESS_CHAMFER && t.covered.is_some(), "{t:?}");
        }
    }

    /// An ink log read against the criterion: when the coverage first passed and the
    /// best stop after it; over episodes, shares and medians as stated.
    #[test]
    fn an_ink_log_finds_the_first_covered_step_and_the_best_stop() {
        let at = |coverage, stray_mm: f64, missing_mm: f64| InkAt {
            coverage,
            stray: 1e-3 * stray_mm,
            missing: 1e-3 * missing_mm,
        };
        let passing = InkLog(vec![at(0.5, 1.0, 9.0), at(0.86, 2.0, 3.0), at(0.9, 2.5, 1.5), at(0.9, 6.0, 1.5)]);
        let t = passing.timeline();
        assert_eq!(t.covered, Some((1, at(0.86, 2.0, 3.0))));
        assert!((t.best_covered_chamfer - 2.0e-3).abs() < 1e-12 && t.end == at(0.9, 6.0, 1.5));
        let never = InkLog(vec![at(0.2, 1.0, 9.0), at(0.8, 2.0, 3.0)]).timeline();
        assert_eq!((never.covered, never.best_covered_chamfer), (None, f64::INFINITY));
        let m = ink_summary(&[t, never]);
        assert_eq!((m.covered, m.covered_at, m.best_stop_passes), (0.5, 1.0, 0.5));
        assert!((m.stray_then - 2e-3).abs() < 1e-12 && (m.missing_then - 3e-3).abs() < 1e-12);
        // Medians of two, the nearest rank below: the smaller.
        assert!((m.stray_end - 2e-3).abs() < 1e-12 && (m.missing_end - 1.5e-3).abs() < 1e-12, "{m:?}");
    }

    #[test]
    fn thresholds_are_read_off_the_quantiles_and_rounded_outward() {
        let inks =
            (0..10).map(|i| Ink { coverage: 0.90 + 0.005 * i as f64, chamfer: 0.001 + 1e-4 * i as f64 }).collect();
        let l = Level { rms: 0.0, axes: ErrorAxes::All, inks, traces: Vec::new(), timelines: Vec::new() };
        let t = l.thresholds(0.9);
        // Coverage's 10th percentile (nearest rank below: the lowest of 10) and chamfer's 90th (the 9th).
        assert_eq!(t.coverage, 0.90);
        assert!((t.chamfer - 0.0018).abs() < 1e-12, "{}", t.chamfer);
        assert_eq!(l.pass_rate(t), 0.9);
    }
}
