//! `bench`: the one binary of equibench. Each subcommand is a thin layer over the
//! library crates; errors surface here, once, through `anyhow`.

use anyhow::{Result, bail};
use clap::{Parser, Subcommand};
use equibench::grid::{self, Grid, GridMethod, Preset, RunOptions, Shard};
use equibench::learned::{Cell, DEFAULT_RUNS_DIR, TrainOptions};
use equibench::{eval, learned, perf};
use policy::config::{Method, Size};
use policy::device::{self, DeviceChoice};
use results::table::Format;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;
use tasks::Setting;

const VERSION: &str = concat!(env!("CARGO_PKG_VERSION"), " (git ", env!("EQUIBENCH_GIT_REVISION"), ")");

#[derive(Parser)]
#[command(name = "bench", version = VERSION, about = "equibench: the ET-SEED simulation study in Rust")]
struct Cli {
    /// libtorch intra-op threads (1 is steady on small CPUs; see ARCHITECTURE.md).
    #[arg(long, global = true, default_value_t = 1)]
    threads: usize,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Report the build, the linked libtorch and the devices, and run a check on the chosen device.
    Env {
        /// Where to run the check: cpu, or cuda (needs `scripts/setup --cuda` and a GPU).
        #[arg(long, default_value = "cpu")]
        device: DeviceChoice,
    },
    /// Record expert demonstrations into a zarr dataset (DP3 layout) and print its path.
    Demos {
        /// Task name.
        #[arg(long)]
        task: String,
        /// T or NP.
        #[arg(long)]
        setting: Setting,
        /// Number of demonstrations.
        #[arg(long)]
        count: usize,
        /// Base seed of the demo episodes.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Folder that holds the datasets.
        #[arg(long, default_value = scripted_demos::dataset::DEFAULT_DATA_DIR)]
        out: std::path::PathBuf,
        /// Also record the demonstrations into this rerun file (.rrd).
        #[arg(long)]
        viz: Option<PathBuf>,
    },
    /// Train one cell's policy (task, method, size, demos, seed) on its T demos; resumes from its last checkpoint.
    Train {
        /// Task name.
        #[arg(long)]
        task: String,
        /// dp3, dp3_aug, equibot, etseed, or an ablation: etseed_no_se3, etseed_no_eqvdiff.
        #[arg(long)]
        method: Method,
        #[command(flatten)]
        cell: CellArgs,
        /// Optimisation steps (default: the size preset's).
        #[arg(long)]
        steps: Option<usize>,
        /// Train on this dataset instead of the cell's (it must hold the cell's task and demo count).
        #[arg(long)]
        dataset: Option<PathBuf>,
        /// Folder that holds the datasets (built there when missing).
        #[arg(long, default_value = scripted_demos::dataset::DEFAULT_DATA_DIR)]
        data: PathBuf,
        /// Base seed of the demo episodes.
        #[arg(long, default_value_t = 0)]
        demo_seed: u64,
        /// cpu, or cuda.
        #[arg(long, default_value = "cpu")]
        device: DeviceChoice,
    },
    /// Roll out a controller (expert, still) or a trained policy (dp3, dp3_aug, equibot, etseed, etseed_no_se3, etseed_no_eqvdiff) and print success, progress and geodesic distance per setting.
    Eval {
        /// Task names, comma-separated (rotate_triangle, open_bottle_cap, open_door, calligraphy, fold_garment, fling_garment).
        #[arg(long, value_delimiter = ',', required = true)]
        task: Vec<String>,
        /// expert (the scripted upper bound), still (holds its pose), or a trained method: dp3, dp3_aug, equibot, etseed, etseed_no_se3, etseed_no_eqvdiff.
        #[arg(long)]
        method: String,
        /// T, NP or both.
        #[arg(long, default_value = "both")]
        setting: SettingChoice,
        /// Episodes per setting.
        #[arg(long, default_value_t = 100)]
        episodes: usize,
        /// One JSON object per line per (task, method, setting).
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        cell: CellArgs,
        /// cpu, or cuda (trained methods).
        #[arg(long, default_value = "cpu")]
        device: DeviceChoice,
    },
    /// Record rollouts (scene, cloud, end effectors, executed and expert paths, predicted chunks, ET-SEED's denoising poses, progress) for the rerun viewer.
    #[command(group(clap::ArgGroup::new("target").required(true).args(["out", "spawn"])))]
    Viz {
        /// Task name.
        #[arg(long)]
        task: String,
        /// expert, still, or a trained method: dp3, dp3_aug, equibot, etseed, etseed_no_se3, etseed_no_eqvdiff.
        #[arg(long)]
        method: String,
        /// T or NP.
        #[arg(long)]
        setting: Setting,
        /// The trained method's run folder (or its checkpoint folder) instead of the cell's.
        #[arg(long)]
        checkpoint: Option<PathBuf>,
        /// Episodes to record (those of `bench eval` with the same --seed, in order).
        #[arg(long, default_value_t = 1)]
        episodes: usize,
        /// Write the recording to this .rrd file.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Stream the recording to a rerun viewer started for it.
        #[arg(long)]
        spawn: bool,
        #[command(flatten)]
        cell: CellArgs,
        /// cpu, or cuda (trained methods).
        #[arg(long, default_value = "cpu")]
        device: DeviceChoice,
    },
    /// Run a preset's grid (cells in parallel, resumable, shardable), write each cell's result and print both tables.
    Run(RunArgs),
    /// Print Table 1 (success) and Table 2 (geodesic distance) from saved results.
    Table {
        #[command(flatten)]
        results: ResultsArgs,
        /// md, csv or tex.
        #[arg(long, default_value = "md")]
        format: Format,
        /// Put the paper's figures beside ours.
        #[arg(long)]
        paper: bool,
        /// Also write the success figure as <out>/success.png and <out>/success.svg.
        #[arg(long)]
        plot: bool,
    },
    /// Exit non-zero, naming the cells, when saved success rates fall below a baseline CSV by more than a binomial tolerance.
    Check {
        #[command(flatten)]
        results: ResultsArgs,
        /// A summary CSV (`bench table --format csv`), e.g. results/baselines/ci.csv.
        #[arg(long)]
        baseline: PathBuf,
        /// Width of the tolerance in standard deviations of the Wilson interval (1.96: 95%).
        #[arg(long, default_value_t = results::check::DEFAULT_Z)]
        z: f64,
    },
    /// The paper's appendix experiment: P1Net, P2Net and P3Net trained on the same clouds, and the Inv.+Eqv. and Pure Eqv. processes; loss curves as CSV and figures.
    Appendix {
        /// Training epochs of every net.
        #[arg(long, default_value_t = 20)]
        epochs: usize,
        /// Training clouds (random rotations of one shape).
        #[arg(long, default_value_t = 64)]
        samples: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Where the CSV files and figures go.
        #[arg(long, default_value = "results/out/appendix")]
        out: PathBuf,
    },
    /// Throughput of the simulator: per task, and for a fixed reference scene.
    Perf {
        /// Tasks to time (all by default).
        #[arg(long, value_delimiter = ',')]
        task: Vec<String>,
        /// Expert episodes timed per task.
        #[arg(long, default_value_t = 5)]
        episodes: usize,
        /// One JSON object per line.
        #[arg(long)]
        json: bool,
        /// What to time: sim (tasks, cloth, reference scene), policy (training and planning of each method at both sizes), or all.
        #[arg(long, default_value = "all")]
        only: PerfPart,
        /// Time only these methods' networks (all by default).
        #[arg(long, value_delimiter = ',')]
        method: Vec<Method>,
        /// Time only these sizes, small or paper (both by default; ET-SEED's paper network takes over 20 min on a 2-core CPU).
        #[arg(long, value_delimiter = ',')]
        size: Vec<Size>,
        /// Where the policy runs: cpu, or cuda.
        #[arg(long, default_value = "cpu")]
        device: DeviceChoice,
    },
}

