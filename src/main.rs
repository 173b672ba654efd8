//! `bench`: the one binary of equibench. Each subcommand is a thin layer over the
//! library crates; errors surface here, once, through `anyhow`.

use anyhow::{Result, bail};
use clap::{Parser, Subcommand};
use equibench::cell::{Cell, Driver};
use equibench::grid::{self, Grid, Preset, RunOptions, Shard};
use equibench::training::{self, DEFAULT_RUNS_DIR, TrainOptions};
use equibench::{eval, perf};
use policy::config::{Method, Size};
use policy::device::{self, DeviceChoice};
use results::protocol::Protocol;
use results::table::Format;
use scripted_demos::experts::ErrorAxes;
use std::ffi::OsStr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;
use tasks::{Setting, TaskName};

const VERSION: &str = concat!(env!("CARGO_PKG_VERSION"), " (git ", env!("EQUIBENCH_GIT_REVISION"), ")");

#[derive(Parser)]
#[command(name = "bench", version = VERSION, about = "equibench: the ET-SEED simulation study in Rust")]
struct Cli {
    /// libtorch intra-op threads (1 is steady on small CPUs; see ARCHITECTURE.md).
    #[arg(long, global = true, default_value_t = 1, value_parser = AtLeastOne)]
    threads: usize,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Report the build, the linked libtorch and the devices, and run a check on the chosen device.
    Env(EnvArgs),
    /// Record expert demonstrations into a zarr dataset (DP3 layout) and print its path.
    Demos(DemosArgs),
    /// Train one cell's policy (task, method, size, demos, seed) on its T demos; resumes from its last checkpoint.
    Train(TrainArgs),
    /// Roll out a scripted controller (expert, still) or a trained policy and print success, progress and geodesic distance per setting.
    Eval(EvalArgs),
    /// Record rollouts (scene, cloud, end effectors, executed and expert paths, predicted chunks, ET-SEED's denoising poses, progress) for the rerun viewer.
    Viz(VizArgs),
    /// Run a preset's grid (cells in parallel, resumable, shardable), write each cell's result and print both tables.
    Run(RunArgs),
    /// Print Table 1 (success) and Table 2 (geodesic distance) from saved results.
    Table(TableArgs),
    /// Exit non-zero, naming the cells, when saved success rates fall below a baseline CSV by more than a binomial tolerance.
    Check(CheckArgs),
    /// The paper's appendix experiment: P1Net, P2Net and P3Net trained on the same clouds, and the Inv.+Eqv. and Pure Eqv. processes; loss curves as CSV and figures.
    Appendix(AppendixArgs),
    /// A task's success threshold from its scripted controllers: calligraphy's criterion against the expert's own paths with smooth errors of known size (pass rates per error, and the thresholds that pass a share of the paths at the tolerated error); the garments' from the expert's and `still`'s episodes, and on the fold the expert's with its grasp and drop points off by errors of known length.
    Calibrate(CalibrateArgs),
    /// Throughput of the simulator (per task, and a fixed reference scene) and of each method's training and planning.
    Perf(PerfArgs),
    /// ET-SEED's SE(3) chain on a trained cell's own demos, teacher-forced: the training loss per k, the cloud anchor's error, and the last step's error from the forward process's H¹ and from the sampler's own.
    Chain(ChainArgs),
}

#[derive(clap::Args, Debug, Clone)]
struct ChainArgs {
    #[arg(long, help = tasks_help("Task name"))]
    task: TaskName,
    #[arg(long, help = trained_methods_help())]
    method: Method,
    /// Training windows measured, the first N of the demos (default: every window).
    #[arg(long, value_parser = AtLeastOne)]
    windows: Option<usize>,
    /// Print the diagnosis as one JSON object.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    cell: CellArgs,
}

/// A count of at least 1; anything else is refused with "--<flag> must be at least 1".
#[derive(Clone)]
struct AtLeastOne;

impl clap::builder::TypedValueParser for AtLeastOne {
    type Value = usize;
    fn parse_ref(&self, cmd: &clap::Command, arg: Option<&clap::Arg>, value: &OsStr) -> Result<usize, clap::Error> {
        let text = value.to_string_lossy();
        match text.parse::<usize>() {
            Ok(n) if n >= 1 => Ok(n),
            _ => Err(invalid(cmd, arg, format!("must be at least 1, not '{text}'"))),
        }
    }
}

/// A base seed below [`tasks::SEED_LIMIT`], where demo and evaluation seeds stay disjoint.
#[derive(Clone)]
struct BaseSeed;

impl clap::builder::TypedValueParser for BaseSeed {
    type Value = u64;
    fn parse_ref(&self, cmd: &clap::Command, arg: Option<&clap::Arg>, value: &OsStr) -> Result<u64, clap::Error> {
        let text = value.to_string_lossy();
        match text.parse::<u64>() {
            Ok(n) if n < tasks::SEED_LIMIT => Ok(n),
            Ok(_) => Err(invalid(
                cmd,
                arg,
                format!(
                    "must be below 2^31 = {}, not {text} (episode seeds shift it by 32 bits, and from 2^31 on demo and evaluation seeds would meet)",
                    tasks::SEED_LIMIT
                ),
            )),
            Err(_) => Err(invalid(cmd, arg, format!("must be a whole number, not '{text}'"))),
        }
    }
}

/// The one-line error of a refused value, naming its flag.
fn invalid(cmd: &clap::Command, arg: Option<&clap::Arg>, why: String) -> clap::Error {
    let flag = arg.and_then(|a| a.get_long()).map_or_else(|| "a value".to_owned(), |l| format!("--{l}"));
    clap::Error::raw(clap::error::ErrorKind::ValueValidation, format!("{flag} {why}\n")).with_cmd(cmd)
}

/// The help of a `--method` that takes only trained methods.
fn trained_methods_help() -> String {
    format!("Trained method: {}", Method::names())
}

