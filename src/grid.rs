//! `bench run`: the benchmark grid. A preset names tasks × methods × demo counts ×
//! seeds, the settings, the rollouts per setting and the training schedule; each cell
//! trains (or, for the expert, does not), evaluates its settings and writes one result file. Cells run
//! in parallel workers; a rerun skips the cells whose files answer the same question,
//! so a killed grid resumes; `--shard i/n` takes every n-th cell for a job array.

use crate::cell::{Cell, Driver};
use crate::eval;
use crate::training::{self, TrainOptions};
use anyhow::{Context, Result, bail, ensure};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use policy::config::{Method, Size};
use results::cell::{CellResult, SettingResult};
use results::protocol::Protocol;
use scripted_demos::dataset::{self, DemoConfig};
use serde_json::json;
use std::collections::{BTreeSet, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;
use tasks::{Setting, TaskName};

/// Where a preset's results go unless `--out` says otherwise: `results/out/<preset>`
/// under the preset's own protocol, `results/out/<preset>_<protocol>` under the other
/// (a table must not average the two).
pub fn default_out(preset: Preset, protocol: Protocol) -> PathBuf {
    let name = if protocol == preset.protocol() {
        preset.as_str().to_owned()
    } else {
        format!("{}_{}", preset.as_str(), protocol.as_str())
    };
    Path::new("results").join("out").join(name)
}

/// The grids `bench run` knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Preset {
    /// `open_door` with the expert, `dp3` and `etseed`, short schedules, 100 rollouts per setting: the CI gate.
    Ci,
    /// `open_door` with the four methods and the expert at the full `small` schedule, 25 demos, report seed 100, 50 rollouts per setting: the reference set's cells of that seed, rerun (62 min on a 2-core EPYC; results/REPORT.md, "The main job beside the reference set").
    Default,
    /// Every cell of the committed reference set (results/reference/small), each as its file records it: `default`'s schedule (its files name that preset), 25 demos (and 50 on every task, for the four methods, `dp3_canon` and the door's ablations), report seeds 100 and 101, all three settings; per task its methods, demo counts and rollouts (see `Grid::preset`).
    Reference,
    /// The paper's protocol and network sizes: 25 and 50 demos, 5 seeds, 20 rollouts per setting (for a GPU or a cluster), the official schedules on every task. The CPU budget curves at `small` put the paper's 30% T beyond them, extrapolated, not measured (results/REPORT.md, "Calligraphy and the fling against their budgets"): calligraphy near 300000 steps, the fling near 10⁶; `--steps` trains such a budget.
    Paper,
}

impl Preset {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Ci => "ci",
            Self::Default => "default",
            Self::Reference => "reference",
            Self::Paper => "paper",
        }
    }

    /// The seeds a preset trains unless `--protocol` says otherwise: the CI gate's
    /// baseline is a development figure; what `default` and `paper` print is reported.
    pub fn protocol(self) -> Protocol {
        match self {
            Self::Ci => Protocol::Dev,
            Self::Default | Self::Reference | Self::Paper => Protocol::Report,
        }
    }

    /// The preset whose schedule a cell trains on and whose name its file records: the
    /// reference set's cells are `default`'s (they were computed by it, with other
    /// tasks, methods, seeds and rollouts), so either preset resumes the other's.
    pub fn schedule(self) -> Preset {
        match self {
            Self::Reference => Self::Default,
            p => p,
        }
    }
}

