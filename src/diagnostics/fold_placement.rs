//! Where a fold's grasps and drops land (`bench calibrate --task fold_garment
//! --method M`): each closing of a gripper belongs to the fold whose grasp point
//! for that arm (the cuff, then the hem's corner, as the cloth lies at that moment)
//! is nearest; it has its in-plane distance from that point, its height above the
//! table and whether it picked anything; and each commanded release, its distance
//! from where the ideal fold lays the point of the closing before it. Read off
//! a policy's rollouts, it says which part of the fold the policy gets wrong, on
//! the scale of the expert's placement errors of known length
//! ([`crate::diagnostics::garment_threshold`]); the exact expert's own events are its zero.

use crate::diagnostics::calligraphy_criterion::quantile;
use crate::rollouts::EpisodeLog;
use nalgebra::Vector3;
use serde_json::json;
use tasks::Episode;
use tasks::fold_garment::{FOLDS, FoldGarment, folded, grasp_points};

/// One closing of arm `arm`'s gripper, nearest to fold `fold`'s grasp point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grasp {
    pub fold: usize,
    pub arm: usize,
    /// In-plane distance (m) of the end effector from the expert's grasp point.
    pub off: f64,
    /// The end effector's height above the table (m).
    pub height: f64,
    /// Whether it picked any particle.
    pub held: bool,
}

/// One commanded release (a slip is none) of arm `arm`, after a closing of fold `fold`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Drop {
    pub fold: usize,
    pub arm: usize,
    /// In-plane distance (m) of the end effector from where the ideal fold lays the grasp point.
    pub off: f64,
}

/// The grasps and drops of one fold episode, logged from its states step by step.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GraspLog {
    /// Per arm: closed at the last look, and the fold of its last closing.
    closed: Vec<bool>,
    last_fold: Vec<Option<usize>>,
    slips_seen: usize,
    pub grasps: Vec<Grasp>,
    pub drops: Vec<Drop>,
}

/// The in-plane distance between two task-frame points.
fn planar(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    (a - b).xy().norm()
}

impl EpisodeLog for GraspLog {
    /// Reads `episode` (a fold) as it is now.
    fn observe(&mut self, episode: &Episode) {
        let task = episode.task.as_any().downcast_ref::<FoldGarment>().expect("a fold episode");
        let world = episode.world();
        if self.closed.is_empty() {
            self.closed = world.arms.iter().map(|a| a.closed).collect();
            self.last_fold = vec![None; world.arms.len()];
            self.slips_seen = world.slips.len();
            return;
        }
        let slipped = &world.slips[self.slips_seen..];
        let (g, cloth) = (&task.garment, task.cloth());
        let points = grasp_points(g);
        for (arm, ee) in world.arms.iter().enumerate() {
            let at = ee.local.translation.vector;
            let rest = |fold: usize| if arm == 0 { points[fold].0 } else { points[fold].1 };
            match (self.closed[arm], ee.closed) {
                (false, true) => {
                    let offs: [f64; FOLDS] = std::array::from_fn(|fold| {
                        let x = cloth.x[cloth.mesh.nearest(rest(fold))];
                        planar(&at, &Vector3::new(x.x as f64, x.y as f64, x.z as f64))
                    });
                    let fold = (0..FOLDS).min_by(|&a, &b| offs[a].total_cmp(&offs[b])).expect("a fold");
                    self.last_fold[arm] = Some(fold);
                    let held = task.scene().held(arm) > 0;
                    self.grasps.push(Grasp { fold, arm, off: offs[fold], height: at.z, held });
                }
                (true, false) if !slipped.contains(&arm) => {
                    if let Some(fold) = self.last_fold[arm] {
                        let target = task.on_table(folded(g, rest(fold)));
                        self.drops.push(Drop { fold, arm, off: planar(&at, &target) });
                    }
                }
                _ => {}
            }
            self.closed[arm] = ee.closed;
        }
        self.slips_seen = world.slips.len();
    }
}

/// One fold's events over a controller's episodes: each arm's first closing of the
/// fold and its first commanded release after one (an arm's first try; a policy
/// that misses may close again and again, which `closings` counts).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FoldSummary {
    pub fold: usize,
    /// Share of episodes in which both arms closed for this fold.
    pub reached: f64,
    /// Closings of this fold per arm and episode, all of them.
    pub closings: f64,
    /// Over the first closings: the median and 90th percentile in-plane offset (m),
    /// the median height (m), the share that picked anything.
    pub grasp_off: [f64; 2],
    pub grasp_height: f64,
    pub held: f64,
    /// Over the first releases: median and 90th percentile offset (m).
    pub drop_off: [f64; 2],
}

/// Per fold, what `logs` (one per episode) say.
pub fn summarise(logs: &[GraspLog]) -> Vec<FoldSummary> {
    let arms = logs.iter().map(|l| l.closed.len()).max().unwrap_or(0).max(1);
    (0..FOLDS)
        .map(|fold| {
            let first = |l: &GraspLog, arm: usize| l.grasps.iter().find(|g| g.fold == fold && g.arm == arm).copied();
            let grasps: Vec<Grasp> = logs.iter().flat_map(|l| (0..arms).filter_map(move |a| first(l, a))).collect();
            let drops: Vec<f64> = logs
                .iter()
                .flat_map(|l| (0..arms).filter_map(move |a| l.drops.iter().find(|d| d.fold == fold && d.arm == a)))
                .map(|d| d.off)
                .collect();
            let both = logs.iter().filter(|l| (0..arms).all(|a| first(l, a).is_some())).count();
            let all = logs.iter().flat_map(|l| &l.grasps).filter(|g| g.fold == fold).count();
            let q = |v: &[f64], p: f64| if v.is_empty() { f64::NAN } else { quantile(v.iter().copied(), p) };
            let offs: Vec<f64> = grasps.iter().map(|g| g.off).collect();
            let heights: Vec<f64> = grasps.iter().map(|g| g.height).collect();
            FoldSummary {
                fold,
                reached: both as f64 / logs.len().max(1) as f64,
                closings: all as f64 / (logs.len() * arms).max(1) as f64,
                grasp_off: [q(&offs, 0.5), q(&offs, 0.9)],
                grasp_height: q(&heights, 0.5),
                held: grasps.iter().filter(|g| g.held).count() as f64 / grasps.len().max(1) as f64,
                drop_off: [q(&drops, 0.5), q(&drops, 0.9)],
            }
        })
        .collect()
}

impl FoldSummary {
    /// The JSON of this fold's figures, lengths in mm.
    pub fn to_json(&self) -> serde_json::Value {
        let mm = |m: f64| if m.is_finite() { json!(1e3 * m) } else { serde_json::Value::Null };
        json!({
            "fold": self.fold,
            "reached": self.reached,
            "closings": self.closings,
            "grasp_off_p50_mm": mm(self.grasp_off[0]),
            "grasp_off_p90_mm": mm(self.grasp_off[1]),
            "grasp_height_p50_mm": mm(self.grasp_height),
            "held": self.held,
            "drop_off_p50_mm": mm(self.drop_off[0]),
            "drop_off_p90_mm": mm(self.drop_off[1]),
        })
    }
}

/// The `folds` array of `bench calibrate --json`: [`summarise`] of `logs`.
pub fn folds_json(logs: &[GraspLog]) -> serde_json::Value {
    summarise(logs).iter().map(FoldSummary::to_json).collect()
}