/// `bench perf --only`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum PerfPart {
    Sim,
    Policy,
    All,
}

/// The arguments that name a cell besides its task and method; `bench train`
/// and `bench eval` given the same ones meet in the same run folder.
#[derive(clap::Args, Debug, Clone)]
struct CellArgs {
    /// Network and schedule preset: small (minutes on a CPU) or paper.
    #[arg(long, default_value = "small")]
    size: Size,
    /// Number of T demonstrations trained on.
    #[arg(long, default_value_t = 25)]
    demos: usize,
    /// Seed of the cell: training, and the evaluation episodes (which are disjoint from every demo seed).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Folder of the run folders.
    #[arg(long, default_value = DEFAULT_RUNS_DIR)]
    runs: PathBuf,
    /// This run folder instead of the cell's under --runs.
    #[arg(long)]
    run: Option<PathBuf>,
}

impl CellArgs {
    fn cell(&self, task: &str, method: Method) -> Cell {
        Cell { task: task.to_owned(), method, size: self.size, demos: self.demos, seed: self.seed }
    }

    fn run_dir(&self, cell: &Cell) -> PathBuf {
        self.run.clone().unwrap_or_else(|| cell.run_dir(&self.runs))
    }
}

/// Which results folder `table` and `check` read: `--out`, else the preset's default.
#[derive(clap::Args, Debug, Clone)]
struct ResultsArgs {
    /// The preset whose default folder (results/out/<preset>) is read when --out is not given.
    #[arg(long, default_value = "default")]
    preset: Preset,
    /// The results folder (default: results/out/<preset>).
    #[arg(long)]
    out: Option<PathBuf>,
}

