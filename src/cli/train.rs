//! `bench train`: one cell's policy on its T demos.

use super::*;

#[derive(clap::Args, Debug, Clone)]
pub(crate) struct TrainArgs {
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

pub(crate) fn train_command(args: &TrainArgs) -> Result<()> {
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
