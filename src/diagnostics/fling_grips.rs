//! Where the fling's grips take the shirt and how far apart they carry it (`bench
//! calibrate --task fling_garment`, and `--method M` for a policy): each closing of a
//! gripper, its distance from where the expert takes that arm's shoulder (the top of
//! its seam as the cloth lies at that moment, [`FlingGarment::seam_top`]) and, of
//! what it picked, how far in the flat shirt that lies from the shoulder; and while
//! two grips hold the shirt, how far apart they are over the cloth's rest length
//! between them ([`sim::cloth::Cloth::grip_stretch`]: above 1 the cloth is taut and a
//! grip may slip), the most over the episode and at the look before its first slip.
//! Read off a policy's rollouts beside the expert's, it tells a grasp placed wrong
//! from grips carried too far apart.

use crate::diagnostics::calligraphy_criterion::quantile;
use crate::rollouts::EpisodeLog;
use serde_json::json;
use tasks::Episode;
use tasks::fling_garment::{FlingGarment, SEAM_RADIUS};

/// One closing of arm `arm`'s gripper.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Closing {
    pub arm: usize,
    /// Distance (m) of the end effector from the top of the arm's shoulder seam.
    pub off: f64,
    /// Of the particles it picked, the least distance (m) in the flat shirt from the
    /// arm's shoulder (`None`: it picked nothing); within [`SEAM_RADIUS`], the seam.
    pub from_shoulder: Option<f64>,
}

/// The grips of one fling episode, logged from its states step by step.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GripLog {
    /// Per arm: closed at the last look.
    closed: Vec<bool>,
    slips_seen: usize,
    /// The grips' stretch at the last look (`None` unless two grips held).
    last_stretch: Option<f64>,
    pub closings: Vec<Closing>,
    /// The most stretch seen while two grips held.
    pub peak_stretch: Option<f64>,
    /// The first slip: the arm that let go, and the stretch at the look before it.
    pub slip: Option<(usize, Option<f64>)>,
}

impl EpisodeLog for GripLog {
    fn observe(&mut self, episode: &Episode) {
        let task = episode.task.as_any().downcast_ref::<FlingGarment>().expect("a fling episode");
        let world = episode.world();
        if self.closed.is_empty() {
            self.closed = vec![false; world.arms.len()];
            self.slips_seen = world.slips.len();
        }
        if self.slip.is_none() && world.slips.len() > self.slips_seen {
            self.slip = Some((world.slips[self.slips_seen], self.last_stretch));
        }
        let cloth = task.cloth();
        let shoulders = task.shoulders();
        for (arm, ee) in world.arms.iter().enumerate() {
            if ee.closed && !self.closed[arm] {
                let top = cloth.x[task.seam_top(arm)];
                let off = (ee.local.translation.vector - top.cast::<f64>()).norm();
                let from_shoulder = cloth.pickers.get(arm).and_then(|p| {
                    p.held.iter().map(|&(i, _)| (cloth.mesh.rest[i] - shoulders[arm]).norm()).reduce(f64::min)
                });
                self.closings.push(Closing { arm, off, from_shoulder });
            }
            self.closed[arm] = ee.closed;
        }
        let stretch = cloth.grip_stretch();
        self.peak_stretch = self.peak_stretch.into_iter().chain(stretch).reduce(f64::max);
        self.last_stretch = stretch;
        self.slips_seen = world.slips.len();
    }
}

/// What a controller's fling episodes say of its grips.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GripSummary {
    /// Share of episodes in which both arms closed.
    pub both_closed: f64,
    /// Closings per arm and episode, all of them.
    pub closings: f64,
    /// Over each arm's first closing: the median and 90th percentile distance (m)
    /// from the top of its seam, the share that picked anything, and the share that
    /// picked its own seam.
    pub off: [f64; 2],
    pub held: f64,
    pub on_seam: f64,
    /// Over the episodes in which two grips held: the median and 90th percentile of
    /// the most stretch.
    pub peak_stretch: [f64; 2],
    /// Share of episodes with a slip, and the median stretch at the look before the first.
    pub slipped: f64,
    pub stretch_at_slip: f64,
}