/// The order cells start in: scripted drivers first (they train nothing and take
/// seconds, so a grid stopped early still has them), then the heaviest to train (cost
/// per step on a CPU), so that the last cells to finish are short.
fn start_order(driver: Driver) -> (bool, u8) {
    match driver {
        Driver::Scripted(_) => (false, 0),
        Driver::Trained(m) => (true, m.cost_rank()),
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

/// Tasks × methods × demo counts evaluated with one rollout count: a grid is one part
/// or several.
#[derive(Debug, Clone, PartialEq)]
pub struct Part {
    pub tasks: Vec<TaskName>,
    pub methods: Vec<Driver>,
    /// Demo counts of the trained methods (a scripted driver trains on none: demos 0).
    pub demos: Vec<usize>,
    /// Rollouts per setting and seed.
    pub rollouts: usize,
}

impl Part {
    /// Whether `cell` is one of this part's.
    fn holds(&self, cell: &Cell) -> bool {
        let demos = matches!(cell.driver, Driver::Scripted(_)) || self.demos.contains(&cell.demos);
        demos && self.tasks.contains(&cell.task) && self.methods.contains(&cell.driver)
    }
}

/// A resolved grid: the preset with the command line's overrides applied.
#[derive(Debug, Clone)]
pub struct Grid {
    pub preset: Preset,
    /// The task × method × demos products of the grid (one but for `reference`), each
    /// cell in the first that holds it.
    pub parts: Vec<Part>,
    /// How many training seeds, and from which protocol's range.
    pub seeds: usize,
    pub protocol: Protocol,
    /// The settings every cell evaluates, in table order.
    pub settings: Vec<Setting>,
    /// Training steps of every trained method; `None`: the preset's.
    pub steps: Option<usize>,
    /// The trained methods' networks; `None`: the preset's ([`Grid::size`]).
    pub size: Option<Size>,
    pub shard: Shard,
}

impl Grid {
    pub fn preset(preset: Preset) -> Self {
        let all_tasks = || TaskName::all().collect::<Vec<_>>();
        let trained = |ms: &[Method]| ms.iter().map(|&m| Driver::Trained(m)).collect::<Vec<_>>();
        let with_expert = |mut ms: Vec<Driver>| {
            ms.push(Driver::EXPERT);
            ms
        };
        let task = |name: &str| name.parse::<TaskName>().expect("a task");
        let door = task(tasks::open_door::NAME);
        let part = |tasks: Vec<TaskName>, methods: Vec<Driver>, demos: &[usize], rollouts: usize| Part {
            tasks,
            methods,
            demos: demos.to_vec(),
            rollouts,
        };
        let (parts, seeds) = match preset {
            Preset::Ci => (vec![part(vec![door], with_expert(trained(&[Method::Dp3, Method::Etseed])), &[25], 100)], 1),
            // What two cores can train at the full `small` schedule in the main job's 90
            // minutes: one task, the paper's four methods (`equibot` alone takes most of
            // it; `dp3_canon` would add ~20; see results/REPORT.md, "The main job beside the reference set").
            Preset::Default => (vec![part(vec![door], with_expert(trained(&Method::ALL)), &[25], 50)], 1),
            // The door and the triangle at 100 rollouts with the controls; the door's
            // ablations and the other tasks at 50; ET-SEED reading the cloud alone
            // at 100: the paper's (`etseed_world`) and its cloud-anchored chain
            // (`etseed_cloud`) beside the four methods and `dp3_canon` on the door from
            // the paper's start at the handle, and `etseed_cloud` from the door's own
            // start and on the triangle from its object start; at 50 demos those tasks
            // with the four methods and `dp3_canon`, and the door's ablations (the
            // paper's protocol for them).
            Preset::Reference => {
                let mut main = Method::ALL.to_vec();
                main.push(Method::Dp3Canon);
                let mut controls = main.clone();
                controls.push(Method::EquibotEtseedInputs);
                let ablations = [Method::EtseedNoSe3, Method::EtseedNoSe3World, Method::EtseedNoEqvdiff];
                let rest = ["open_bottle_cap", "calligraphy", "fold_garment", "fling_garment"].map(task).to_vec();
                let mut at_object = main.clone();
                at_object.extend([Method::EtseedCloud, Method::EtseedWorld]);
                let cloud = [Method::EtseedCloud];
                let door_and_triangle = vec![door, task("rotate_triangle")];
                let parts = vec![
                    part(door_and_triangle.clone(), with_expert(trained(&controls)), &[25], 100),
                    part(vec![door], trained(&ablations), &[25, 50], 50),
                    part(rest, with_expert(trained(&main)), &[25, 50], 50),
                    part(vec![task("open_door@object")], with_expert(trained(&at_object)), &[25], 100),
                    part(vec![task("rotate_triangle@object")], with_expert(trained(&cloud)), &[25], 100),
                    part(vec![door], trained(&cloud), &[25], 100),
                    part(door_and_triangle, trained(&main), &[50], 100),
                ];
                (parts, 2)
            }
            Preset::Paper => (vec![part(all_tasks(), with_expert(trained(&Method::ALL)), &[25, 50], 20)], 5),
        };
        let protocol = preset.protocol();
        // The CI gate keeps to T and NP (its time is the limit); the study adds NPO.
        let settings = match preset {
            Preset::Ci => vec![Setting::T, Setting::NP],
            Preset::Default | Preset::Reference | Preset::Paper => Setting::ALL.to_vec(),
        };
        Self { preset, parts, seeds, protocol, settings, steps: None, size: None, shard: Shard::ALL }
    }

    /// `--tasks`: a grid of one part trains these instead of its own; one of several
    /// keeps only its cells of these tasks.
    pub fn set_tasks(&mut self, tasks: &[TaskName]) {
        if let [part] = self.parts.as_mut_slice() {
            part.tasks = tasks.to_vec();
        } else {
            self.parts.iter_mut().for_each(|p| p.tasks.retain(|t| tasks.contains(t)));
        }
    }

    /// `--methods`: as [`Self::set_tasks`], for the methods.
    pub fn set_methods(&mut self, methods: &[Driver]) {
        if let [part] = self.parts.as_mut_slice() {
            part.methods = methods.to_vec();
        } else {
            self.parts.iter_mut().for_each(|p| p.methods.retain(|m| methods.contains(m)));
        }
    }

    /// `--rollouts`: every part's.
    pub fn set_rollouts(&mut self, rollouts: usize) {
        self.parts.iter_mut().for_each(|p| p.rollouts = rollouts);
    }

    /// `--demos`: every part's demo counts.
    pub fn set_demos(&mut self, demos: &[usize]) {
        self.parts.iter_mut().for_each(|p| p.demos = demos.to_vec());
    }

    /// The rollouts per setting of `cell`: its part's (the first that holds it).
    pub fn rollouts(&self, cell: &Cell) -> usize {
        self.parts.iter().find(|p| p.holds(cell)).map_or(0, |p| p.rollouts)
    }

    /// The settings' names, as cell files hold them.
    pub fn setting_names(&self) -> Vec<&'static str> {
        self.settings.iter().map(|s| s.as_str()).collect()
    }

    /// Networks: as overridden, else `small` on the CPU presets and the official sizes for `paper`.
    pub fn size(&self) -> Size {
        self.size.unwrap_or(if self.preset == Preset::Paper { Size::Paper } else { Size::Small })
    }

    /// The training steps of `cell` in this grid: its schedule ([`Cell::run_config`]:
    /// `small`'s 6000 steps on `default`, 12000 on the fold, the official ones on
    /// `paper`), shortened on `ci` so that the gate fits CI's time.
    pub fn steps(&self, cell: &Cell<Method>) -> usize {
        if let Some(s) = self.steps {
            return s;
        }
        let full = cell.run_config().train.steps;
        match (self.preset, cell.driver) {
            (Preset::Paper | Preset::Default | Preset::Reference, _) => full,
            // The gate needs a cell that has learned, so that it can fall: on the door (`dev`
            // seed 0, 100 episodes) ET-SEED scores 0% T after 1500 steps, 11% after 3000 and
            // 32% (28% NP) after 4500.
            (Preset::Ci, Method::Etseed) => 4500,
            (Preset::Ci, Method::Dp3 | Method::Dp3Aug | Method::Dp3Canon) => 2000,
            (
                Preset::Ci,
                Method::Equibot
                | Method::EquibotEtseedInputs
                | Method::EtseedNoSe3
                | Method::EtseedNoSe3World
                | Method::EtseedNoEqvdiff
                | Method::EtseedCloud
                | Method::EtseedWorld,
            ) => 1500,
            #[cfg(feature = "example")]
            (Preset::Ci, Method::ExampleMlp) => 1500,
        }
    }

    /// Checks the lists and counts (names were checked when parsed); every error names the flag.
    pub fn validate(&self) -> Result<()> {
        ensure!(self.parts.iter().any(|p| !p.tasks.is_empty()), "--tasks: no task of the preset given");
        ensure!(self.parts.iter().any(|p| !p.methods.is_empty()), "--methods: no method of the preset given");
        ensure!(self.parts.iter().flat_map(|p| &p.demos).all(|&d| d > 0), "--demos: every count must be at least 1");
        ensure!(self.parts.iter().all(|p| !p.demos.is_empty()), "--demos: no count given");
        ensure!(self.seeds > 0, "--seeds must be at least 1");
        ensure!(
            !self.cells().is_empty(),
            "--tasks, --methods: the preset has no cell of those tasks with those methods"
        );
        ensure!(self.parts.iter().all(|p| p.rollouts > 0), "--rollouts must be at least 1");
        ensure!(!self.settings.is_empty(), "--settings: no setting given");
        Ok(())
    }

    /// Every cell of the grid in a fixed order (part, task, method, demos, seed), each
    /// once however often the command line names it; a scripted driver has one cell per
    /// task and seed (demos 0).
    pub fn cells(&self) -> Vec<Cell> {
        let mut cells: Vec<Cell> = Vec::new();
        for part in &self.parts {
            for (&task, &driver) in part.tasks.iter().flat_map(|t| part.methods.iter().map(move |m| (t, m))) {
                let demos = if matches!(driver, Driver::Scripted(_)) { vec![0] } else { part.demos.clone() };
                for d in demos {
                    for seed in self.protocol.seeds(self.seeds) {
                        let cell = Cell { task, driver, size: self.size(), demos: d, seed };
                        if !cells.contains(&cell) {
                            cells.push(cell);
                        }
                    }
                }
            }
        }
        cells
    }

    /// This shard's cells: the i-th, (i+n)-th, … of `cells()`, so shards are disjoint,
    /// cover the grid, and do not depend on what has already run.
    pub fn shard_cells(&self) -> Vec<Cell> {
        let Shard { index, count } = self.shard;
        self.cells().into_iter().enumerate().filter(|(i, _)| i % count == index - 1).map(|(_, c)| c).collect()
    }

    /// Whether `file` holds `cell` as this grid computes it: its key, configuration,
    /// settings and rollouts ([`CellResult::answers`]); the grid skips such a cell.
    pub fn answered_by(&self, cell: &Cell, file: &CellResult) -> bool {
        file.answers(&cell.key(), &self.cell_config(cell), &self.setting_names(), self.rollouts(cell))
    }

    /// What a cell's result depends on besides its key; a file with another config is
    /// recomputed. The revisions are the deliberate marks of a change in what a task's
    /// episodes do: the physics' (`sim::PHYSICS_REVISION`) and the expert's, which drives
    /// the expert's cells and records the demos every other cell learns from.
    pub fn cell_config(&self, cell: &Cell) -> serde_json::Value {
        let (preset, rollouts) = (self.preset.schedule().as_str(), self.rollouts(cell));
        let mut v = json!({
            "preset": preset,
            "protocol": self.protocol.as_str(),
            "rollouts": rollouts,
            "physics_revision": sim::PHYSICS_REVISION,
            "expert_revision": scripted_demos::experts::revision(cell.task),
        });
        if let Driver::Trained(m) = cell.driver {
            let cell = cell.with_driver(m);
            let mut run = cell.run_config();
            run.train.steps = self.steps(&cell);
            v["size"] = self.size().as_str().into();
            v["demo_seed"] = 0.into();
            v["run"] = serde_json::to_value(&run).expect("a run config serialises");
        }
        v
    }
}

/// The top-level fields of a cell's config in which `file` differs from `wanted`, each
/// with both values (`none` where one lacks it), or, for a nested one, its name.
fn config_differences(file: &serde_json::Value, wanted: &serde_json::Value) -> Vec<String> {
    let (none, empty) = (serde_json::Value::Null, serde_json::Map::new());
    let (a, b) = (file.as_object().unwrap_or(&empty), wanted.as_object().unwrap_or(&empty));
    let names: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
    let shown = |v: &serde_json::Value| if v.is_null() { "none".to_owned() } else { v.to_string() };
    let nested = |v: &serde_json::Value| v.is_object() || v.is_array();
    names
        .into_iter()
        .filter_map(|n| {
            let (x, y) = (a.get(n).unwrap_or(&none), b.get(n).unwrap_or(&none));
            (x != y).then(|| match nested(x) || nested(y) {
                true => format!("{n} differs"),
                false => format!("{n}: {} in the file, {} here", shown(x), shown(y)),
            })
        })
        .collect()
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

/// Runs this shard of `grid` into `opts.out`: datasets first (one at a time, so no two
/// workers build the same one), then the cells in parallel, the scripted ones first,
/// then the heaviest methods.
pub fn run(grid: &Grid, opts: &RunOptions) -> Result<RunSummary> {
    grid.validate()?;
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("{}: cannot create the results folder", opts.out.display()))?;
    let cells = grid.shard_cells();
    // Each cell to run, with the settings it evaluates: the grid's, and those its old
    // file holds under the same configuration (a rerun for a missing setting keeps them).
    let mut todo: Vec<(Cell, Vec<Setting>)> = Vec::new();
    let mut summary = RunSummary::default();
    for cell in &cells {
        let path = cell.key().path(&opts.out);
        if !path.exists() {
            todo.push((cell.clone(), grid.settings.clone()));
            continue;
        }
        let config = grid.cell_config(cell);
        match CellResult::read(&path, &opts.out) {
            Ok(c) if grid.answered_by(cell, &c) => summary.skipped += 1,
            Ok(c) if c.config == config => {
                let held: Vec<Setting> = c.settings.iter().filter_map(|r| r.setting.parse().ok()).collect();
                let settings: Vec<Setting> =
                    Setting::ALL.into_iter().filter(|s| grid.settings.contains(s) || held.contains(s)).collect();
                let names: Vec<&str> = settings.iter().map(|s| s.as_str()).collect();
                eprintln!(
                    "{}: does not hold {} rollouts of each of {}; recomputing it in {}",
                    path.display(),
                    grid.rollouts(cell),
                    grid.setting_names().join(", "),
                    names.join(", ")
                );
                todo.push((cell.clone(), settings));
            }
            Ok(c) => {
                let fields = config_differences(&c.config, &config).join(", ");
                eprintln!("{}: from another configuration ({fields}); recomputing", path.display());
                todo.push((cell.clone(), grid.settings.clone()));
            }
            Err(e) => {
                eprintln!("{e}; recomputing");
                todo.push((cell.clone(), grid.settings.clone()));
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
    let datasets: BTreeSet<(TaskName, usize)> =
        todo.iter().filter(|(c, _)| c.demos > 0).map(|(c, _)| (c.task, c.demos)).collect();
    for (task, count) in datasets {
        let cfg = DemoConfig { task, setting: Setting::T, count, seed: 0 };
        let start = Instant::now();
        let (dir, reused) = dataset::build(&cfg, &opts.data_dir)?;
        if !reused {
            eprintln!("recorded {count} {task} demos in {:.1} s: {}", start.elapsed().as_secs_f64(), dir.display());
        }
    }
    todo.sort_by_key(|(c, _)| (start_order(c.driver), c.key()));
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
                    let Some((cell, settings)) = next else { break };
                    let start = Instant::now();
                    match run_cell(grid, opts, &cell, &settings, &bar) {
                        Ok(result) => {
                            let rates: Vec<String> = result
                                .settings
                                .iter()
                                .map(|r| format!("{} {:.0}%", r.setting, r.success_percent()))
                                .collect();
                            // A line per cell, for logs where the bars are hidden (CI, a cluster).
                            // Read before `suspend`, which holds the bar's state.
                            let (done, of) = (total.position() + 1, total.length().unwrap_or(0));
                            total.suspend(|| {
                                eprintln!(
                                    "[{done}/{of}] done {cell}: {} ({:.0} s)",
                                    rates.join(", "),
                                    start.elapsed().as_secs_f64()
                                )
                            });
                        }
                        Err(e) => {
                            total.suspend(|| eprintln!("failed {cell}: {e:#}"));
                            failures.lock().expect("failures").push(format!("{cell}: {e:#}"));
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

/// Trains (unless it is the expert), evaluates `settings` and writes the cell's file.
fn run_cell(
    grid: &Grid,
    opts: &RunOptions,
    cell: &Cell,
    settings: &[Setting],
    bar: &ProgressBar,
) -> Result<CellResult> {
    let start = Instant::now();
    let rollouts = grid.rollouts(cell);
    let mut timings = serde_json::Map::new();
    let mut trained_by = Vec::new();
    let stage = |msg: String| {
        bar.set_style(ProgressStyle::with_template("{prefix} {msg} ({elapsed})").expect("valid template"));
        bar.set_prefix(cell.to_string());
        bar.set_message(msg);
        bar.reset_elapsed();
    };
    let mut results = Vec::new();
    match cell.driver {
        Driver::Scripted(scripted) => {
            for &s in settings {
                stage(format!("eval {s} ({rollouts} rollouts)"));
                let t = Instant::now();
                let row = eval::evaluate(cell.task, scripted, s, rollouts, cell.seed);
                results.push(setting_result(&row, t));
            }
        }
        Driver::Trained(method) => {
            let cell = cell.with_driver(method);
            let train_opts = TrainOptions {
                steps: Some(grid.steps(&cell)),
                extend: false,
                points: None,
                device: opts.device,
                dataset: None,
                data_dir: opts.data_dir.clone(),
                demo_seed: 0,
                run_dir: cell.run_dir(&opts.out.join("runs")),
            };
            // The run's own training time, whichever processes trained it; untimed
            // where a checkpoint from before that was recorded was resumed.
            let trained = training::train(&cell, &train_opts, bar)?;
            if let Some(seconds) = trained.seconds {
                timings.insert("train".into(), seconds.into());
            }
            trained_by = trained.builds;
            let mut policy = training::load_policy(&cell, &trained.dir, opts.device)?;
            for &s in settings {
                stage(format!("eval {s} ({rollouts} rollouts)"));
                let t = Instant::now();
                let row = eval::evaluate_policy(&mut policy, &cell, s, rollouts);
                results.push(setting_result(&row, t));
            }
        }
    }
    timings.insert("total".into(), start.elapsed().as_secs_f64().into());
    let result = CellResult {
        format_version: results::cell::FORMAT_VERSION,
        key: cell.key(),
        config: grid.cell_config(cell),
        git_revision: env!("EQUIBENCH_GIT_REVISION").into(),
        trained_by,
        timings,
        settings: results,
    };
    result.write(&opts.out)?;
    Ok(result)
}

/// A results folder's table rows, and the protocol its cells were trained under.
pub struct Summary {
    pub rows: Vec<results::summary::SummaryRow>,
    /// e.g. `protocol report (training seeds 100, 101)` ([`Protocol::describe`]).
    pub protocol: String,
}

/// Every readable cell file under `out`; those that fail their checks are named on stderr.
pub fn read_cells(out: &Path) -> Result<Vec<CellResult>> {
    let (cells, bad) = results::cell::read_all(out).map_err(|e| anyhow::anyhow!("results folder {e}"))?;
    for e in &bad {
        eprintln!("skipped {e}");
    }
    Ok(cells)
}

/// The table cells of every result under `out` (files that fail their checks are
/// named on stderr and left out); a folder that mixes the two protocols' seeds is
/// refused, never averaged.
pub fn summary(out: &Path) -> Result<Summary> {
    summary_of(out, &read_cells(out)?)
}

/// The table cells of `cells`, read from `out` (which the errors name).
pub fn summary_of(out: &Path, cells: &[CellResult]) -> Result<Summary> {
    ensure!(!cells.is_empty(), "{}: no cell results (run `bench run --out {}` first)", out.display(), out.display());
    let protocol =
        Protocol::describe(cells.iter().map(|c| c.key.seed)).map_err(|e| anyhow::anyhow!("{}: {e}", out.display()))?;
    Ok(Summary { rows: results::summary::summarise(cells).map_err(anyhow::Error::msg)?, protocol })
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
pub fn write_report(out: &Path, summary: &Summary) -> Result<Vec<PathBuf>> {
    use results::table::{Format, render};
    let (rows, protocol) = (&summary.rows, Some(summary.protocol.as_str()));
    let paper = results::paper::PaperTable::load();
    let mut written = Vec::new();
    for (name, text) in [
        ("table.md", render(rows, Format::Markdown, Some(&paper), protocol)),
        ("table.csv", render(rows, Format::Csv, None, None)),
        ("table.tex", render(rows, Format::Tex, Some(&paper), protocol)),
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
    use policy::config::RunConfig;

    #[test]
    fn scripted_cells_start_first_then_the_heaviest_to_train() {
        let mut drivers = vec![Driver::Trained(Method::Dp3), Driver::EXPERT, Driver::Trained(Method::Equibot)];
        drivers.sort_by_key(|&d| start_order(d));
        assert_eq!(drivers, [Driver::EXPERT, Driver::Trained(Method::Equibot), Driver::Trained(Method::Dp3)]);
    }

    #[test]
    fn shards_are_disjoint_and_cover_the_grid() {
        let mut g = Grid::preset(Preset::Paper);
        let all = g.cells();
        let tasks = TaskName::all().count();
        assert_eq!(all.len(), tasks * (4 * 2 * 5 + 5), "tasks × (methods × demos × seeds + the expert's seeds)");
        let mut seen = Vec::new();
        for i in 1..=7 {
            g.shard = Shard { index: i, count: 7 };
            seen.extend(g.shard_cells());
        }
        seen.sort_by_key(Cell::key);
        let mut sorted = all.clone();
        sorted.sort_by_key(Cell::key);
        assert_eq!(seen, sorted);
    }

    #[test]
    fn a_cell_named_twice_runs_once() {
        let mut g = Grid::preset(Preset::Ci);
        let door: TaskName = "open_door".parse().unwrap();
        g.set_tasks(&[door, door]);
        g.set_methods(&[Driver::EXPERT, Driver::Trained(Method::Dp3), Driver::EXPERT]);
        g.set_demos(&[25, 25]);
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
        let task = "open_door".parse().unwrap();
        let key = Cell { task, driver: Driver::Trained(Method::Dp3), size: Size::Small, demos: 25, seed: 0 };
        let a = g.cell_config(&key);
        assert_eq!(a["run"]["train"]["steps"], 2000);
        let etseed = Cell { driver: Driver::Trained(Method::Etseed), ..key };
        assert_eq!(g.cell_config(&etseed)["run"]["train"]["steps"], 4500);
        g.steps = Some(0);
        assert_ne!(g.cell_config(&key), a, "another schedule is another result");
        let expert = Cell { driver: Driver::EXPERT, demos: 0, ..key };
        assert_eq!(
            g.cell_config(&expert),
            json!({"preset": "ci", "protocol": "dev", "rollouts": 100, "physics_revision": 2, "expert_revision": 1})
        );
        let callig = Cell { task: "calligraphy".parse().unwrap(), ..expert };
        assert_eq!(g.cell_config(&callig)["expert_revision"], 3, "its demos trace the whole character");
    }

    #[test]
    fn a_config_difference_names_its_fields() {
        let file = json!({"preset": "default", "expert_revision": 2, "run": {"a": 1}});
        let wanted = json!({"preset": "default", "expert_revision": 3, "run": {"a": 2}, "physics_revision": 2});
        assert_eq!(
            config_differences(&file, &wanted),
            ["expert_revision: 2 in the file, 3 here", "physics_revision: none in the file, 2 here", "run differs"]
        );
        assert!(config_differences(&wanted, &wanted).is_empty());
    }

    #[test]
    fn the_fold_and_calligraphy_train_longer_at_small_and_medium_and_paper_keeps_the_official_one() {
        let g = Grid::preset(Preset::Default);
        let cell = |task: &str, m| Cell {
            task: task.parse().unwrap(),
            driver: Driver::Trained(m),
            size: Size::Small,
            demos: 25,
            seed: 100,
        };
        for m in Method::ALL {
            let small = RunConfig::preset(m, Size::Small).train.steps;
            assert_eq!(g.cell_config(&cell("open_door", m))["run"]["train"]["steps"], small);
            assert_eq!(g.cell_config(&cell("calligraphy", m))["run"]["train"]["steps"], 4 * small, "{m}");
            assert_eq!(g.cell_config(&cell("fold_garment", m))["run"]["train"]["steps"], 2 * small, "{m}");
            for task in ["fold_garment", "calligraphy"] {
                let longer = cell(task, m).with_driver(m);
                assert_eq!(Cell { size: Size::Paper, ..longer }.run_config(), RunConfig::preset(m, Size::Paper));
            }
        }
        let mut medium = Grid::preset(Preset::Default);
        medium.size = Some(Size::Medium);
        let cells = medium.cells();
        assert!(cells.iter().all(|c| c.size == Size::Medium) && !cells.is_empty(), "--size sets every cell's");
        let fold = medium.cell_config(&Cell { size: Size::Medium, ..cell("fold_garment", Method::Dp3) });
        assert_eq!(fold["size"], "medium");
        assert_eq!(fold["run"]["train"]["steps"], 2 * RunConfig::preset(Method::Dp3, Size::Small).train.steps);
        assert_eq!(fold["run"]["size"], "medium");
        let mut fixed = Grid::preset(Preset::Default);
        fixed.steps = Some(6000);
        assert_eq!(
            fixed.cell_config(&cell("fold_garment", Method::Dp3))["run"]["train"]["steps"],
            6000,
            "--steps sets every task's"
        );
    }

    #[test]
    fn the_default_preset_reruns_the_reference_cells_of_its_seed() {
        let g = Grid::preset(Preset::Default);
        let [part] = g.parts.as_slice() else { panic!("one part") };
        assert_eq!(part.tasks, ["open_door".parse::<TaskName>().unwrap()]);
        let methods: Vec<&str> = part.methods.iter().map(|m| m.as_str()).collect();
        assert_eq!(methods, ["dp3", "dp3_aug", "equibot", "etseed", "expert"]);
        assert_eq!((part.rollouts, g.settings.len()), (50, 3));
        let reference = Path::new("results/reference/small");
        let mut matched = Vec::new();
        for cell in g.cells() {
            assert_eq!(cell.seed, 100);
            let key = cell.key();
            if !key.path(reference).exists() {
                continue;
            }
            let committed = results::cell::CellResult::read(&key.path(reference), reference).unwrap();
            let mut ours = committed.clone();
            ours.config = g.cell_config(&cell);
            assert_eq!(
                results::reference::training(&ours),
                results::reference::training(&committed),
                "{key}: the preset trains it otherwise than the reference cell"
            );
            matched.push(key.method);
        }
        for &m in &methods {
            assert!(matched.iter().any(|x| x == m), "no committed reference cell of {m}: {matched:?}");
        }
    }

    #[test]
    fn the_reference_preset_is_the_committed_reference_set() {
        let g = Grid::preset(Preset::Reference);
        let reference = Path::new("results/reference/small");
        let (committed, bad) = results::cell::read_all(reference).unwrap();
        assert!(bad.is_empty(), "unreadable reference cells: {bad:?}");
        let cells = g.cells();
        let keys: BTreeSet<String> = cells.iter().map(|c| c.key().to_string()).collect();
        let on_file: BTreeSet<String> = committed.iter().map(|c| c.key.to_string()).collect();
        assert_eq!(keys, on_file, "the preset's cells and the committed ones");
        for cell in &cells {
            let key = cell.key();
            let file = CellResult::read(&key.path(reference), reference).unwrap();
            assert_eq!(file.config, g.cell_config(cell), "{key}: the preset computes it otherwise");
            assert!(g.answered_by(cell, &file), "{key}: a run of the preset into the reference set would recompute it");
        }
        // Filters keep the reference's own counts.
        let mut door = Grid::preset(Preset::Reference);
        door.set_tasks(&["open_door".parse().unwrap()]);
        door.set_methods(&[Driver::Trained(Method::EtseedNoSe3), Driver::EXPERT]);
        let kept: Vec<(String, usize)> = door.cells().iter().map(|c| (c.key().to_string(), door.rollouts(c))).collect();
        assert_eq!(kept.len(), 6, "{kept:?}"); // 25 and 50 demos, two seeds, and the expert's two
        assert!(kept.iter().all(|(k, r)| if k.contains("expert") { *r == 100 } else { *r == 50 }), "{kept:?}");
    }

    #[test]
    fn the_protocol_picks_the_seeds_and_the_folder() {
        let mut g = Grid::preset(Preset::Default);
        assert_eq!(g.protocol, Protocol::Report);
        g.seeds = 2;
        let seeds: BTreeSet<u64> = g.cells().iter().map(|c| c.seed).collect();
        assert_eq!(seeds, BTreeSet::from([100, 101]));
        g.protocol = Protocol::Dev;
        assert!(g.cells().iter().all(|c| c.seed < 2));
        assert_eq!(default_out(Preset::Default, Protocol::Report), Path::new("results/out/default"));
        assert_eq!(default_out(Preset::Default, Protocol::Dev), Path::new("results/out/default_dev"));
        assert_eq!(default_out(Preset::Ci, Protocol::Dev), Path::new("results/out/ci"));
    }
}