/// The help of a `--method` that takes any driver.
fn drivers_help() -> String {
    format!("expert (the scripted upper bound), still (holds its pose), or a trained method: {}", Method::names())
}

/// The help of a `--task`.
fn tasks_help(what: &str) -> String {
    format!(
        "{what} ({}; from the paper's start at the object: {})",
        tasks::TASKS.join(", "),
        tasks::registry::OBJECT_STARTS.join(", ")
    )
}

#[derive(clap::Args, Debug, Clone)]
struct EnvArgs {
    /// Where to run the check: cpu, or cuda (needs `scripts/setup --cuda` and a GPU).
    #[arg(long, default_value = "cpu")]
    device: DeviceChoice,
}

#[derive(clap::Args, Debug, Clone)]
struct DemosArgs {
    #[arg(long, help = tasks_help("Task name"))]
    task: TaskName,
    /// T or NP.
    #[arg(long)]
    setting: Setting,
    /// Number of demonstrations.
    #[arg(long, value_parser = AtLeastOne)]
    count: usize,
    /// Base seed of the demo episodes (below 2^31).
    #[arg(long, default_value_t = 0, value_parser = BaseSeed)]
    seed: u64,
    /// Folder that holds the datasets.
    #[arg(long, default_value = scripted_demos::dataset::DEFAULT_DATA_DIR)]
    out: PathBuf,
    /// Also record the demonstrations into this rerun file (.rrd).
    #[arg(long)]
    viz: Option<PathBuf>,
    /// Also say whether the first grasps can be read off the first clouds: predicted
    /// leave-one-out by the other demos' mean and by the nearest first cloud.
    #[arg(long)]
    grasps: bool,
    /// Points of each first cloud that --grasps compares (its first, as the policies read them).
    #[arg(long, default_value_t = 128, requires = "grasps", value_parser = AtLeastOne)]
    grasp_points: usize,
}

#[derive(clap::Args, Debug, Clone)]
struct TrainArgs {
    #[arg(long, help = tasks_help("Task name"))]
    task: TaskName,
    #[arg(long, help = trained_methods_help())]
    method: Method,
    #[command(flatten)]
    cell: CellArgs,
    /// Optimisation steps (default: the size preset's).
    #[arg(long)]
    steps: Option<usize>,
    /// Points of each observed cloud the network reads (default: the size preset's; at most the task's cloud).
    #[arg(long, value_parser = AtLeastOne)]
    points: Option<usize>,
    /// Train on this dataset instead of the cell's (it must hold the cell's task and demo count).
    #[arg(long)]
    dataset: Option<PathBuf>,
    /// Folder that holds the datasets (built there when missing).
    #[arg(long, default_value = scripted_demos::dataset::DEFAULT_DATA_DIR)]
    data: PathBuf,
    /// Base seed of the demo episodes (below 2^31).
    #[arg(long, default_value_t = 0, value_parser = BaseSeed)]
    demo_seed: u64,
    /// cpu, or cuda.
    #[arg(long, default_value = "cpu")]
    device: DeviceChoice,
}

#[derive(clap::Args, Debug, Clone)]
struct EvalArgs {
    #[arg(long, value_delimiter = ',', required = true, help = tasks_help("Task names, comma-separated"))]
    task: Vec<TaskName>,
    #[arg(long, help = drivers_help())]
    method: Driver,
    /// T, NP, NPO, a comma-separated list of them, both (T and NP) or all.
    #[arg(long, default_value = "both")]
    setting: SettingChoice,
    /// Episodes per setting.
    #[arg(long, default_value_t = 100, value_parser = AtLeastOne)]
    episodes: usize,
    /// One JSON object per line per (task, method, setting).
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    cell: CellArgs,
    /// cpu, or cuda (trained methods).
    #[arg(long, default_value = "cpu")]
    device: DeviceChoice,
}

#[derive(clap::Args, Debug, Clone)]
#[command(group(clap::ArgGroup::new("target").required(true).args(["out", "spawn"])))]
struct VizArgs {
    #[arg(long, help = tasks_help("Task name"))]
    task: TaskName,
    #[arg(long, help = drivers_help())]
    method: Driver,
    /// T or NP.
    #[arg(long)]
    setting: Setting,
    /// The trained method's run folder (or its checkpoint folder) instead of the cell's.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Episodes to record (those of `bench eval` with the same --seed, in order).
    #[arg(long, default_value_t = 1, value_parser = AtLeastOne)]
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
}

#[derive(clap::Args, Debug, Clone)]
struct TableArgs {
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
    /// Print each trained method's budget instead (points × frames read, parameters,
    /// steps, training time per cell; Markdown).
    #[arg(long, conflicts_with_all = ["paper", "plot"])]
    budget: bool,
}

#[derive(clap::Args, Debug, Clone)]
struct CheckArgs {
    #[command(flatten)]
    results: ResultsArgs,
    /// A summary CSV (`bench table --format csv`), e.g. results/baselines/ci.csv.
    #[arg(long)]
    baseline: PathBuf,
    /// Width of the tolerance in standard deviations of the Wilson interval (1.96: 95%).
    #[arg(long, default_value_t = results::check::DEFAULT_Z)]
    z: f64,
}

#[derive(clap::Args, Debug, Clone)]
struct AppendixArgs {
    /// Training epochs of every net.
    #[arg(long, default_value_t = 20, value_parser = AtLeastOne)]
    epochs: usize,
    /// Training clouds (random rotations of one shape).
    #[arg(long, default_value_t = 64, value_parser = AtLeastOne)]
    samples: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Where the CSV files and figures go.
    #[arg(long, default_value = "results/out/appendix")]
    out: PathBuf,
}

