//! From cell files to table cells: per (task, method, setting, demos), the mean and
//! sample standard deviation over seeds of each seed's success rate (percent) and
//! mean geodesic distance, and the spread of the geodesic distance over rollouts
//! (what bounds a mean's sampling error). This is the CSV that `bench table
//! --format csv` prints and that a CI baseline holds.

use crate::cell::{CellResult, SETTINGS};
use crate::stats::{mean, sample_std};
use std::collections::BTreeMap;
use std::path::Path;

/// The CSV's header, in column order.
pub const CSV_HEADER: &str = "task,method,setting,demos,success_mean,success_std,geodesic_mean,geodesic_std,geodesic_rollout_std,seeds,rollouts,sim_failures";

/// One table cell.
#[derive(Debug, Clone, PartialEq)]
pub struct SummaryRow {
    pub task: String,
    pub method: String,
    pub setting: String,
    pub demos: usize,
    /// Percent.
    pub success_mean: f64,
    pub success_std: f64,
    pub geodesic_mean: f64,
    /// Over seeds, of each seed's mean.
    pub geodesic_std: f64,
    /// Over every rollout of every seed, pooled: a mean over n rollouts varies by
    /// about this / √n (the CI check's geodesic tolerance).
    pub geodesic_rollout_std: f64,
    pub seeds: usize,
    /// Rollouts per seed.
    pub rollouts: usize,
    /// Rollouts over all seeds that the simulator's watchdog ended.
    pub sim_failures: usize,
}

impl SummaryRow {
    /// Successes over all seeds (the success rates are exact fractions of `rollouts`).
    pub fn successes(&self) -> usize {
        (self.success_mean / 100.0 * self.total_rollouts() as f64).round() as usize
    }

    pub fn total_rollouts(&self) -> usize {
        self.seeds * self.rollouts
    }

    /// What names this table cell in messages.
    pub fn label(&self) -> String {
        format!("{} {} {} n{}", self.task, self.method, self.setting, self.demos)
    }
}

/// One seed's figures of a table cell: success %, each rollout's geodesic distance,
/// rollouts, simulator failures.
type SeedFigures = (f64, Vec<f64>, usize, usize);

/// Aggregates cells into table cells, sorted by task, method, setting and demos.
/// Seeds of one table cell must share their rollout count (a grid run guarantees it).
pub fn summarise(cells: &[CellResult]) -> Result<Vec<SummaryRow>, String> {
    let mut groups: BTreeMap<(String, String, usize, usize), Vec<SeedFigures>> = BTreeMap::new();
    for c in cells {
        for (si, s) in SETTINGS.iter().enumerate() {
            let Some(r) = c.setting(s) else { continue };
            let n = r.rollouts.len();
            let success = r.success_percent();
            let geodesic: Vec<f64> = r.rollouts.iter().filter_map(|x| x.geodesic).collect();
            groups.entry((c.key.task.clone(), c.key.method.clone(), si, c.key.demos)).or_default().push((
                success,
                geodesic,
                n,
                r.sim_failures(),
            ));
        }
    }
    groups
        .into_iter()
        .map(|((task, method, si, demos), seeds)| {
            let rollouts = seeds[0].2;
            let seed_geodesic: Vec<f64> = seeds.iter().map(|s| mean(&s.1)).collect();
            let pooled: Vec<f64> = seeds.iter().flat_map(|s| s.1.iter().copied()).collect();
            let row = SummaryRow {
                task,
                method,
                setting: SETTINGS[si].to_string(),
                demos,
                success_mean: mean(&seeds.iter().map(|s| s.0).collect::<Vec<_>>()),
                success_std: sample_std(&seeds.iter().map(|s| s.0).collect::<Vec<_>>()),
                geodesic_mean: mean(&seed_geodesic),
                geodesic_std: sample_std(&seed_geodesic),
                geodesic_rollout_std: sample_std(&pooled),
                seeds: seeds.len(),
                rollouts,
                sim_failures: seeds.iter().map(|s| s.3).sum(),
            };
            if seeds.iter().any(|s| s.2 != rollouts) {
                return Err(format!(
                    "{}: its seeds ran different rollout counts ({:?}); rerun them with one --rollouts",
                    row.label(),
                    seeds.iter().map(|s| s.2).collect::<Vec<_>>()
                ));
            }
            Ok(row)
        })
        .collect()
}

/// The rows as CSV (header included); numbers with enough digits to round-trip a table.
pub fn to_csv(rows: &[SummaryRow]) -> String {
    let mut s = format!("{CSV_HEADER}\n");
    for r in rows {
        s += &format!(
            "{},{},{},{},{:.4},{:.4},{:.6},{:.6},{:.6},{},{},{}\n",
            r.task,
            r.method,
            r.setting,
            r.demos,
            r.success_mean,
            r.success_std,
            r.geodesic_mean,
            r.geodesic_std,
            r.geodesic_rollout_std,
            r.seeds,
            r.rollouts,
            r.sim_failures
        );
    }
    s
}

