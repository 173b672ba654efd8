//! `bench run`: the benchmark grid. A preset names tasks × methods × demo counts ×
//! seeds, the rollouts per setting and the training schedule; each cell trains (or,
//! for the expert, does not), evaluates T and NP and writes one result file. Cells run
//! in parallel workers; a rerun skips the cells whose files answer the same question,
//! so a killed grid resumes; `--shard i/n` takes every n-th cell for a job array.

use crate::eval;
use crate::learned::{self, Cell, TrainOptions};
use anyhow::{Context, Result, bail, ensure};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use policy::config::{Method, RunConfig, Size};
use results::cell::{CellKey, CellResult, SettingResult};
use scripted_demos::dataset::{self, DemoConfig};
use serde_json::json;
use std::collections::{BTreeSet, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;
use tasks::Setting;

/// Where a preset's results go unless `--out` says otherwise: `results/out/<preset>`.
pub fn default_out(preset: Preset) -> PathBuf {
    Path::new("results").join("out").join(preset.as_str())
}

/// The grids `bench run` knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Preset {
    /// `open_door` with the expert, `dp3` and `equibot`, short schedules: the CI gate (about 10 minutes here).
    Ci,
    /// All six tasks, all four methods and the expert, 25 demos, one seed, short schedules (about 2 hours here).
    Default,
    /// The paper's protocol and network sizes: 25 and 50 demos, 5 seeds, 20 rollouts per setting (for a GPU or a cluster).
    Paper,
}

impl Preset {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Ci => "ci",
            Self::Default => "default",
            Self::Paper => "paper",
        }
    }
}

/// A row of the grid: the scripted expert (the upper bound, trains on nothing) or a trained method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum GridMethod {
    Trained(Method),
    Expert,
}

impl GridMethod {
    /// Heaviest first (training cost per step on this CPU): the order cells start in.
    fn cost_rank(self) -> u8 {
        match self {
            Self::Trained(Method::Etseed | Method::EtseedNoEqvdiff) => 0,
            Self::Trained(Method::Equibot) => 1,
            Self::Trained(Method::Dp3Aug) => 2,
            Self::Trained(Method::Dp3 | Method::EtseedNoSe3) => 3,
            Self::Expert => 4,
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Trained(m) => m.as_str(),
            Self::Expert => "expert",
        }
    }
}

impl std::str::FromStr for GridMethod {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "expert" {
            return Ok(Self::Expert);
        }
        s.parse().map(Self::Trained).map_err(|e: String| format!("{e}, or expert"))
    }
}

/// Every n-th cell of the grid, from the i-th (1-based): `--shard i/n`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Shard {
    pub const ALL: Shard = Shard { index: 1, count: 1 };
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("'{s}' is not i/n with 1 ≤ i ≤ n (e.g. 2/4)");
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let (index, count) = (i.trim().parse().map_err(|_| bad())?, n.trim().parse().map_err(|_| bad())?);
        if index == 0 || count == 0 || index > count {
            return Err(bad());
        }
        Ok(Self { index, count })
    }
}

/// A resolved grid: the preset with the command line's overrides applied.
#[derive(Debug, Clone)]
pub struct Grid {
    pub preset: Preset,
    pub tasks: Vec<String>,
    pub methods: Vec<GridMethod>,
    pub demos: Vec<usize>,
    pub seeds: usize,
    pub rollouts: usize,
    /// Training steps of every trained method; `None`: the preset's.
    pub steps: Option<usize>,
    pub shard: Shard,
}

impl Grid {
    pub fn preset(preset: Preset) -> Self {
        let all_tasks = || tasks::TASKS.iter().map(|t| t.to_string()).collect();
        let trained = |ms: &[Method]| ms.iter().map(|&m| GridMethod::Trained(m)).collect::<Vec<_>>();
        let (tasks, mut methods, demos, seeds, rollouts) = match preset {
            Preset::Ci => (vec!["open_door".to_string()], trained(&[Method::Dp3, Method::Equibot]), vec![25], 1, 20),
            Preset::Default => (all_tasks(), trained(&Method::ALL), vec![25], 1, 20),
            Preset::Paper => (all_tasks(), trained(&Method::ALL), vec![25, 50], 5, 20),
        };
        methods.push(GridMethod::Expert);
        Self { preset, tasks, methods, demos, seeds, rollouts, steps: None, shard: Shard::ALL }
    }

    /// Networks: `small` on the CPU presets, the official sizes for `paper`.
    pub fn size(&self) -> Size {
        if self.preset == Preset::Paper { Size::Paper } else { Size::Small }
    }