impl ResultsArgs {
    fn dir(&self) -> PathBuf {
        self.out.clone().unwrap_or_else(|| grid::default_out(self.preset))
    }
}

/// `bench run`: a preset and what overrides it.
#[derive(clap::Args, Debug, Clone)]
struct RunArgs {
    /// ci (minutes, the CI gate), default (all tasks and methods on a CPU) or paper (the paper's protocol and sizes).
    #[arg(long, default_value = "default")]
    preset: Preset,
    /// The results folder: cell files, training runs, tables, figure (default: results/out/<preset>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Tasks, comma-separated (default: the preset's).
    #[arg(long, value_delimiter = ',')]
    tasks: Vec<String>,
    /// Methods, comma-separated: dp3, dp3_aug, equibot, etseed, the ablations etseed_no_se3 and etseed_no_eqvdiff, expert (default: the preset's).
    #[arg(long, value_delimiter = ',')]
    methods: Vec<GridMethod>,
    /// Demo counts, comma-separated (default: the preset's).
    #[arg(long, value_delimiter = ',')]
    demos: Vec<usize>,
    /// Number of seeds: 0..N (default: the preset's).
    #[arg(long)]
    seeds: Option<usize>,
    /// Rollouts per setting and seed (default: the preset's).
    #[arg(long)]
    rollouts: Option<usize>,
    /// Training steps of every trained method (default: the preset's schedule).
    #[arg(long)]
    steps: Option<usize>,
    /// Run only every n-th cell from the i-th: i/n, 1 ≤ i ≤ n (a job array's task i of n).
    #[arg(long, default_value = "1/1")]
    shard: Shard,
    /// Cells at once (default: cores / --threads); workers × threads may not exceed the cores.
    #[arg(long)]
    workers: Option<usize>,
    /// cpu, or cuda.
    #[arg(long, default_value = "cpu")]
    device: DeviceChoice,
    /// Folder that holds the datasets (built there when missing).
    #[arg(long, default_value = scripted_demos::dataset::DEFAULT_DATA_DIR)]
    data: PathBuf,
}

impl RunArgs {
    fn grid(&self) -> Grid {
        let mut g = Grid::preset(self.preset);
        if !self.tasks.is_empty() {
            g.tasks = self.tasks.clone();
        }
        if !self.methods.is_empty() {
            g.methods = self.methods.clone();
        }
        if !self.demos.is_empty() {
            g.demos = self.demos.clone();
        }
        g.seeds = self.seeds.unwrap_or(g.seeds);
        g.rollouts = self.rollouts.unwrap_or(g.rollouts);
        g.steps = self.steps.or(g.steps);
        g.shard = self.shard;
        g
    }

    fn out(&self) -> PathBuf {
        self.out.clone().unwrap_or_else(|| grid::default_out(self.preset))
    }
}

/// `--setting`: one setting or both.
#[derive(Debug, Clone, Copy)]
enum SettingChoice {
    One(Setting),
    Both,
}

impl std::str::FromStr for SettingChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "both" { Ok(Self::Both) } else { s.parse().map(Self::One).map_err(|e: String| format!("{e}, or both")) }
    }
}