/// Reads a summary CSV (a baseline); errors name the file, the line and the field.
pub fn read_csv(path: &Path) -> Result<Vec<SummaryRow>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    match lines.next() {
        Some((_, h)) if h.trim() == CSV_HEADER => {}
        other => {
            return Err(format!(
                "{}: line 1 is {:?}, expected the header {CSV_HEADER}",
                path.display(),
                other.map(|(_, l)| l).unwrap_or("")
            ));
        }
    }
    let columns: Vec<&str> = CSV_HEADER.split(',').collect();
    lines
        .map(|(i, line)| {
            let at = |col: usize| format!("{} line {}, field {}", path.display(), i + 1, columns[col]);
            let f: Vec<&str> = line.split(',').map(str::trim).collect();
            if f.len() != columns.len() {
                return Err(format!(
                    "{} line {}: {} fields, expected {}",
                    path.display(),
                    i + 1,
                    f.len(),
                    columns.len()
                ));
            }
            let num =
                |col: usize| f[col].parse::<f64>().map_err(|_| format!("{}: '{}' is not a number", at(col), f[col]));
            let int =
                |col: usize| f[col].parse::<usize>().map_err(|_| format!("{}: '{}' is not a count", at(col), f[col]));
            if !SETTINGS.contains(&f[2]) {
                return Err(format!("{}: '{}' is not one of {}", at(2), f[2], SETTINGS.join(", ")));
            }
            let row = SummaryRow {
                task: f[0].to_string(),
                method: f[1].to_string(),
                setting: f[2].to_string(),
                demos: int(3)?,
                success_mean: num(4)?,
                success_std: num(5)?,
                geodesic_mean: num(6)?,
                geodesic_std: num(7)?,
                geodesic_rollout_std: num(8)?,
                seeds: int(9)?,
                rollouts: int(10)?,
                sim_failures: int(11)?,
            };
            if !(0.0..=100.0).contains(&row.success_mean) {
                return Err(format!("{}: {} is not a percentage", at(4), row.success_mean));
            }
            Ok(row)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cell::tests::cell;

    #[test]
    fn seeds_aggregate_to_mean_and_sample_std() {
        let cells = vec![
            cell("open_door", "dp3", 25, 0, [13, 2], 20),
            cell("open_door", "dp3", 25, 1, [13, 2], 20),
            cell("open_door", "dp3", 25, 2, [14, 1], 20),
            cell("open_door", "dp3", 50, 0, [20, 0], 20),
        ];
        let rows = summarise(&cells).unwrap();
        assert_eq!(rows.len(), 4);
        let t25 = rows.iter().find(|r| r.setting == "T" && r.demos == 25).unwrap();
        assert!((t25.success_mean - 200.0 / 3.0).abs() < 1e-9);
        assert!((t25.success_std - sample_std(&[65.0, 65.0, 70.0])).abs() < 1e-9);
        assert!((t25.geodesic_mean - 0.2).abs() < 1e-9, "seeds' geodesic 0.1, 0.2, 0.3");
        assert!((t25.geodesic_std - 0.1).abs() < 1e-9);
        // Pooled over the 60 rollouts: 20 each at 0.1, 0.2 and 0.3.
        assert!((t25.geodesic_rollout_std - (20.0f64 * 0.02 / 59.0).sqrt()).abs() < 1e-9);
        assert_eq!((t25.seeds, t25.rollouts, t25.successes(), t25.total_rollouts()), (3, 20, 40, 60));
        let np50 = rows.iter().find(|r| r.setting == "NP" && r.demos == 50).unwrap();
        assert_eq!((np50.success_mean, np50.seeds, np50.success_std), (0.0, 1, 0.0));
    }

    #[test]
    fn seeds_with_different_rollout_counts_are_refused_by_name() {
        let cells = vec![cell("open_door", "dp3", 25, 0, [1, 1], 20), cell("open_door", "dp3", 25, 1, [1, 1], 10)];
        let e = summarise(&cells).unwrap_err();
        assert!(e.contains("open_door dp3 T n25") && e.contains("[20, 10]"), "{e}");
    }

    #[test]
    fn the_csv_round_trips_and_bad_fields_are_named() {
        let rows = summarise(&[cell("fold_garment", "equibot", 25, 0, [3, 4], 8)]).unwrap();
        let dir = std::env::temp_dir().join(format!("results-csv-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("b.csv");
        let text = to_csv(&rows);
        std::fs::write(&path, &text).unwrap();
        let back = read_csv(&path).unwrap();
        assert_eq!(to_csv(&back), text);
        assert_eq!((back[1].setting.as_str(), back[1].success_mean, back[1].rollouts), ("NP", 50.0, 8));
        std::fs::write(&path, format!("{CSV_HEADER}\nopen_door,dp3,T,25,lots,0,0.1,0,0.05,1,20,0\n")).unwrap();
        let e = read_csv(&path).unwrap_err();
        assert!(e.contains("line 2, field success_mean: 'lots' is not a number"), "{e}");
        std::fs::write(&path, "task,method\n").unwrap();
        assert!(read_csv(&path).unwrap_err().contains("expected the header"));
        std::fs::write(&path, format!("{CSV_HEADER}\nopen_door,dp3,X,25,1,0,0.1,0,0.05,1,20,0\n")).unwrap();
        assert!(read_csv(&path).unwrap_err().contains("field setting: 'X' is not one of T, NP, NPO"));
    }
}