#[derive(clap::Args, Debug, Clone)]
struct CalibrateArgs {
    /// calligraphy (its chamfer and ink thresholds, from the expert's paths with errors of known size),
    /// fling_garment (its coverage threshold, from the expert's and `still`'s episodes) or
    /// fold_garment (its IoU threshold, the same way, and the expert's folds with its grasp and drop points off by --errors).
    #[arg(long, default_value = "calligraphy")]
    task: TaskName,
    /// Calligraphy: path errors to trace, RMS per axis in mm, comma-separated [default: 0,1,2,3,4,6].
    /// fold_garment: how far (mm) every grasp and drop point lies off in the table's plane [default: 0,5,10,20,30].
    #[arg(long, value_delimiter = ',', value_parser = millimetres)]
    errors: Option<Vec<f64>>,
    /// Calligraphy: which axes each error displaces, comma-separated: xyz (the calibration's), xy (the paper's plane), z (the press depth) [default: xyz].
    #[arg(long, value_delimiter = ',')]
    axes: Option<Vec<ErrorAxes>>,
    /// Calligraphy: the error the criterion must tolerate (mm, RMS per axis; one of --errors): see `tasks::calligraphy` [default: 2].
    #[arg(long, value_parser = millimetres)]
    tolerance: Option<f64>,
    /// The share of the tolerated paths (calligraphy) or of the expert's episodes (fling_garment) that the threshold passes.
    #[arg(long, default_value_t = 0.9, value_parser = share)]
    share: f64,
    /// Episodes per error or controller (and of the policy, with --method).
    #[arg(long, default_value_t = 100, value_parser = AtLeastOne)]
    episodes: usize,
    /// Also trace this trained method's T episodes (the cell's run, see --runs and --run) on the same measures
    /// (calligraphy: its paths; fold_garment: its grasps and drops).
    #[arg(long)]
    method: Option<Method>,
    /// With --method: roll the policy out in the scenes of the demos it was trained on
    /// (the first --episodes of them) instead of new T scenes, which tells failing to
    /// reproduce a demo from failing to carry it to another scene.
    #[arg(long, requires = "method")]
    demo_scenes: bool,
    /// --seed is the base seed of the episodes (scenes and errors) and, with --method, the cell's.
    #[command(flatten)]
    cell: CellArgs,
    /// One JSON object per line per error.
    #[arg(long)]
    json: bool,
}

/// A length in mm, finite and not negative.
fn millimetres(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        _ => Err(format!("must be a length in mm, 0 or more, not '{text}'")),
    }
}

/// A share strictly between 0 and 1.
fn share(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(v) if v > 0.0 && v < 1.0 => Ok(v),
        _ => Err(format!("must be a share between 0 and 1 (exclusive), not '{text}'")),
    }
}

#[derive(clap::Args, Debug, Clone)]
struct PerfArgs {
    #[arg(long, value_delimiter = ',', help = tasks_help("Tasks to time (all by default)"))]
    task: Vec<TaskName>,
    /// Expert episodes timed per task.
    #[arg(long, default_value_t = 5, value_parser = AtLeastOne)]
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
    #[arg(long, default_value_t = 25, value_parser = AtLeastOne)]
    demos: usize,
    /// Seed of the cell: training, and the evaluation episodes (which are disjoint from every demo seed; below 2^31)
    /// (default: the protocol's first, 0 or 100).
    #[arg(long, value_parser = BaseSeed)]
    seed: Option<u64>,
    /// dev (seeds 0–99, for development) or report (100 and up, for reported figures):
    /// --seed must be one of its seeds (default: the protocol of --seed; dev).
    #[arg(long)]
    protocol: Option<Protocol>,
    /// Folder of the run folders.
    #[arg(long, default_value = DEFAULT_RUNS_DIR)]
    runs: PathBuf,
    /// This run folder instead of the cell's under --runs.
    #[arg(long)]
    run: Option<PathBuf>,
}

impl CellArgs {
    /// `--seed`, checked against `--protocol`, or the protocol's first seed.
    fn seed(&self) -> Result<u64> {
        match (self.seed, self.protocol) {
            (Some(seed), Some(p)) => p.check(seed).map(|()| seed).map_err(|e| anyhow::anyhow!("--seed: {e}")),
            (Some(seed), None) => Ok(seed),
            (None, p) => Ok(p.unwrap_or(Protocol::Dev).first_seed()),
        }
    }

    fn cell<D>(&self, task: TaskName, driver: D) -> Result<Cell<D>> {
        Ok(Cell { task, driver, size: self.size, demos: self.demos, seed: self.seed()? })
    }

    fn run_dir(&self, cell: &Cell<Method>) -> PathBuf {
        self.run.clone().unwrap_or_else(|| cell.run_dir(&self.runs))
    }
}

/// Which results folder `table` and `check` read: `--out`, else the preset's default.
#[derive(clap::Args, Debug, Clone)]
struct ResultsArgs {
    /// The preset whose default folder (results/out/<preset>) is read when --out is not given.
    #[arg(long, default_value = "default")]
    preset: Preset,
    /// With --preset, the folder of a run under this protocol (results/out/<preset>_<protocol>
    /// when it is not the preset's own).
    #[arg(long)]
    protocol: Option<Protocol>,
    /// The results folder (default: results/out/<preset>).
    #[arg(long)]
    out: Option<PathBuf>,
}

impl ResultsArgs {
    fn dir(&self) -> PathBuf {
        let protocol = self.protocol.unwrap_or(self.preset.protocol());
        self.out.clone().unwrap_or_else(|| grid::default_out(self.preset, protocol))
    }
}