impl SettingChoice {
    fn settings(self) -> Vec<Setting> {
        match self {
            Self::One(s) => vec![s],
            Self::Both => Setting::ALL.to_vec(),
        }
    }
}

/// Keeps freed memory in the process: glibc hands every allocation above its mmap
/// threshold (at most 32 MiB) a fresh mapping and unmaps it on free, so each
/// training step of a large network paid page faults for its activations again
/// (a third of the time in `sys`). With mmap off and trimming off, the heap keeps
/// and reuses what it has; peak memory is unchanged.
fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator parameters; called before any thread starts.
    unsafe {
        libc::mallopt(libc::M_MMAP_MAX, 0);
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
    }
}

fn main() -> ExitCode {
    keep_freed_memory();
    let cli = Cli::parse();
    device::set_threads(cli.threads);
    let Some(command) = cli.command else {
        return report(run_command(&default_run(), cli.threads));
    };
    let result = match command {
        Command::Run(args) => run_command(&args, cli.threads),
        Command::Table { results, format, paper, plot } => table_command(&results.dir(), format, paper, plot),
        Command::Check { results, baseline, z } => check_command(&results.dir(), &baseline, z),
        Command::Appendix { epochs, samples, seed, out } => appendix_command(epochs, samples, seed, &out),
        Command::Env { device } => env(device, cli.threads),
        Command::Perf { task, episodes, json, only, method, size, device } => {
            perf_command(task, episodes, json, only, &method, &size, device)
        }
        Command::Demos { task, setting, count, seed, out, viz } => {
            demos_command(task, setting, count, seed, &out, viz.as_deref())
        }
        #[cfg(feature = "viz")]
        Command::Viz { task, method, setting, checkpoint, episodes, out, spawn: _, cell, device } => {
            viz_command(&task, &method, setting, checkpoint, episodes, out, &cell, device)
        }
        #[cfg(not(feature = "viz"))]
        Command::Viz { .. } => Err(anyhow::anyhow!(NO_VIZ)),
        Command::Train { task, method, cell, steps, dataset, data, demo_seed, device } => {
            train_command(&task, method, &cell, steps, dataset, data, demo_seed, device)
        }
        Command::Eval { task, method, setting, episodes, json, cell, device } => {
            if eval::METHODS.contains(&method.as_str()) {
                eval_command(&task, &method, setting, episodes, cell.seed, json)
            } else {
                method
                    .parse::<Method>()
                    .map_err(|e| anyhow::anyhow!("--method: {e}, or one of {}", eval::METHODS.join(", ")))
                    .and_then(|m| eval_trained(&task, m, &cell, setting, episodes, json, device))
            }
        }
    };
    report(result)
}