    /// The training steps of `method` in this grid. The CPU presets shorten the `small`
    /// schedule (6000 steps) so that the whole grid fits its time; `paper` keeps the official one.
    pub fn steps(&self, method: Method) -> usize {
        if let Some(s) = self.steps {
            return s;
        }
        let full = RunConfig::preset(method, self.size()).train.steps;
        match (self.preset, method) {
            (Preset::Paper, _) => full,
            (_, Method::Dp3 | Method::Dp3Aug) => 2000,
            (_, Method::Equibot | Method::Etseed | Method::EtseedNoSe3 | Method::EtseedNoEqvdiff) => 1500,
        }
    }

    /// Checks the names and counts; every error names the flag.
    pub fn validate(&self) -> Result<()> {
        ensure!(!self.tasks.is_empty(), "--tasks: no task given");
        ensure!(!self.methods.is_empty(), "--methods: no method given");
        for t in &self.tasks {
            tasks::make(t).map_err(|e| anyhow::anyhow!("--tasks: {e}"))?;
        }
        ensure!(self.demos.iter().all(|&d| d > 0), "--demos: every count must be at least 1");
        ensure!(!self.demos.is_empty(), "--demos: no count given");
        ensure!(self.seeds > 0, "--seeds must be at least 1");
        ensure!(self.rollouts > 0, "--rollouts must be at least 1");
        Ok(())
    }

    /// Every cell of the grid in a fixed order (task, method, demos, seed), each once
    /// however often the command line names it; the expert has one cell per task and
    /// seed (demos 0).
    pub fn cells(&self) -> Vec<CellKey> {
        let mut cells: Vec<CellKey> = Vec::new();
        for task in &self.tasks {
            for &m in &self.methods {
                let demos = if m == GridMethod::Expert { vec![0] } else { self.demos.clone() };
                for d in demos {
                    for seed in 0..self.seeds as u64 {
                        let key = CellKey { task: task.clone(), method: m.as_str().into(), demos: d, seed };
                        if !cells.contains(&key) {
                            cells.push(key);
                        }
                    }
                }
            }
        }
        cells
    }

    /// This shard's cells: the i-th, (i+n)-th, … of `cells()`, so shards are disjoint,
    /// cover the grid, and do not depend on what has already run.
    pub fn shard_cells(&self) -> Vec<CellKey> {
        let Shard { index, count } = self.shard;
        self.cells().into_iter().enumerate().filter(|(i, _)| i % count == index - 1).map(|(_, c)| c).collect()
    }

    /// What a cell's result depends on besides its key; a file with another config is recomputed.
    pub fn cell_config(&self, key: &CellKey) -> serde_json::Value {
        let mut v = json!({"preset": self.preset.as_str(), "rollouts": self.rollouts});
        if let Ok(GridMethod::Trained(m)) = key.method.parse::<GridMethod>() {
            let mut run = RunConfig::preset(m, self.size());
            run.train.steps = self.steps(m);
            v["size"] = self.size().as_str().into();
            v["demo_seed"] = 0.into();
            v["run"] = serde_json::to_value(&run).expect("a run config serialises");
        }
        v
    }
}

/// Where the grid keeps what it builds, and how it runs.
pub struct RunOptions {
    pub out: PathBuf,
    pub data_dir: PathBuf,
    pub device: tch::Device,
    pub workers: usize,
}

/// What became of the shard's cells.
#[derive(Debug, Default)]
pub struct RunSummary {
    pub computed: usize,
    pub skipped: usize,
}

fn grid_method(key: &CellKey) -> GridMethod {
    key.method.parse().expect("the grid names its methods")
}