/// `bench run`: a preset and what overrides it.
#[derive(clap::Args, Debug, Clone)]
struct RunArgs {
    /// ci (minutes, the CI gate), default (the main job: every method on the door at the full small schedule, on a CPU), reference (every cell of the committed reference set, as its files record them) or paper (the paper's protocol and sizes).
    #[arg(long, default_value = "default")]
    preset: Preset,
    /// The results folder: cell files, training runs, tables, figure (default: results/out/<preset>).
    #[arg(long)]
    out: Option<PathBuf>,
    #[arg(long, value_delimiter = ',', help = tasks_help("Tasks, comma-separated (default: the preset's; with reference, keeps its cells of these)"))]
    tasks: Vec<TaskName>,
    #[arg(long, value_delimiter = ',', help = format!("Methods, comma-separated (default: the preset's; with reference, keeps its cells of these): {}", Driver::names()))]
    methods: Vec<Driver>,
    /// Demo counts, comma-separated (default: the preset's).
    #[arg(long, value_delimiter = ',', value_parser = AtLeastOne)]
    demos: Vec<usize>,
    /// Number of training seeds, the first N of the protocol's (default: the preset's).
    #[arg(long, value_parser = AtLeastOne)]
    seeds: Option<usize>,
    /// Whose seeds: dev (0–99, for development) or report (100 and up, for reported
    /// figures) (default: report, dev for the ci preset).
    #[arg(long)]
    protocol: Option<Protocol>,
    /// Settings every cell evaluates: T, NP, NPO, a comma-separated list, both (T and NP)
    /// or all (default: the preset's; T and NP for ci, all for the others).
    #[arg(long)]
    settings: Option<SettingChoice>,
    /// Rollouts per setting and seed (default: the preset's).
    #[arg(long, value_parser = AtLeastOne)]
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
    /// The reference set the run's cells are set beside, episode for episode, after its tables.
    #[arg(long, default_value = REFERENCE_DIR)]
    reference: PathBuf,
    /// List this shard's cells, whether the results folder holds each, and an estimate of
    /// the time of the rest (from the speeds bench perf measured, results/speeds.json, and
    /// the control steps the reference cells' episodes took); run nothing.
    #[arg(long)]
    plan: bool,
}

/// The committed reference set (cell files only; see the README's "Results").
const REFERENCE_DIR: &str = "results/reference/small";

impl RunArgs {
    fn grid(&self) -> Grid {
        let mut g = Grid::preset(self.preset);
        if !self.tasks.is_empty() {
            g.set_tasks(&self.tasks);
        }
        if !self.methods.is_empty() {
            g.set_methods(&self.methods);
        }
        if !self.demos.is_empty() {
            g.demos = self.demos.clone();
        }
        g.seeds = self.seeds.unwrap_or(g.seeds);
        g.protocol = self.protocol.unwrap_or(g.protocol);
        if let Some(r) = self.rollouts {
            g.set_rollouts(r);
        }
        if let Some(s) = &self.settings {
            g.settings = s.settings();
        }
        g.steps = self.steps.or(g.steps);
        g.shard = self.shard;
        g
    }

    fn out(&self) -> PathBuf {
        let protocol = self.protocol.unwrap_or(self.preset.protocol());
        self.out.clone().unwrap_or_else(|| grid::default_out(self.preset, protocol))
    }
}

/// `--setting(s)`: settings in table order, each once: a comma-separated list of
/// T, NP and NPO, `both` (T and NP) or `all`.
#[derive(Debug, Clone)]
struct SettingChoice(Vec<Setting>);

impl std::str::FromStr for SettingChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let named = match s {
            "both" => vec![Setting::T, Setting::NP],
            "all" => Setting::ALL.to_vec(),
            list => list
                .split(',')
                .map(|x| x.trim().parse().map_err(|e: String| format!("{e}, a list of them, both or all")))
                .collect::<Result<_, _>>()?,
        };
        Ok(Self(Setting::ALL.into_iter().filter(|s| named.contains(s)).collect()))
    }
}

impl SettingChoice {
    fn settings(&self) -> Vec<Setting> {
        self.0.clone()
    }
}

/// Keeps freed memory in the process: glibc's mmap threshold starts at 128 KiB and
/// grows only as mapped blocks are freed, so each training step paid page faults for
/// its activations again (a third of the time in `sys`). The threshold is fixed at
/// its largest, 32 MiB, and trimming is off: the heap keeps and reuses every block
/// below it. Blocks of 32 MiB and more (per-edge tensors of paper-sized graphs, none
/// at `small`) are still mapped and unmapped: kept in the heap too (mmap off, as
/// before), they fragmented it: one training step of ET-SEED's paper network at
/// batch 16 passed 22.6 GB of resident memory, where it now peaks at 9.9 GB.
fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator parameters; called before any thread starts.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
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
        Command::Table(args) => table_command(&args),
        Command::Check(args) => check_command(&args),
        Command::Appendix(args) => appendix_command(&args),
        Command::Env(args) => env(args.device, cli.threads),
        Command::Perf(args) => perf_command(&args),
        Command::Chain(args) => chain_command(&args),
        Command::Calibrate(args) => calibrate_command(&args),
        Command::Demos(args) => demos_command(&args),
        #[cfg(feature = "viz")]
        Command::Viz(args) => viz_command(&args),
        #[cfg(not(feature = "viz"))]
        Command::Viz(_) => Err(anyhow::anyhow!(NO_VIZ)),
        Command::Train(args) => train_command(&args),
        Command::Eval(args) => eval_command(&args),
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
    if args.plan {
        grid.validate()?;
        let speeds = equibench::plan::Speeds::load(std::path::Path::new(equibench::plan::SPEEDS))?;
        let recorded = if args.reference.is_dir() { grid::read_cells(&args.reference)? } else { Vec::new() };
        let planned = equibench::plan::plan(&grid, &out, &speeds, &recorded);
        print!("{}", equibench::plan::render(&planned, workers, &speeds, &args.reference));
        return Ok(());
    }
    let opts = RunOptions { out: out.clone(), data_dir: args.data.clone(), device: args.device.resolve()?, workers };
    let start = Instant::now();
    let done = grid::run(&grid, &opts)?;
    eprintln!(
        "grid done in {:.1} min: {} cells run, {} already done",
        start.elapsed().as_secs_f64() / 60.0,
        done.computed,
        done.skipped
    );
    let summary = grid::summary(&out)?;
    let written = grid::write_report(&out, &summary)?;
    println!("{}", results::table::render(&summary.rows, Format::Markdown, None, Some(&summary.protocol)));
    eprintln!("wrote {}", written.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "));
    print_beside_reference(&out, &args.reference)
}