fn report(result: Result<()>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Prints what was built and linked, then multiplies two matrices on `choice`
/// and checks the product against the CPU's, so a device that is listed but
/// unusable fails here.
fn env(choice: DeviceChoice, threads: usize) -> Result<()> {
    println!("bench {VERSION}");
    println!("{}", device::libtorch_summary());
    println!("threads: {threads}");
    let dev = choice.resolve()?;
    let a = tch::Tensor::randn([256, 256], (tch::Kind::Float, tch::Device::Cpu));
    let start = Instant::now();
    let on_device = a.to_device(dev).matmul(&a.to_device(dev)).to_device(tch::Device::Cpu);
    let elapsed = start.elapsed();
    let err = (on_device - a.matmul(&a)).abs().max().double_value(&[]);
    anyhow::ensure!(err < 1e-2, "device {choice}: a 256×256 matmul differs from the CPU's by {err}");
    println!(
        "device {choice}: ok (256×256 matmul {:.2} ms, max deviation from the CPU {err:.1e})",
        elapsed.as_secs_f64() * 1e3
    );
    Ok(())
}

/// What `bench` runs with no arguments: the default preset, as `bench run` would.
fn default_run() -> RunArgs {
    match Cli::parse_from(["bench", "run"]).command {
        Some(Command::Run(args)) => args,
        _ => unreachable!("`bench run` parses as the run command"),
    }
}

/// `bench run`: the grid, then the tables (printed) and the tables and figure (written into the results folder).
fn run_command(args: &RunArgs, threads: usize) -> Result<()> {
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let workers = args.workers.unwrap_or((cores / threads.max(1)).max(1));
    if workers == 0 || workers * threads > cores {
        bail!("--workers {workers} × --threads {threads} exceeds the {cores} cores of this machine");
    }
    let grid = args.grid();
    let out = args.out();
    let opts = RunOptions { out: out.clone(), data_dir: args.data.clone(), device: args.device.resolve()?, workers };
    let start = Instant::now();
    let done = grid::run(&grid, &opts)?;
    eprintln!(
        "grid done in {:.1} min: {} cells run, {} already done",
        start.elapsed().as_secs_f64() / 60.0,
        done.computed,
        done.skipped
    );
    let rows = grid::summary(&out)?;
    let written = grid::write_report(&out, &rows)?;
    println!("{}", results::table::render(&rows, Format::Markdown, None));
    eprintln!("wrote {}", written.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "));
    Ok(())
}

fn table_command(out: &std::path::Path, format: Format, paper: bool, plot: bool) -> Result<()> {
    let rows = grid::summary(out)?;
    let paper_table = paper.then(results::paper::PaperTable::load);
    print!("{}", results::table::render(&rows, format, paper_table.as_ref()));
    if plot {
        let written = grid::write_plot(out, &rows)?;
        eprintln!("wrote {}", written.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "));
    }
    Ok(())
}

fn check_command(out: &std::path::Path, baseline: &std::path::Path, z: f64) -> Result<()> {
    if !(z.is_finite() && z > 0.0) {
        bail!("--z must be a positive number, not {z}");
    }
    let base = results::summary::read_csv(baseline).map_err(anyhow::Error::msg)?;
    let rows = grid::summary(out)?;
    let report = results::check::check(&base, &rows, z);
    for r in &report.regressions {
        println!(
            "REGRESSION {}: {:.1}% < {:.1}% (baseline {:.1}%, tolerance at {} rollouts, z = {z})",
            r.label, r.measured, r.floor, r.baseline, r.rollouts
        );
    }
    for m in &report.missing {
        println!("MISSING {m}: in {} but not in {}", baseline.display(), out.display());
    }
    if !report.ok() {
        bail!(
            "{} of {} baseline cells regressed or are missing",
            report.regressions.len() + report.missing.len(),
            base.len()
        );
    }
    println!("ok: {} cells within tolerance of {}", report.passed, baseline.display());
    Ok(())
}

fn eval_command(
    tasks: &[String],
    method: &str,
    setting: SettingChoice,
    episodes: usize,
    seed: u64,
    json: bool,
) -> Result<()> {
    if episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    for task in tasks {
        tasks::make(task)?;
        eval::controller(method, task)?;
    }
    print_header(json);
    for task in tasks {
        for s in setting.settings() {
            print_row(&eval::evaluate(task, method, s, episodes, seed)?, json);
        }
    }
    Ok(())
}

fn print_header(json: bool) {
    if !json {
        println!(
            "{:<18} {:<8} {:<3} {:>8} {:>8} {:>9} {:>9} {:>8} {:>6}",
            "task", "method", "set", "episodes", "success", "progress", "geodesic", "simfail", "slips"
        );
    }
}

fn print_row(row: &eval::EvalRow, json: bool) {
    if json {
        println!("{}", row.to_json());
        return;
    }
    println!(
        "{:<18} {:<8} {:<3} {:>8} {:>7.1}% {:>9.3} {:>9.4} {:>8} {:>6}",
        row.task,
        row.method,
        row.setting,
        row.rollouts.len(),
        100.0 * row.success_rate(),
        row.progress_mean(),
        row.geodesic_mean(),
        row.sim_failures().len(),
        row.slips().iter().map(|(_, n)| n).sum::<usize>()
    );
    for (i, e) in row.sim_failures() {
        eprintln!("  simulator failure in episode {i}: {e}");
    }
}

#[allow(clippy::too_many_arguments)]
fn train_command(
    task: &str,
    method: Method,
    args: &CellArgs,
    steps: Option<usize>,
    dataset: Option<PathBuf>,
    data_dir: PathBuf,
    demo_seed: u64,
    device: DeviceChoice,
) -> Result<()> {
    tasks::make(task)?;
    if args.demos == 0 {
        bail!("--demos must be at least 1");
    }
    let cell = args.cell(task, method);
    let opts =
        TrainOptions { steps, device: device.resolve()?, dataset, data_dir, demo_seed, run_dir: args.run_dir(&cell) };
    let bar = indicatif::ProgressBar::new(0);
    let dir = learned::train(&cell, &opts, &bar)?;
    bar.finish_and_clear();
    println!("{}", dir.display());
    Ok(())
}

/// `bench eval` of a trained method: rows per setting, and the cell's result
/// file `<run>/eval.json` (written whole, then renamed into place).
fn eval_trained(
    tasks: &[String],
    method: Method,
    args: &CellArgs,
    setting: SettingChoice,
    episodes: usize,
    json: bool,
    device: DeviceChoice,
) -> Result<()> {
    if episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let device = device.resolve()?;
    let mut loaded = Vec::new();
    for task in tasks {
        tasks::make(task)?;
        let cell = args.cell(task, method);
        let dir = args.run_dir(&cell);
        let policy = learned::load_policy(&cell, &dir, device)?;
        loaded.push((cell, dir, policy));
    }
    print_header(json);
    for (cell, dir, mut policy) in loaded {
        let mut rows = Vec::new();
        for s in setting.settings() {
            let start = Instant::now();
            let row = eval::evaluate_policy(&mut policy, &cell, s, episodes)?;
            print_row(&row, json);
            rows.push((row, start.elapsed().as_secs_f64()));
        }
        let result = serde_json::json!({
            "cell": {"task": cell.task, "method": cell.method.as_str(), "size": cell.size.as_str(), "demos": cell.demos, "seed": cell.seed},
            "git_revision": env!("EQUIBENCH_GIT_REVISION"),
            "checkpoint_step": policy.meta.step,
            "run": policy.meta.run,
            "settings": rows.iter().map(|(r, secs)| {
                let mut v = r.to_json();
                v["seconds"] = (*secs).into();
                v["rollouts"] = serde_json::to_value(r.records()).expect("records serialise");
                v
            }).collect::<Vec<_>>(),
        });
        let path = dir.join("eval.json");
        results::write_atomic(&path, serde_json::to_string_pretty(&result)?.as_bytes())
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}

/// `bench appendix`: both experiments, their CSV files and figures, and the last epoch's losses.
fn appendix_command(epochs: usize, samples: usize, seed: u64, out: &std::path::Path) -> Result<()> {
    use policy::appendix::{AppendixConfig, multi_step, single_step};
    if epochs == 0 || samples == 0 {
        bail!("--epochs and --samples must be at least 1");
    }
    let cfg = AppendixConfig { epochs, samples, seed, ..Default::default() };
    std::fs::create_dir_all(out).map_err(|e| anyhow::anyhow!("{}: {e}", out.display()))?;
    let start = Instant::now();
    let experiments = [
        ("single_step", "Single step: training loss", single_step(&cfg)),
        ("multi_step", "Multi step: final loss", multi_step(&cfg)),
    ];
    for (name, title, curves) in &experiments {
        let figure = results::plot::Curves { title, names: &curves.names, values: &curves.values };
        for (file, bytes) in [
            (format!("{name}.csv"), curves.to_csv().into_bytes()),
            (format!("{name}.svg"), figure.svg().into_bytes()),
            (format!("{name}.png"), figure.png()),
        ] {
            let path = out.join(file);
            results::write_atomic(&path, &bytes).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        }
        let last = curves.values.last().expect("at least one epoch");
        let first = &curves.values[0];
        let cells: Vec<String> =
            curves.names.iter().zip(first.iter().zip(last)).map(|(n, (a, b))| format!("{n} {a:.4} → {b:.4}")).collect();
        println!("{name} (epoch 1 → {epochs}): {}", cells.join(", "));
    }
    eprintln!(
        "wrote {}/{{single_step,multi_step}}.{{csv,svg,png}} in {:.1} s",
        out.display(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}

fn demos_command(
    task: String,
    setting: Setting,
    count: usize,
    seed: u64,
    out: &std::path::Path,
    viz: Option<&std::path::Path>,
) -> Result<()> {
    use scripted_demos::dataset::{DemoConfig, build};
    let cfg = DemoConfig { task, setting, count, seed };
    let start = Instant::now();
    let (path, reused) = build(&cfg, out)?;
    if reused {
        eprintln!("up to date (same key): {}", path.display());
    } else {
        eprintln!("recorded {count} {} demos ({setting}) in {:.1} s", cfg.task, start.elapsed().as_secs_f64());
    }
    println!("{}", path.display());
    if let Some(file) = viz {
        record_demos(&cfg.task, setting, &path, file)?;
    }
    Ok(())
}

/// `bench demos --viz`: the dataset's episodes, by their recorded seeds.
#[cfg(feature = "viz")]
fn record_demos(task: &str, setting: Setting, dataset: &std::path::Path, file: &std::path::Path) -> Result<()> {
    use anyhow::Context;
    let attrs = scripted_demos::zarr::read_attrs(dataset)?;
    let seeds: Vec<u64> = serde_json::from_value(attrs["episode_seeds"].clone())
        .with_context(|| format!("{}: .zattrs field episode_seeds", dataset.display()))?;
    let start = Instant::now();
    equibench::viz::record_demos(task, setting, &seeds, &equibench::viz::Target::File(file.to_owned()))?;
    eprintln!("recorded {} demos into {} in {:.1} s", seeds.len(), file.display(), start.elapsed().as_secs_f64());
    Ok(())
}

#[cfg(not(feature = "viz"))]
fn record_demos(_: &str, _: Setting, _: &std::path::Path, _: &std::path::Path) -> Result<()> {
    bail!(NO_VIZ)
}

#[cfg(not(feature = "viz"))]
const NO_VIZ: &str = "this bench was built without the `viz` feature (rerun); rebuild with default features";

/// `bench viz`: rollouts of a controller or a trained cell into a recording.
#[allow(clippy::too_many_arguments)]
#[cfg(feature = "viz")]
fn viz_command(
    task: &str,
    method: &str,
    setting: Setting,
    checkpoint: Option<PathBuf>,
    episodes: usize,
    out: Option<PathBuf>,
    cell_args: &CellArgs,
    device: DeviceChoice,
) -> Result<()> {
    use equibench::viz::{self, Driver, Target};
    tasks::make(task)?;
    if episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let target = out.map_or(Target::Spawn, Target::File);
    let seeds = eval::episode_seeds(cell_args.seed, episodes);
    let start = Instant::now();
    let rollouts = if eval::METHODS.contains(&method) {
        viz::record_rollouts(task, Driver::Controller(method), setting, &seeds, &target)?
    } else {
        let m = method
            .parse::<Method>()
            .map_err(|e| anyhow::anyhow!("--method: {e}, or one of {}", eval::METHODS.join(", ")))?;
        let cell = cell_args.cell(task, m);
        // A checkpoint folder's parent is its run folder.
        let dir = match checkpoint {
            Some(c) if c.join("checkpoint.json").is_file() => c.parent().map(PathBuf::from).unwrap_or(c),
            Some(c) => c,
            None => cell_args.run_dir(&cell),
        };
        let mut policy = learned::load_policy(&cell, &dir, device.resolve()?)?;
        viz::record_rollouts(task, Driver::Policy(&mut policy), setting, &seeds, &target)?
    };
    for (i, (r, seed)) in rollouts.iter().zip(&seeds).enumerate() {
        eprintln!("episode_{i} (seed {seed}): {:?} after {} steps, progress {:.2}", r.outcome, r.steps, r.progress);
    }
    match &target {
        Target::File(f) => eprintln!(
            "recorded {episodes} {task} {setting} episodes into {} in {:.1} s; open it with `rerun {}` (rerun {})",
            f.display(),
            start.elapsed().as_secs_f64(),
            f.display(),
            viz::RERUN_VERSION
        ),
        Target::Spawn => eprintln!("streamed {episodes} episodes to the viewer"),
    }
    Ok(())
}

fn perf_command(
    mut tasks: Vec<String>,
    episodes: usize,
    json: bool,
    only: PerfPart,
    methods: &[Method],
    sizes: &[Size],
    device: DeviceChoice,
) -> Result<()> {
    if only != PerfPart::Sim {
        perf::run_policy(device.resolve()?, methods, sizes, json)?;
    }
    if only == PerfPart::Policy {
        return Ok(());
    }
    if episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    if tasks.is_empty() {
        tasks = tasks::TASKS.iter().map(|t| t.to_string()).collect();
    }
    for t in &tasks {
        tasks::make(t)?;
    }
    perf::run(&tasks, episodes, json)
}