/// Runs this shard of `grid` into `opts.out`: datasets first (one at a time, so no two
/// workers build the same one), then the cells in parallel, heaviest methods first.
pub fn run(grid: &Grid, opts: &RunOptions) -> Result<RunSummary> {
    grid.validate()?;
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("{}: cannot create the results folder", opts.out.display()))?;
    let cells = grid.shard_cells();
    let mut todo = Vec::new();
    let mut summary = RunSummary::default();
    for key in &cells {
        let path = key.path(&opts.out);
        if !path.exists() {
            todo.push(key.clone());
            continue;
        }
        match CellResult::read(&path, &opts.out) {
            Ok(c) if c.answers(key, &grid.cell_config(key), grid.rollouts) => summary.skipped += 1,
            Ok(_) => {
                eprintln!("{}: from another configuration; recomputing", path.display());
                todo.push(key.clone());
            }
            Err(e) => {
                eprintln!("{e}; recomputing");
                todo.push(key.clone());
            }
        }
    }
    eprintln!(
        "grid {} (shard {}/{}): {} cells, {} already done, {} to run on {} worker(s); results in {}",
        grid.preset.as_str(),
        grid.shard.index,
        grid.shard.count,
        cells.len(),
        summary.skipped,
        todo.len(),
        opts.workers,
        opts.out.display()
    );
    let datasets: BTreeSet<(String, usize)> =
        todo.iter().filter(|k| k.demos > 0).map(|k| (k.task.clone(), k.demos)).collect();
    for (task, count) in datasets {
        let cfg = DemoConfig { task: task.clone(), setting: Setting::T, count, seed: 0 };
        let start = Instant::now();
        let (dir, reused) = dataset::build(&cfg, &opts.data_dir)?;
        if !reused {
            eprintln!("recorded {count} {task} demos in {:.1} s: {}", start.elapsed().as_secs_f64(), dir.display());
        }
    }
    // The longest cells first, so that the last ones to finish are short.
    todo.sort_by_key(|k| (grid_method(k).cost_rank(), k.clone()));
    summary.computed = todo.len();
    let multi = MultiProgress::new();
    let total = multi.add(ProgressBar::new(todo.len() as u64));
    total.set_style(
        ProgressStyle::with_template("grid [{bar:30}] {pos}/{len} cells, elapsed {elapsed}, eta {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let queue = Mutex::new(VecDeque::from(todo));
    let failures = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..opts.workers.max(1) {
            s.spawn(|| {
                let bar = multi.insert_before(&total, ProgressBar::new(0));
                loop {
                    // Taken in its own statement: a `while let` would hold the lock for the whole cell.
                    let next = queue.lock().expect("queue").pop_front();
                    let Some(key) = next else { break };
                    let start = Instant::now();
                    match run_cell(grid, opts, &key, &bar) {
                        Ok(cell) => {
                            let t = |s: &str| cell.setting(s).map_or(f64::NAN, |r| r.success_percent());
                            // A line per cell, for logs where the bars are hidden (CI, a cluster).
                            // Read before `suspend`, which holds the bar's state.
                            let (done, of) = (total.position() + 1, total.length().unwrap_or(0));
                            total.suspend(|| {
                                eprintln!(
                                    "[{done}/{of}] done {key}: T {:.0}%, NP {:.0}% ({:.0} s)",
                                    t("T"),
                                    t("NP"),
                                    start.elapsed().as_secs_f64()
                                )
                            });
                        }
                        Err(e) => {
                            total.suspend(|| eprintln!("failed {key}: {e:#}"));
                            failures.lock().expect("failures").push(format!("{key}: {e:#}"));
                        }
                    }
                    total.inc(1);
                }
                bar.finish_and_clear();
            });
        }
    });
    total.finish_and_clear();
    let failures = failures.into_inner().expect("failures");
    if !failures.is_empty() {
        bail!("{} cell(s) failed (rerun to retry them):\n  {}", failures.len(), failures.join("\n  "));
    }
    Ok(summary)
}

/// Trains (unless it is the expert), evaluates T and NP and writes the cell's file.
fn run_cell(grid: &Grid, opts: &RunOptions, key: &CellKey, bar: &ProgressBar) -> Result<CellResult> {
    let start = Instant::now();
    let mut timings = serde_json::Map::new();
    let stage = |msg: String| {
        bar.set_style(ProgressStyle::with_template("{prefix} {msg} ({elapsed})").expect("valid template"));
        bar.set_prefix(key.to_string());
        bar.set_message(msg);
        bar.reset_elapsed();
    };
    let mut settings = Vec::new();
    match grid_method(key) {
        GridMethod::Expert => {
            for s in Setting::ALL {
                stage(format!("eval {s} ({} rollouts)", grid.rollouts));
                let t = Instant::now();
                let row = eval::evaluate(&key.task, "expert", s, grid.rollouts, key.seed)?;
                settings.push(setting_result(&row, t));
            }
        }
        GridMethod::Trained(method) => {
            let cell = Cell { task: key.task.clone(), method, size: grid.size(), demos: key.demos, seed: key.seed };
            let train_opts = TrainOptions {
                steps: Some(grid.steps(method)),
                device: opts.device,
                dataset: None,
                data_dir: opts.data_dir.clone(),
                demo_seed: 0,
                run_dir: cell.run_dir(&opts.out.join("runs")),
            };
            let t = Instant::now();
            let dir = learned::train(&cell, &train_opts, bar)?;
            timings.insert("train".into(), t.elapsed().as_secs_f64().into());
            let mut policy = learned::load_policy(&cell, &dir, opts.device)?;
            for s in Setting::ALL {
                stage(format!("eval {s} ({} rollouts)", grid.rollouts));
                let t = Instant::now();
                let row = eval::evaluate_policy(&mut policy, &cell, s, grid.rollouts)?;
                settings.push(setting_result(&row, t));
            }
        }
    }
    timings.insert("total".into(), start.elapsed().as_secs_f64().into());
    let result = CellResult {
        format_version: results::cell::FORMAT_VERSION,
        key: key.clone(),
        config: grid.cell_config(key),
        git_revision: env!("EQUIBENCH_GIT_REVISION").into(),
        timings,
        settings,
    };
    result.write(&opts.out)?;
    Ok(result)
}

