//! A run's cells set beside the committed reference set's (`bench run` prints this
//! after its tables). Per cell trained the way a reference cell was (the same
//! configuration but for the preset and the rollout count) and per setting: this
//! run's successes, the reference's on the same episodes (episode seeds derive from
//! the cell's seed, so a reference cell's first n episodes are a run's n), how many
//! of those episodes ended alike, and the reference's rate over all its episodes and
//! seeds. On one machine a rerun repeats the reference episode for episode; across
//! machines training is not bitwise the same, and the agreement says how far apart
//! the two policies act.

use crate::cell::{CellKey, CellResult, RolloutRecord};
use std::collections::HashMap;
use std::fmt::Write;

/// One (cell, setting) of a run with its reference.
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    pub key: CellKey,
    pub setting: String,
    /// Episodes of the run that the reference cell also ran.
    pub episodes: usize,
    /// Successes among them: this run's and the reference's.
    pub run: usize,
    pub reference: usize,
    /// Of them, how many ended alike (both succeeded or both did not).
    pub agree: usize,
    /// Mean geodesic distance over the same episodes: this run's and the reference's.
    pub run_geodesic: Option<f64>,
    pub reference_geodesic: Option<f64>,
    /// The reference over every episode of every seed trained the same way: successes,
    /// episodes, and the seeds.
    pub reference_all: (usize, usize, Vec<u64>),
}

/// Every comparison, and the run's cells that have no reference trained the same way.
#[derive(Debug, Clone, Default)]
pub struct Report {
    pub rows: Vec<Comparison>,
    pub unmatched: Vec<CellKey>,
}

/// The configuration that decides what a cell's policy is: all of it but the
/// preset's name and the rollout count.
pub fn training(cell: &CellResult) -> serde_json::Value {
    let mut c = cell.config.clone();
    if let Some(m) = c.as_object_mut() {
        m.remove("preset");
        m.remove("rollouts");
    }
    c
}

fn mean_geodesic<'a>(rollouts: impl Iterator<Item = &'a RolloutRecord>) -> Option<f64> {
    let d: Vec<f64> = rollouts.filter_map(|r| r.geodesic).collect();
    (!d.is_empty()).then(|| crate::stats::mean(&d))
}

/// Sets each of `run`'s cells beside the `reference` cell of the same key trained the same way.
pub fn compare(run: &[CellResult], reference: &[CellResult]) -> Report {
    let by_key: HashMap<&CellKey, &CellResult> = reference.iter().map(|c| (&c.key, c)).collect();
    let mut report = Report::default();
    for cell in run {
        let Some(reference_cell) = by_key.get(&cell.key).filter(|r| training(r) == training(cell)) else {
            report.unmatched.push(cell.key.clone());
            continue;
        };
        // The reference cells of every seed trained the same way, for its overall rate.
        let siblings: Vec<&CellResult> = reference
            .iter()
            .filter(|r| {
                (&r.key.task, &r.key.method, r.key.demos) == (&cell.key.task, &cell.key.method, cell.key.demos)
                    && training(r) == training(cell)
            })
            .collect();
        for s in &cell.settings {
            let Some(rs) = reference_cell.setting(&s.setting) else { continue };
            let by_seed: HashMap<u64, &RolloutRecord> = rs.rollouts.iter().map(|r| (r.episode_seed, r)).collect();
            let pairs: Vec<(&RolloutRecord, &RolloutRecord)> =
                s.rollouts.iter().filter_map(|r| by_seed.get(&r.episode_seed).map(|q| (r, *q))).collect();
            if pairs.is_empty() {
                continue;
            }
            let all: Vec<&RolloutRecord> =
                siblings.iter().filter_map(|c| c.setting(&s.setting)).flat_map(|x| &x.rollouts).collect();
            let mut seeds: Vec<u64> =
                siblings.iter().filter(|c| c.setting(&s.setting).is_some()).map(|c| c.key.seed).collect();
            seeds.sort_unstable();
            report.rows.push(Comparison {
                key: cell.key.clone(),
                setting: s.setting.clone(),
                episodes: pairs.len(),
                run: pairs.iter().filter(|(a, _)| a.success).count(),
                reference: pairs.iter().filter(|(_, b)| b.success).count(),
                agree: pairs.iter().filter(|(a, b)| a.success == b.success).count(),
                run_geodesic: mean_geodesic(pairs.iter().map(|(a, _)| *a)),
                reference_geodesic: mean_geodesic(pairs.iter().map(|(_, b)| *b)),
                reference_all: (all.iter().filter(|r| r.success).count(), all.len(), seeds),
            });
        }
    }
    report
}