/// What `logs` (one per episode) say.
pub fn summarise(logs: &[GripLog]) -> GripSummary {
    let arms = logs.iter().map(|l| l.closed.len()).max().unwrap_or(0).max(1);
    let firsts: Vec<Closing> = logs
        .iter()
        .flat_map(|l| (0..arms).filter_map(move |a| l.closings.iter().find(|c| c.arm == a).copied()))
        .collect();
    let n = logs.len().max(1) as f64;
    let share = |k: usize, of: usize| k as f64 / of.max(1) as f64;
    let offs = || firsts.iter().map(|c| c.off);
    let peaks = || logs.iter().filter_map(|l| l.peak_stretch);
    GripSummary {
        both_closed: logs.iter().filter(|l| (0..arms).all(|a| l.closings.iter().any(|c| c.arm == a))).count() as f64
            / n,
        closings: logs.iter().map(|l| l.closings.len()).sum::<usize>() as f64 / (n * arms as f64),
        off: [quantile(offs(), 0.5), quantile(offs(), 0.9)],
        held: share(firsts.iter().filter(|c| c.from_shoulder.is_some()).count(), firsts.len()),
        on_seam: share(
            firsts.iter().filter(|c| c.from_shoulder.is_some_and(|d| d <= SEAM_RADIUS)).count(),
            firsts.len(),
        ),
        peak_stretch: [quantile(peaks(), 0.5), quantile(peaks(), 0.9)],
        slipped: logs.iter().filter(|l| l.slip.is_some()).count() as f64 / n,
        stretch_at_slip: quantile(logs.iter().filter_map(|l| l.slip.and_then(|s| s.1)), 0.5),
    }
}

impl GripSummary {
    /// The JSON of these figures, lengths in mm.
    pub fn to_json(&self) -> serde_json::Value {
        let num = |x: f64| if x.is_finite() { json!(x) } else { serde_json::Value::Null };
        let mm = |m: f64| num(1e3 * m);
        json!({
            "both_closed": self.both_closed,
            "closings": self.closings,
            "grasp_off_p50_mm": mm(self.off[0]),
            "grasp_off_p90_mm": mm(self.off[1]),
            "held": self.held,
            "on_seam": self.on_seam,
            "peak_stretch_p50": num(self.peak_stretch[0]),
            "peak_stretch_p90": num(self.peak_stretch[1]),
            "slipped": self.slipped,
            "stretch_at_slip_p50": num(self.stretch_at_slip),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cell::Scripted;
    use tasks::{Setting, TaskName, eval_seed, rollout};

    /// The expert's own grips are the diagnostic's zero: each arm closes once, on the
    /// top of its seam (within the 4 mm it grasps below the particle), picks its own
    /// seam, and carries the shirt at most its rest length apart, without a slip, in
    /// the episodes where it flings.
    #[test]
    fn the_experts_grips_take_the_seam_tops_and_keep_the_shirt_slack() {
        let task: TaskName = tasks::fling_garment::NAME.parse().unwrap();
        let mut ep = Episode::new(task.make(), Setting::T, eval_seed(0, 0));
        let mut log = GripLog::default();
        let r = rollout(&mut ep, &mut *Scripted::Expert.controller(task), false, |e, _, _| log.observe(e));
        log.observe(&ep);
        assert_eq!(r.outcome, tasks::Outcome::Success, "{:?}", r.outcome);
        assert_eq!(log.closings.len(), 2, "{:?}", log.closings);
        for c in &log.closings {
            assert!(c.off < 0.01, "{c:?}");
            assert!(c.from_shoulder.is_some_and(|d| d <= SEAM_RADIUS), "{c:?}");
        }
        assert_eq!(log.slip, None);
        let peak = log.peak_stretch.expect("both grips held");
        assert!(peak > 0.5 && peak <= 1.0, "{peak}");
        let s = summarise(&[log.clone(), log]);
        assert_eq!((s.both_closed, s.closings, s.held, s.on_seam, s.slipped), (1.0, 1.0, 1.0, 1.0, 0.0));
        assert!(s.stretch_at_slip.is_nan());
    }
}