/// The table cells of every result under `out`; files that fail their checks are
/// named on stderr and left out.
pub fn summary(out: &Path) -> Result<Vec<results::summary::SummaryRow>> {
    let (cells, bad) = results::cell::read_all(out).map_err(|e| anyhow::anyhow!("results folder {e}"))?;
    for e in &bad {
        eprintln!("skipped {e}");
    }
    ensure!(!cells.is_empty(), "{}: no cell results (run `bench run --out {}` first)", out.display(), out.display());
    results::summary::summarise(&cells).map_err(anyhow::Error::msg)
}

/// Writes the success figure into `out` (`success.png`, `success.svg`).
pub fn write_plot(out: &Path, rows: &[results::summary::SummaryRow]) -> Result<Vec<PathBuf>> {
    let files = [("success.png", results::plot::png(rows)), ("success.svg", results::plot::svg(rows).into_bytes())];
    files
        .into_iter()
        .map(|(name, bytes)| {
            let path = out.join(name);
            results::write_atomic(&path, &bytes).with_context(|| path.display().to_string())?;
            Ok(path)
        })
        .collect()
}

/// Writes both tables (`table.md`, `table.csv`, `table.tex`, each with the paper's
/// figures beside ours except the CSV, which is the plain summary) and the figure into `out`.
pub fn write_report(out: &Path, rows: &[results::summary::SummaryRow]) -> Result<Vec<PathBuf>> {
    use results::table::{Format, render};
    let paper = results::paper::PaperTable::load();
    let mut written = Vec::new();
    for (name, text) in [
        ("table.md", render(rows, Format::Markdown, Some(&paper))),
        ("table.csv", render(rows, Format::Csv, None)),
        ("table.tex", render(rows, Format::Tex, Some(&paper))),
    ] {
        let path = out.join(name);
        results::write_atomic(&path, text.as_bytes()).with_context(|| path.display().to_string())?;
        written.push(path);
    }
    written.extend(write_plot(out, rows)?);
    Ok(written)
}

fn setting_result(row: &eval::EvalRow, since: Instant) -> SettingResult {
    SettingResult {
        setting: row.setting.as_str().into(),
        seconds: since.elapsed().as_secs_f64(),
        rollouts: row.records(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_are_disjoint_and_cover_the_grid() {
        let mut g = Grid::preset(Preset::Paper);
        let all = g.cells();
        assert_eq!(all.len(), 6 * (4 * 2 * 5 + 5), "tasks × (methods × demos × seeds + the expert's seeds)");
        let mut seen = Vec::new();
        for i in 1..=7 {
            g.shard = Shard { index: i, count: 7 };
            seen.extend(g.shard_cells());
        }
        seen.sort();
        let mut sorted = all.clone();
        sorted.sort();
        assert_eq!(seen, sorted);
    }

    #[test]
    fn a_cell_named_twice_runs_once() {
        let mut g = Grid::preset(Preset::Ci);
        g.tasks = vec!["open_door".into(), "open_door".into()];
        g.methods = vec![GridMethod::Expert, GridMethod::Trained(Method::Dp3), GridMethod::Expert];
        g.demos = vec![25, 25];
        assert_eq!(g.cells().len(), 2);
    }

    #[test]
    fn shard_arguments_are_checked() {
        assert_eq!("2/4".parse::<Shard>(), Ok(Shard { index: 2, count: 4 }));
        for bad in ["3/2", "0/2", "1/0", "1", "a/b"] {
            let e = bad.parse::<Shard>().unwrap_err();
            assert!(e.contains(bad) && e.contains("1 ≤ i ≤ n"), "{e}");
        }
    }

    #[test]
    fn a_cells_config_holds_its_schedule() {
        let mut g = Grid::preset(Preset::Ci);
        let key = CellKey { task: "open_door".into(), method: "dp3".into(), demos: 25, seed: 0 };
        let a = g.cell_config(&key);
        assert_eq!(a["run"]["train"]["steps"], 2000);
        g.steps = Some(0);
        assert_ne!(g.cell_config(&key), a, "another schedule is another result");
        let expert = CellKey { method: "expert".into(), demos: 0, ..key };
        assert_eq!(g.cell_config(&expert), json!({"preset": "ci", "rollouts": 20}));
    }
}