fn percent(k: usize, n: usize) -> String {
    format!("{k}/{n} ({:.0}%)", 100.0 * k as f64 / n as f64)
}

fn distance(d: Option<f64>) -> String {
    d.map_or("–".to_owned(), |d| format!("{d:.3}"))
}

/// The report as a Markdown table, then a line naming the cells without a reference.
pub fn render(report: &Report, reference_dir: &str) -> String {
    let mut out = String::new();
    if !report.rows.is_empty() {
        let _ = writeln!(out, "**This run beside the reference set ({reference_dir}), episode for episode**\n");
        out.push_str("| cell | setting | this run | reference, same episodes | same outcome | distance, this run / reference | reference, every episode (seeds) |\n");
        out.push_str("|---|---|---|---|---|---|---|\n");
        for r in &report.rows {
            let (k, n, seeds) = &r.reference_all;
            let seeds = seeds.iter().map(u64::to_string).collect::<Vec<_>>().join(", ");
            let _ = writeln!(
                out,
                "| {} | {} | {} | {} | {}/{} | {} / {} | {} ({seeds}) |",
                r.key,
                r.setting,
                percent(r.run, r.episodes),
                percent(r.reference, r.episodes),
                r.agree,
                r.episodes,
                distance(r.run_geodesic),
                distance(r.reference_geodesic),
                percent(*k, *n),
            );
        }
    }
    if !report.unmatched.is_empty() {
        let names = report.unmatched.iter().map(CellKey::to_string).collect::<Vec<_>>().join("; ");
        let _ = writeln!(out, "\nNo reference cell trained the same way in {reference_dir}: {names}");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cell::tests::cell;

    #[test]
    fn the_same_episodes_are_compared_and_other_training_is_named() {
        // The run: 4 episodes, 3 T successes; the reference: 10 episodes, 2 T successes
        // among the first 4 (episode seeds 0…), and a second seed with 5 of 10.
        let run = cell("open_door", "dp3", 25, 100, [3, 0], 4);
        let reference =
            vec![cell("open_door", "dp3", 25, 100, [2, 1], 10), cell("open_door", "dp3", 25, 101, [5, 0], 10)];
        let report = compare(std::slice::from_ref(&run), &reference);
        assert!(report.unmatched.is_empty());
        let t = &report.rows[0];
        assert_eq!((t.setting.as_str(), t.episodes, t.run, t.reference, t.agree), ("T", 4, 3, 2, 3));
        assert_eq!(t.reference_all, (7, 20, vec![100, 101]));
        let np = &report.rows[1];
        assert_eq!((np.run, np.reference, np.agree), (0, 1, 3));
        let text = render(&report, "ref");
        assert!(text.contains("| open_door dp3 n25 s100 | T | 3/4 (75%) | 2/4 (50%) | 3/4 |"), "{text}");

        // Another training configuration is another policy: not compared, but named.
        let mut other = run.clone();
        other.config = serde_json::json!({"preset": "test", "run": {"steps": 1}});
        let report = compare(&[other], &reference);
        assert!(report.rows.is_empty());
        assert!(
            render(&report, "ref").contains("No reference cell trained the same way in ref: open_door dp3 n25 s100")
        );

        // The preset's name and the rollout count do not make another policy.
        let mut renamed = run;
        renamed.config = serde_json::json!({"preset": "default", "rollouts": 4});
        assert_eq!(compare(&[renamed], &reference).rows.len(), 2);
    }
}
