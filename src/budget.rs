//! Each trained method's budget over a folder's cells (`bench table --budget`): what
//! it reads (points of how many frames), its parameters, its schedule and the time its
//! cells took to train. Beside the result tables it says whether two methods were
//! compared at matched inputs and at what cost.

use anyhow::{Context, Result};
use policy::config::RunConfig;
use policy::data::{Fitted, Normalizer};
use results::cell::CellResult;
use results::table::{METHOD_ORDER, method_title};
use std::collections::btree_map::Entry;
use std::collections::{BTreeMap, BTreeSet};

/// A recorded training time below this was a run that found its checkpoint already
/// trained (the cell was evaluated again from it): not a training time.
pub const UNTIMED_BELOW_S: f64 = 60.0;

/// One method's budget over the cells of a folder.
#[derive(Debug, Clone, PartialEq)]
pub struct Budget {
    pub method: String,
    /// Points of each observed cloud the network reads, and the frames it observes.
    pub reads: BTreeSet<(usize, usize)>,
    /// Parameters of its network, by the task's arm count.
    pub parameters: BTreeMap<usize, i64>,
    /// The tasks of its cells, by their training steps (the fold trains longer at `small`).
    pub steps: BTreeMap<usize, BTreeSet<String>>,
    /// Seconds each timed cell trained, ascending.
    pub train_seconds: Vec<f64>,
    pub cells: usize,
    /// The training seeds of its cells, by task and demo count.
    pub seeds: BTreeMap<(String, usize), BTreeSet<u64>>,
}

/// The budget of every trained method in `cells`, in the tables' row order (scripted
/// drivers have none and are left out).
pub fn budgets(cells: &[CellResult]) -> Result<Vec<Budget>> {
    let mut by_method: BTreeMap<String, Budget> = BTreeMap::new();
    // Arms per task, each task built once (a garment task builds its cloth).
    let mut arms_of: BTreeMap<String, usize> = BTreeMap::new();
    for cell in cells {
        let Some(run) = cell.config.get("run") else { continue };
        let key = &cell.key;
        let name = || format!("{} {} n{} s{}", key.task, key.method, key.demos, key.seed);
        let run: RunConfig =
            serde_json::from_value(run.clone()).with_context(|| format!("cell {}: its config.run", name()))?;
        let arms = match arms_of.entry(key.task.clone()) {
            Entry::Occupied(e) => *e.get(),
            Entry::Vacant(e) => {
                let task: tasks::registry::TaskName =
                    key.task.parse().map_err(|e| anyhow::anyhow!("cell {}: {e}", name()))?;
                *e.insert(task.make().spec().arms)
            }
        };
        let b = by_method.entry(key.method.clone()).or_insert_with(|| Budget {
            method: key.method.clone(),
            reads: BTreeSet::new(),
            parameters: BTreeMap::new(),
            steps: BTreeMap::new(),
            train_seconds: Vec::new(),
            cells: 0,
            seeds: BTreeMap::new(),
        });
        b.cells += 1;
        b.seeds.entry((key.task.clone(), key.demos)).or_default().insert(key.seed);
        b.reads.insert((run.model.points(), run.horizons.obs()));
        b.steps.entry(run.train.steps).or_default().insert(key.task.clone());
        if let std::collections::btree_map::Entry::Vacant(slot) = b.parameters.entry(arms) {
            slot.insert(parameters(&run, arms).with_context(|| format!("cell {}", name()))?);
        }
        if let Some(t) = cell.timings.get("train").and_then(|t| t.as_f64()).filter(|&t| t >= UNTIMED_BELOW_S) {
            b.train_seconds.push(t);
        }
    }
    let mut rows: Vec<Budget> = by_method.into_values().collect();
    for b in &mut rows {
        b.train_seconds.sort_by(f64::total_cmp);
    }
    rows.sort_by_key(|b| METHOD_ORDER.iter().position(|m| *m == b.method).unwrap_or(METHOD_ORDER.len()));
    Ok(rows)
}

