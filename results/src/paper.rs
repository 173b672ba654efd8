//! The paper's own numbers (Tables 1 and 2 and the ablation), from
//! `results/paper_results.csv`, a copy of `../shared/reference/paper_results.csv`
//! built into the crate so that `bench table --paper` works from any folder.

use std::collections::HashMap;

const PAPER_CSV: &str = include_str!("../paper_results.csv");

/// Which of the paper's tables a number is from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Metric {
    /// Table 1: success rate, percent.
    Success,
    /// Table 2: SE(3) geodesic distance to the expert's trajectory.
    Geodesic,
}

/// One published figure: a mean and, where the paper gives one, a standard deviation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PaperValue {
    pub mean: f64,
    pub std: Option<f64>,
}

/// The paper's figures by (metric, task, method, setting, demos).
pub struct PaperTable {
    values: HashMap<(Metric, String, String, String, usize), PaperValue>,
}

impl PaperTable {
    /// The built-in copy of the paper's tables. The ablation rows (`ablation_success_pct`)
    /// are Table 1 figures of other methods and are read as such.
    pub fn load() -> Self {
        Self::parse(PAPER_CSV).expect("the built-in paper_results.csv parses")
    }

    fn parse(text: &str) -> Result<Self, String> {
        let mut values = HashMap::new();
        for (i, line) in text.lines().enumerate().skip(1).filter(|(_, l)| !l.trim().is_empty()) {
            let f: Vec<&str> = line.split(',').collect();
            let bad = |why: &str| format!("paper_results.csv line {}: {why}", i + 1);
            if f.len() != 7 {
                return Err(bad("expected 7 fields"));
            }
            let metric = match f[0] {
                "success_pct" | "ablation_success_pct" => Metric::Success,
                "geodesic" => Metric::Geodesic,
                other => return Err(bad(&format!("unknown metric {other}"))),
            };
            let demos = f[4].parse().map_err(|_| bad("demos is not a count"))?;
            let mean = f[5].parse().map_err(|_| bad("mean is not a number"))?;
            let std = if f[6].trim().is_empty() { None } else { Some(f[6].trim().parse().map_err(|_| bad("std"))?) };
            values.insert((metric, f[1].into(), f[2].into(), f[3].into(), demos), PaperValue { mean, std });
        }
        Ok(Self { values })
    }

    pub fn get(&self, metric: Metric, task: &str, method: &str, setting: &str, demos: usize) -> Option<PaperValue> {
        self.values.get(&(metric, task.to_string(), method.to_string(), setting.to_string(), demos)).copied()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_built_in_copy_holds_the_papers_headline_figures() {
        let p = PaperTable::load();
        let v = p.get(Metric::Success, "open_door", "etseed", "NP", 25).unwrap();
        assert_eq!((v.mean, v.std), (66.0, Some(2.74)));
        assert_eq!(p.get(Metric::Geodesic, "open_bottle_cap", "dp3", "T", 25).unwrap().mean, 0.257);
        assert_eq!(p.get(Metric::Geodesic, "open_bottle_cap", "dp3", "T", 25).unwrap().std, None);
        assert_eq!(p.get(Metric::Success, "open_door", "etseed_no_se3", "NP", 50).unwrap().mean, 24.0);
        assert!(p.get(Metric::Success, "open_door", "expert", "T", 25).is_none());
        // Every task × method × setting × demos of both tables is there.
        for task in ["open_bottle_cap", "open_door", "rotate_triangle", "calligraphy", "fold_garment", "fling_garment"]
        {
            for method in ["dp3", "dp3_aug", "equibot", "etseed"] {
                for s in ["T", "NP"] {
                    for d in [25, 50] {
                        assert!(p.get(Metric::Success, task, method, s, d).is_some(), "{task} {method} {s} {d}");
                        assert!(p.get(Metric::Geodesic, task, method, s, d).is_some(), "{task} {method} {s} {d}");
                    }
                }
            }
        }
    }

    #[test]
    fn the_copy_equals_the_shared_reference_when_it_is_there() {
        let shared = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/reference/paper_results.csv");
        if let Ok(text) = std::fs::read_to_string(shared) {
            assert_eq!(text, PAPER_CSV, "results/paper_results.csv is out of date");
        }
    }
}