/// Prints the run's cells beside the reference set's (`results::reference`); a run
/// into the reference set itself has nothing to compare.
fn print_beside_reference(out: &std::path::Path, reference: &std::path::Path) -> Result<()> {
    if !reference.is_dir() {
        eprintln!("no reference set at {}: nothing to set this run beside", reference.display());
        return Ok(());
    }
    if std::fs::canonicalize(out)? == std::fs::canonicalize(reference)? {
        return Ok(());
    }
    let report = results::reference::compare(&grid::read_cells(out)?, &grid::read_cells(reference)?);
    println!("{}", results::reference::render(&report, &reference.display().to_string()));
    Ok(())
}

fn table_command(args: &TableArgs) -> Result<()> {
    let out = args.results.dir();
    if args.budget {
        anyhow::ensure!(args.format == Format::Markdown, "--budget prints Markdown only: leave out --format");
        let rows = equibench::budget::budgets(&grid::read_cells(&out)?)?;
        anyhow::ensure!(!rows.is_empty(), "{}: no trained cell to take a budget of", out.display());
        print!("{}", equibench::budget::render(&rows));
        return Ok(());
    }
    let summary = grid::summary(&out)?;
    let paper_table = args.paper.then(results::paper::PaperTable::load);
    print!("{}", results::table::render(&summary.rows, args.format, paper_table.as_ref(), Some(&summary.protocol)));
    if args.plot {
        let written = grid::write_plot(&out, &summary.rows)?;
        eprintln!("wrote {}", written.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "));
    }
    Ok(())
}

fn check_command(args: &CheckArgs) -> Result<()> {
    let (out, baseline, z) = (args.results.dir(), &args.baseline, args.z);
    if !(z.is_finite() && z > 0.0) {
        bail!("--z must be a positive number, not {z}");
    }
    let base = results::summary::read_csv(baseline).map_err(anyhow::Error::msg)?;
    let rows = grid::summary(&out)?.rows;
    // The expert is equivariant too (it plans from the true state in the task frame).
    let equivariant = |name: &str| match name.parse::<Driver>() {
        Ok(Driver::Trained(m)) => m.equivariant(),
        Ok(driver) => driver == Driver::EXPERT,
        Err(_) => false,
    };
    let report = results::check::check(&base, &rows, z, &equivariant);
    for r in &report.regressions {
        println!("REGRESSION {}", r.describe(z));
    }
    for m in &report.missing {
        println!("MISSING {m}: in {} but not in {}", baseline.display(), out.display());
    }
    if !report.ok() {
        bail!("{} of {} baseline cells regressed or are missing", base.len() - report.passed, base.len());
    }
    println!("ok: {} cells within tolerance of {}", report.passed, baseline.display());
    Ok(())
}

/// `bench calibrate`: a task's success threshold from its expert (calligraphy: the
/// ink per path error; the garments: the expert's and `still`'s metric).
fn calibrate_command(args: &CalibrateArgs) -> Result<()> {
    match args.task.base() {
        tasks::calligraphy::NAME => calibrate_calligraphy(args),
        tasks::fling_garment::NAME | tasks::fold_garment::NAME => calibrate_garment(args),
        other => anyhow::bail!(
            "--task {other}: bench calibrate sets the thresholds of {}, {} and {}, not of {other}",
            tasks::calligraphy::NAME,
            tasks::fling_garment::NAME,
            tasks::fold_garment::NAME
        ),
    }
}

/// The fold's default `--errors` (mm): up to one and a half pick radii.
const FOLD_ERRORS_MM: [f64; 5] = [0.0, 5.0, 10.0, 20.0, 30.0];

/// `bench calibrate --task fling_garment|fold_garment`: `still`'s and the expert's
/// metric (and on the fold, the expert's with its points off by `--errors`).
fn calibrate_garment(args: &CalibrateArgs) -> Result<()> {
    use equibench::garment_threshold::{CONTROLLERS, Runner, metric_runs, threshold};
    let task = args.task;
    let fold = task.base() == tasks::fold_garment::NAME;
    let not_here = [
        ("--errors", args.errors.is_some() && !fold),
        ("--method", args.method.is_some() && !fold),
        ("--demo-scenes", args.demo_scenes && !fold),
        ("--axes", args.axes.is_some()),
        ("--tolerance", args.tolerance.is_some()),
    ];
    if let Some((flag, _)) = not_here.iter().find(|(_, given)| *given) {
        let owners = match *flag {
            "--errors" | "--method" | "--demo-scenes" => "calligraphy's and fold_garment's",
            _ => "calligraphy's",
        };
        anyhow::bail!("{flag} is {owners}; --task {task} calibrates on the scripted controllers alone");
    }
    let seed = args.cell.seed()?;
    // Loaded first, so that a missing run fails before the minutes of rolling out.
    let policy = match args.method {
        Some(method) => {
            let cell = args.cell.cell(task, method)?;
            let dir = args.cell.run_dir(&cell);
            Some((training::load_policy(&cell, &dir, tch::Device::Cpu)?, cell, dir))
        }
        None => None,
    };
    let (present, metric) = if fold {
        (tasks::fold_garment::SUCCESS_IOU, "silhouette IoU with the ideal fold")
    } else {
        (tasks::fling_garment::SUCCESS_COVERAGE, "normalised coverage")
    };
    let [still, expert] = CONTROLLERS.map(|c| metric_runs(task, c, args.episodes, seed));
    let off: Vec<_> = if fold {
        let errors = args.errors.clone().unwrap_or(FOLD_ERRORS_MM.to_vec());
        errors
            .iter()
            .filter(|&&mm| mm > 0.0)
            .map(|&mm| metric_runs(task, Runner::PlaceError(mm / 1e3), args.episodes, seed))
            .collect()
    } else {
        Vec::new()
    };
    let calibrated = threshold(&expert, &still, args.share);
    let rows: Vec<_> = [&still, &expert].into_iter().chain(&off).collect();
    let traced = match policy {
        Some((mut p, cell, dir)) => Some((
            equibench::fold_grasps::policy_grasps(&mut p, &cell, args.demo_scenes, args.episodes)
                .map_err(|e| anyhow::anyhow!("{}: {e:#}", dir.display()))?,
            dir,
        )),
        None => None,
    };
    let grasp_rows: Vec<(String, &[equibench::fold_grasps::GraspLog])> = rows
        .iter()
        .filter(|r| r.runner != Runner::Scripted(equibench::cell::Scripted::Still))
        .map(|r| (r.runner.label(), &r.grasps[..]))
        .chain(traced.iter().map(|(p, _)| (p.method.as_str().to_owned(), &p.logs[..])))
        .filter(|(_, logs)| !logs.is_empty())
        .collect();
    if args.json {
        for r in &rows {
            let mut j = r.to_json(present);
            if fold {
                j["folds"] = equibench::fold_grasps::folds_json(&r.grasps);
            }
            println!("{j}");
        }
        if let Some((p, dir)) = &traced {
            println!("{}", p.to_json(dir));
        }
        println!("{}", serde_json::json!({ "share": args.share, "threshold": calibrated, "present": present }));
        return Ok(());
    }
    println!(
        "{task}: {metric} of {} T episodes per controller, base seed {seed}, each run its {} steps past any success",
        args.episodes,
        task.make().spec().step_limit
    );
    println!(
        "{:<18} {:>10} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>8}",
        "", "reset p50", "last p50", "best p05", "best p10", "best p50", "best p95", "best max", "pass now", "slipped"
    );
    for r in &rows {
        let s = r.summary();
        let [p05, p10, p50, p95, max] = s.best;
        println!(
            "{:<18} {:>10.3} {:>9.3} {p05:>9.3} {p10:>9.3} {p50:>9.3} {p95:>9.3} {max:>9.3} {:>8.0}% {:>7.0}%",
            r.runner.label(),
            s.reset_median,
            s.last_median,
            100.0 * r.pass_rate(present),
            100.0 * r.slipped()
        );
    }
    match calibrated {
        Some(t) => println!(
            "threshold passing {:.0}% of the expert's episodes: {t:.2} (expert {:.0}%, still {:.0}%; present: {present:.2})",
            100.0 * args.share,
            100.0 * expert.pass_rate(t),
            100.0 * still.pass_rate(t)
        ),
        None => println!(
            "no threshold passes {:.0}% of the expert's episodes and none of still's: still reaches {:.3}",
            100.0 * args.share,
            still.best_quantile(1.0)
        ),
    }
    if let Some((p, dir)) = &traced {
        println!(
            "{} ({}): {:.0}% of {} episodes in {} fold; on its own demos, teacher-forced, arm 0's targets lie {:.1} mm off in the plane and {:.1} mm in height (RMS over {} windows)",
            p.method,
            dir.display(),
            100.0 * p.success,
            p.logs.len(),
            p.at.scenes,
            1e3 * p.at.forced.lateral_rms,
            1e3 * p.at.forced.height_rms,
            p.at.forced.windows
        );
    }
    if !grasp_rows.is_empty() {
        println!(
            "each arm's first grasp of each fold (a closing, off the fold's grasp point as the cloth lies then) and its first drop after it (a commanded release, off where the ideal fold lays that point), mm; closings: all of them per arm"
        );
        println!(
            "{:<18} {:>4} {:>11} {:>9} {:>9} {:>9} {:>10} {:>7} {:>8} {:>8}",
            "",
            "fold",
            "both close",
            "closings",
            "grasp p50",
            "grasp p90",
            "height p50",
            "picked",
            "drop p50",
            "drop p90"
        );
        for (label, logs) in &grasp_rows {
            for f in equibench::fold_grasps::summarise(logs) {
                println!(
                    "{label:<18} {:>4} {:>10.0}% {:>9.2} {:>9.1} {:>9.1} {:>10.1} {:>6.0}% {:>8.1} {:>8.1}",
                    f.fold,
                    100.0 * f.reached,
                    f.closings,
                    1e3 * f.grasp_off[0],
                    1e3 * f.grasp_off[1],
                    1e3 * f.grasp_height,
                    100.0 * f.held,
                    1e3 * f.drop_off[0],
                    1e3 * f.drop_off[1]
                );
            }
        }
    }
    Ok(())
}

/// `bench calibrate` (calligraphy): thresholds from the expert's paths with errors.
fn calibrate_calligraphy(args: &CalibrateArgs) -> Result<()> {
    use equibench::calibrate::{Thresholds, Trace, level, median_trace};
    let errors = args.errors.clone().unwrap_or_else(|| vec![0.0, 1.0, 2.0, 3.0, 4.0, 6.0]);
    let axes = args.axes.clone().unwrap_or_else(|| vec![ErrorAxes::All]);
    let tolerance = args.tolerance.unwrap_or(2.0);
    anyhow::ensure!(
        errors.contains(&tolerance),
        "--tolerance {} mm is not one of --errors ({:?} mm): the thresholds are read off its paths",
        tolerance,
        errors
    );
    anyhow::ensure!(
        axes.contains(&ErrorAxes::All),
        "--axes must include xyz: the thresholds are read off paths with an error on every axis"
    );
    let seed = args.cell.seed()?;
    // Loaded first, so that a missing run fails before the minutes of tracing.
    let policy = match args.method {
        Some(method) => {
            let cell = args.cell.cell(tasks::calligraphy::NAME.parse()?, method)?;
            let dir = args.cell.run_dir(&cell);
            Some((training::load_policy(&cell, &dir, tch::Device::Cpu)?, cell, dir))
        }
        None => None,
    };
    let levels: Vec<_> = axes
        .iter()
        .flat_map(|&axes| errors.iter().map(move |&e| (axes, e)))
        .map(|(axes, e)| level(1e-3 * e, axes, args.episodes, seed))
        .collect();
    let at = levels.iter().find(|l| l.axes == ErrorAxes::All && l.rms == 1e-3 * tolerance).expect("checked above");
    let calibrated = at.thresholds(args.share);
    let criteria = [("present", Thresholds::present()), ("calibrated", calibrated)];
    let traced = match policy {
        Some((mut p, cell, dir)) => Some((
            equibench::calibrate::policy_paths(&mut p, &cell, args.demo_scenes, args.episodes)
                .map_err(|e| anyhow::anyhow!("{}: {e:#}", dir.display()))?,
            dir,
        )),
        None => None,
    };
    if args.json {
        for l in &levels {
            println!("{}", l.to_json(&criteria));
        }
        if let Some((paths, dir)) = &traced {
            println!("{}", paths.to_json(dir));
        }
        return Ok(());
    }
    let t = Thresholds::present();
    println!(
        "calligraphy, expert with a smooth path error (RMS per axis), {} episodes per error, base seed {seed}",
        args.episodes
    );
    println!(
        "thresholds read off the {} mm xyz paths ({:.0}% of them pass each): coverage >= {:.2}, chamfer <= {:.1} mm (present: {:.2}, {:.1} mm)",
        tolerance,
        100.0 * args.share,
        calibrated.coverage,
        1e3 * calibrated.chamfer,
        t.coverage,
        1e3 * t.chamfer
    );
    println!(
        "{:>4} {:>9} {:>9} {:>9} {:>10} {:>10} {:>10} {:>11}",
        "axes", "error mm", "cov p10", "cov p50", "chamf p50", "chamf p90", "pass now", "pass calib"
    );
    for l in &levels {
        println!(
            "{:>4} {:>9.1} {:>9.3} {:>9.3} {:>10.2} {:>10.2} {:>9.0}% {:>10.0}%",
            l.axes.as_str(),
            1e3 * l.rms,
            l.coverage_quantile(0.1),
            l.coverage_quantile(0.5),
            1e3 * l.chamfer_quantile(0.5),
            1e3 * l.chamfer_quantile(0.9),
            100.0 * l.pass_rate(t),
            100.0 * l.pass_rate(calibrated)
        );
    }
    println!(
        "\nwhere the paths ran (medians over episodes): steps; the share of steps ending pressed; the pressed tips' lateral RMS distance to the strokes, the same after the rigid motion that fits them best, and that motion (shift, turn); their mean depth; shares of the target's samples reached pressed (within {:.0} mm), passed over lifted, strayed from (within {:.0} mm), missed",
        1e3 * equibench::calibrate::REACH,
        1e3 * equibench::calibrate::NEAR
    );
    println!(
        "{:<22} {:>5} {:>7} {:>10} {:>8} {:>8} {:>7} {:>8} {:>7} {:>6} {:>7} {:>6}",
        "path",
        "steps",
        "pressed",
        "lateral mm",
        "fitted mm",
        "shift mm",
        "turn deg",
        "depth mm",
        "reached",
        "lifted",
        "strayed",
        "missed"
    );
    let print_trace = |name: &str, m: Trace| {
        println!(
            "{name:<22} {:>5} {:>7.2} {:>10.2} {:>8.2} {:>8.2} {:>7.2} {:>8.2} {:>7.2} {:>6.2} {:>7.2} {:>6.2}",
            m.steps,
            m.pressed,
            1e3 * m.lateral_rms,
            1e3 * m.lateral_rigid_rms,
            1e3 * m.misplaced_by,
            m.misturned_by.to_degrees(),
            1e3 * m.depth,
            m.reached,
            m.lifted,
            m.strayed,
            m.missed
        )
    };
    for l in &levels {
        print_trace(&format!("expert {} {:.1} mm", l.axes.as_str(), 1e3 * l.rms), median_trace(&l.traces));
    }
    if let Some((paths, dir)) = &traced {
        let method = paths.method;
        print_trace(method.as_str(), median_trace(&paths.traces));
        println!(
            "{method} ({}) in {}: success {:.0}% of {} episodes, coverage p10 {:.3}, p50 {:.3}",
            dir.display(),
            paths.scenes,
            100.0 * paths.success(),
            paths.rollouts.len(),
            paths.coverage_quantile(0.1),
            paths.coverage_quantile(0.5)
        );
        println!(
            "{method} on its demos' own observations (teacher-forced, {} windows): executed targets off the demo's by {:.2} mm RMS in the paper's plane, {:.2} mm in height",
            paths.forced.windows,
            1e3 * paths.forced.lateral_rms,
            1e3 * paths.forced.height_rms
        );
    }
    Ok(())
}

fn eval_command(args: &EvalArgs) -> Result<()> {
    let scripted = match args.method {
        Driver::Trained(method) => return eval_trained(args, method),
        Driver::Scripted(scripted) => scripted,
    };
    print_header(args.json);
    for &task in &args.task {
        for s in args.setting.settings() {
            print_row(&eval::evaluate(task, scripted, s, args.episodes, args.cell.seed()?), args.json);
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
    if row.setting == Setting::NPO {
        let (reached, succeeded) = row.reached_start();
        println!(
            "  reached the cell's start with the gripper open in {reached} of {}; of those, {succeeded} succeeded",
            row.rollouts.len()
        );
    }
}

fn train_command(args: &TrainArgs) -> Result<()> {
    let cell = args.cell.cell(args.task, args.method)?;
    let opts = TrainOptions {
        steps: args.steps,
        // `--steps` past a finished schedule extends it, as asked; without it, a run
        // folder on another schedule is refused rather than silently trained on.
        extend: args.steps.is_some(),
        points: args.points,
        device: args.device.resolve()?,
        dataset: args.dataset.clone(),
        data_dir: args.data.clone(),
        demo_seed: args.demo_seed,
        run_dir: args.cell.run_dir(&cell),
    };
    let bar = indicatif::ProgressBar::new(0);
    let dir = training::train(&cell, &opts, &bar)?.dir;
    bar.finish_and_clear();
    println!("{}", dir.display());
    Ok(())
}

/// `bench chain`: the diagnosis of a trained cell's chain on the demos it was trained on.
fn chain_command(args: &ChainArgs) -> Result<()> {
    let cell = args.cell.cell(args.task, args.method)?;
    let dir = args.cell.run_dir(&cell);
    let policy = equibench::training::load_policy(&cell, &dir, tch::Device::Cpu)?;
    let dataset = policy.meta.provenance["dataset"]
        .as_str()
        .map(PathBuf::from)
        .ok_or_else(|| anyhow::anyhow!("{}: the checkpoint names no dataset (provenance.dataset)", dir.display()))?;
    let demos = equibench::demos::demos_of(scripted_demos::dataset::read(&dataset)?, cell.task)?;
    let d = equibench::chain::diagnose(&policy, &demos, cell.seed, args.windows)?;
    if args.json {
        println!("{}", serde_json::json!({"cell": cell.to_string(), "run": dir, "chain": d}));
    } else {
        print!("{cell} ({}): {}", dir.display(), equibench::chain::describe(&d));
    }
    Ok(())
}

/// `bench eval` of a trained method: rows per setting, and the cell's result
/// file `<run>/eval.json` (written whole, then renamed into place).
fn eval_trained(args: &EvalArgs, method: Method) -> Result<()> {
    let device = args.device.resolve()?;
    let mut loaded = Vec::new();
    for &task in &args.task {
        let cell = args.cell.cell(task, method)?;
        let dir = args.cell.run_dir(&cell);
        let policy = training::load_policy(&cell, &dir, device)?;
        loaded.push((cell, dir, policy));
    }
    print_header(args.json);
    for (cell, dir, mut policy) in loaded {
        let mut rows = Vec::new();
        for s in args.setting.settings() {
            let start = Instant::now();
            let row = eval::evaluate_policy(&mut policy, &cell, s, args.episodes);
            print_row(&row, args.json);
            rows.push((row, start.elapsed().as_secs_f64()));
        }
        let result = serde_json::json!({
            "cell": {"task": cell.task.as_str(), "method": cell.driver.as_str(), "size": cell.size.as_str(), "demos": cell.demos, "seed": cell.seed, "protocol": Protocol::of_seed(cell.seed).as_str()},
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
fn appendix_command(args: &AppendixArgs) -> Result<()> {
    use policy::appendix::{AppendixConfig, multi_step, single_step};
    let (epochs, out) = (args.epochs, &args.out);
    let cfg = AppendixConfig { epochs, samples: args.samples, seed: args.seed, ..Default::default() };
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

fn demos_command(args: &DemosArgs) -> Result<()> {
    use scripted_demos::dataset::{DemoConfig, build};
    let cfg = DemoConfig { task: args.task, setting: args.setting, count: args.count, seed: args.seed };
    let start = Instant::now();
    let (path, reused) = build(&cfg, &args.out)?;
    if reused {
        eprintln!("up to date (same key): {}", path.display());
    } else {
        eprintln!(
            "recorded {} {} demos ({}) in {:.1} s",
            cfg.count,
            cfg.task,
            cfg.setting,
            start.elapsed().as_secs_f64()
        );
    }
    println!("{}", path.display());
    if args.grasps {
        let demos = equibench::demos::load_demos(&path, cfg.task)?;
        println!("{}", equibench::grasps::grasp_report(&demos, args.grasp_points)?);
    }
    if let Some(file) = &args.viz {
        record_demos(cfg.task, cfg.setting, &path, file)?;
    }
    Ok(())
}

/// `bench demos --viz`: the dataset's episodes, by their recorded seeds.
#[cfg(feature = "viz")]
fn record_demos(task: TaskName, setting: Setting, dataset: &std::path::Path, file: &std::path::Path) -> Result<()> {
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
fn record_demos(_: TaskName, _: Setting, _: &std::path::Path, _: &std::path::Path) -> Result<()> {
    bail!(NO_VIZ)
}

#[cfg(not(feature = "viz"))]
const NO_VIZ: &str = "this bench was built without the `viz` feature (rerun); rebuild with default features";

/// `bench viz`: rollouts of a controller or a trained cell into a recording.
#[cfg(feature = "viz")]
fn viz_command(args: &VizArgs) -> Result<()> {
    use equibench::viz::{self, Actor, Target};
    let (task, setting, episodes) = (args.task, args.setting, args.episodes);
    let target = args.out.clone().map_or(Target::Spawn, Target::File);
    let seeds = eval::episode_seeds(args.cell.seed()?, episodes);
    let start = Instant::now();
    let rollouts = match args.method {
        Driver::Scripted(scripted) => viz::record_rollouts(task, Actor::Scripted(scripted), setting, &seeds, &target)?,
        Driver::Trained(method) => {
            let cell = args.cell.cell(task, method)?;
            // A checkpoint folder's parent is its run folder.
            let dir = match &args.checkpoint {
                Some(c) if c.join("checkpoint.json").is_file() => c.parent().map_or_else(|| c.clone(), PathBuf::from),
                Some(c) => c.clone(),
                None => args.cell.run_dir(&cell),
            };
            let mut policy = training::load_policy(&cell, &dir, args.device.resolve()?)?;
            viz::record_rollouts(task, Actor::Policy(&mut policy), setting, &seeds, &target)?
        }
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

fn perf_command(args: &PerfArgs) -> Result<()> {
    if args.only != PerfPart::Sim {
        perf::run_policy(args.device.resolve()?, &args.method, &args.size, args.json)?;
    }
    if args.only == PerfPart::Policy {
        return Ok(());
    }
    let tasks: Vec<TaskName> = if args.task.is_empty() { TaskName::all().collect() } else { args.task.clone() };
    perf::run(&tasks, args.episodes, args.json)
}