/// The parameter count of `run`'s network for a task of `arms` arms. The count does
/// not depend on the values fitted on the data, so neutral ones stand in for them.
pub fn parameters(run: &RunConfig, arms: usize) -> Result<i64> {
    let dim = arms * sim::arm_row::WIDTH;
    let zeros = |c: usize| tch::Tensor::zeros([1, c as i64], (tch::Kind::Float, tch::Device::Cpu));
    let normalizer = Normalizer::fit(&zeros(6), &zeros(dim), &zeros(dim));
    let fitted = Fitted { target_norm: Some(1.0), translation_range: Some(1.0), ..Fitted::default() };
    let net = run.network(dim, &normalizer, &fitted, tch::Device::Cpu, 0).map_err(anyhow::Error::msg)?;
    Ok(net.parameter_count())
}

/// The budgets as a Markdown table.
pub fn render(rows: &[Budget]) -> String {
    let join = |items: Vec<String>| items.join(", ");
    let mut out = String::from(
        "| method | points × frames read | parameters | training steps | training time per cell, s: median (range, timed cells) | cells: task, demos where several (training seeds) |\n|---|---|---|---|---|---|\n",
    );
    for b in rows {
        let reads = join(b.reads.iter().map(|(p, f)| format!("{p} × {f}")).collect());
        let single = b.parameters.len() == 1;
        let parameters = join(
            b.parameters
                .iter()
                .map(|(arms, n)| {
                    if single {
                        thousands(*n)
                    } else {
                        format!("{} ({arms} arm{})", thousands(*n), if *arms == 1 { "" } else { "s" })
                    }
                })
                .collect(),
        );
        let steps = render_steps(&b.steps);
        let time = match b.train_seconds.as_slice() {
            [] => "–".to_string(),
            t => format!("{:.0} ({:.0}–{:.0}, {} of {})", median(t), t[0], t[t.len() - 1], t.len(), b.cells),
        };
        let seeds = |s: &BTreeSet<u64>| s.iter().map(u64::to_string).collect::<Vec<_>>().join(", ");
        // The demo count is named only for a method whose cells have several.
        let several = b.seeds.keys().map(|(_, d)| d).collect::<BTreeSet<_>>().len() > 1;
        let cells = join(
            b.seeds
                .iter()
                .map(
                    |((task, d), s)| {
                        if several { format!("{task} n{d} ({})", seeds(s)) } else { format!("{task} ({})", seeds(s)) }
                    },
                )
                .collect(),
        );
        out.push_str(&format!(
            "| {} | {reads} | {parameters} | {steps} | {time} | {cells} |\n",
            method_title(&b.method)
        ));
    }
    out
}

/// `6000`, or with several schedules each one's tasks, the most common last as
/// "elsewhere": `12000 on fold_garment, 6000 elsewhere`.
fn render_steps(steps: &BTreeMap<usize, BTreeSet<String>>) -> String {
    let mut by_share: Vec<(&usize, &BTreeSet<String>)> = steps.iter().collect();
    by_share.sort_by_key(|(s, tasks)| (std::cmp::Reverse(tasks.len()), **s));
    match by_share.split_first() {
        None => "–".into(),
        Some(((only, _), [])) => only.to_string(),
        Some(((common, _), rest)) => {
            let others: Vec<String> = rest
                .iter()
                .map(|(s, tasks)| format!("{s} on {}", tasks.iter().cloned().collect::<Vec<_>>().join(", ")))
                .collect();
            format!("{}, {common} elsewhere", others.join(", "))
        }
    }
}

/// The median of ascending `sorted` (not empty).
fn median(sorted: &[f64]) -> f64 {
    let n = sorted.len();
    if n % 2 == 1 { sorted[n / 2] } else { (sorted[n / 2 - 1] + sorted[n / 2]) / 2.0 }
}

