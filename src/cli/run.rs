//! `bench run`: a preset's grid, its tables, and its cells beside the reference set.

use super::*;

/// `bench run`: a preset and what overrides it.
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct RunArgs {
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
    /// The trained methods' networks: small, medium (small's schedule, networks between small's and the official) or paper (default: the preset's: paper for paper, small for the others).
    #[arg(long)]
    size: Option<Size>,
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

/// The committed reference set (cell files only; see the README's "Results, and how to cite a number").
pub(crate) const REFERENCE_DIR: &str = "results/reference/small";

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
            g.set_demos(&self.demos);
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
        g.size = self.size.or(g.size);
        g.shard = self.shard;
        g
    }

    fn out(&self) -> PathBuf {
        let protocol = self.protocol.unwrap_or(self.preset.protocol());
        self.out.clone().unwrap_or_else(|| grid::default_out(self.preset, protocol))
    }
}

/// `bench run`: the grid, then the tables (printed) and the tables and figure (written into the results folder).
pub(crate) fn run_command(args: &RunArgs, threads: usize) -> Result<()> {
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
pub(crate) fn print_beside_reference(out: &std::path::Path, reference: &std::path::Path) -> Result<()> {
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
