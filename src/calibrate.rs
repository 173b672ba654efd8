//! `bench calibrate`: calligraphy's success thresholds, set from the expert's own
//! paths traced with smooth errors of known size
//! ([`scripted_demos::experts::PathError`]), never from a method's results. See
//! `tasks::calligraphy` for the rule that names the tolerated error.

use rayon::prelude::*;
use serde_json::json;
use tasks::calligraphy::{Calligraphy, SUCCESS_CHAMFER, SUCCESS_COVERAGE};
use tasks::{Episode, Setting, eval_seed, rollout};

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

/// The expert's episodes at one error size.
#[derive(Debug, Clone)]
pub struct Level {
    /// Path error, RMS per axis (m).
    pub rms: f64,
    pub inks: Vec<Ink>,
}

/// Episodes `0 … episodes − 1` of base seed `seed` (T), traced by the expert with
/// a path error of `rms` metres per axis, each drawn from its episode's seed.
pub fn level(rms: f64, episodes: usize, seed: u64) -> Level {
    let inks = (0..episodes)
        .into_par_iter()
        .map(|i| {
            let mut ep = Episode::new(Box::new(Calligraphy::new()), Setting::T, eval_seed(seed, i));
            let mut expert = scripted_demos::experts::calligraphy_expert_with_path_error(rms);
            rollout(&mut ep, &mut *expert, false, |_, _, _| {});
            let c = ep.task.as_any().downcast_ref::<Calligraphy>().expect("a calligraphy episode");
            Ink { coverage: c.coverage(), chamfer: c.chamfer() }
        })
        .collect();
    Level { rms, inks }
}

/// The `q`-quantile (0 ≤ q ≤ 1) of `v`, the nearest rank below.
fn quantile(v: impl Iterator<Item = f64>, q: f64) -> f64 {
    let mut v: Vec<f64> = v.collect();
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
            let l = level(rms, 20, 7);
            l.inks.iter().filter(|i| i.passes(t)).count()
        };
        assert_eq!(passes(0.0), 20);
        let tolerated = passes(0.002);
        assert!(tolerated >= 14, "{tolerated} of 20 at 2 mm");
        let twice = passes(0.004);
        assert!(twice <= 2, "{twice} of 20 at 4 mm");
    }

    #[test]
    fn thresholds_are_read_off_the_quantiles_and_rounded_outward() {
        let inks = (0..10).map(|i| Ink { coverage: 0.90 + 0.005 * i as f64, chamfer: 0.001 + 1e-4 * i as f64 }).collect();
        let l = Level { rms: 0.0, inks };
        let t = l.thresholds(0.9);
        // Coverage's 10th percentile (nearest rank below: the lowest of 10) and chamfer's 90th (the 9th).
        assert_eq!(t.coverage, 0.90);
        assert!((t.chamfer - 0.0018).abs() < 1e-12, "{}", t.chamfer);
        assert_eq!(l.pass_rate(t), 0.9);
    }
}