/// `n` with thin spaces between groups of three digits (1 234 567).
fn thousands(n: i64) -> String {
    let digits = n.to_string();
    let mut out = String::new();
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push('\u{2009}');
        }
        out.push(c);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use policy::config::{Method, ModelConfig, Size};
    use results::cell::CellKey;
    use serde_json::json;

    /// A cell of `method` (or a scripted driver's, with no run) that trained for `train_s`.
    fn cell(task: &str, method: &str, seed: u64, train_s: f64) -> CellResult {
        let run = method.parse::<Method>().ok().map(|m| RunConfig::preset(m, Size::Small));
        CellResult {
            format_version: results::cell::FORMAT_VERSION,
            key: CellKey { task: task.into(), method: method.into(), demos: 25, seed },
            config: run.map_or(json!({}), |r| json!({ "run": r })),
            git_revision: "test".into(),
            trained_by: Vec::new(),
            timings: [("train".to_string(), json!(train_s))].into_iter().collect(),
            settings: Vec::new(),
        }
    }

    #[test]
    fn budgets_read_the_cells_configs_count_parameters_and_skip_untimed_trainings() {
        let mut fifty = cell("open_door", "etseed", 101, 1600.0);
        fifty.key.demos = 50;
        let cells = [
            cell("open_door", "etseed", 100, 1500.0),
            fifty,
            cell("open_door", "equibot", 100, 3000.0),
            cell("open_door", "equibot", 101, 0.3),
            cell("fold_garment", "equibot", 100, 4000.0),
            cell("open_door", "expert", 100, 0.0),
        ];
        let rows = budgets(&cells).unwrap();
        assert_eq!(rows.iter().map(|b| b.method.as_str()).collect::<Vec<_>>(), ["equibot", "etseed"]);
        let (equibot, etseed) = (&rows[0], &rows[1]);
        assert_eq!(equibot.reads, BTreeSet::from([(128, 2)]));
        assert_eq!(etseed.reads, BTreeSet::from([(64, 1)]));
        assert_eq!((equibot.cells, equibot.train_seconds.as_slice()), (3, &[3000.0, 4000.0][..]));
        assert_eq!(
            equibot.steps,
            BTreeMap::from([(6000, BTreeSet::from(["fold_garment".into(), "open_door".into()]))])
        );
        // The count is the network's own: one arm's, and a larger one for two arms.
        let run = RunConfig::preset(Method::Equibot, Size::Small);
        let ModelConfig::Equibot(config) = &run.model else { panic!("an EquiBot network") };
        let vs = tch::nn::VarStore::new(tch::Device::Cpu);
        let _net = policy::equibot::Equibot::new(vs.root(), config, run.horizons, sim::arm_row::WIDTH, 1.0);
        let direct: i64 = vs.variables().values().map(|t| t.numel() as i64).sum();
        assert_eq!(equibot.parameters[&1], direct);
        assert!(equibot.parameters[&2] > equibot.parameters[&1]);
        let text = render(&rows);
        assert!(text.contains("| EquiBot | 128 × 2 | "), "{text}");
        assert!(text.contains("(1 arm), ") && text.contains("(2 arms)"), "{text}");
        assert!(
            text.contains("| 6000 | 3500 (3000–4000, 2 of 3) | fold_garment (100), open_door (100, 101) |"),
            "{text}"
        );
        assert!(text.contains("| ET-SEED (EE frame) | 64 × 1 | "), "{text}");
        // Cells at two demo counts name each count's seeds.
        assert!(text.contains("| open_door n25 (100), open_door n50 (101) |"), "{text}");
    }

    #[test]
    fn a_method_on_two_schedules_names_the_tasks_of_the_rarer() {
        let mut fold = cell("fold_garment", "dp3", 100, 2000.0);
        fold.config["run"]["train"]["steps"] = 12000.into();
        let cells = [cell("open_door", "dp3", 100, 900.0), cell("rotate_triangle", "dp3", 100, 900.0), fold];
        let text = render(&budgets(&cells).unwrap());
        assert!(text.contains("| 12000 on fold_garment, 6000 elsewhere | "), "{text}");
    }

    #[test]
    fn a_cell_with_a_bad_run_configuration_is_named() {
        let mut c = cell("open_door", "dp3", 100, 900.0);
        c.config["run"]["train"]["learning_rate"] = 1.0.into();
        let err = format!("{:#}", budgets(&[c]).unwrap_err());
        assert!(err.contains("cell open_door dp3 n25 s100") && err.contains("learning_rate"), "{err}");
    }

    #[test]
    fn thousands_are_grouped() {
        assert_eq!(thousands(5), "5");
        assert_eq!(thousands(1234567), "1\u{2009}234\u{2009}567");
        assert_eq!(thousands(123456), "123\u{2009}456");
    }
}
