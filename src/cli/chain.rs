//! `bench chain`: ET-SEED's SE(3) chain diagnosed on a cell's own demos.

use super::*;

#[derive(clap::Args, Debug, Clone)]
pub(crate) struct ChainArgs {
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

/// `bench chain`: the diagnosis of a trained cell's chain on the demos it was trained on.
pub(crate) fn chain_command(args: &ChainArgs) -> Result<()> {
    let cell = args.cell.cell(args.task, args.method)?;
    let dir = args.cell.run_dir(&cell);
    let policy = equibench::training::load_policy(&cell, &dir, tch::Device::Cpu)?;
    let dataset = policy.meta.provenance["dataset"]
        .as_str()
        .map(PathBuf::from)
        .ok_or_else(|| anyhow::anyhow!("{}: the checkpoint names no dataset (provenance.dataset)", dir.display()))?;
    let demos = equibench::demos::demos_of(scripted_demos::dataset::read(&dataset)?, cell.task)?;
    let d = equibench::diagnostics::etseed_chain::diagnose(&policy, &demos, cell.seed, args.windows)?;
    if args.json {
        println!("{}", serde_json::json!({"cell": cell.to_string(), "run": dir, "chain": d}));
    } else {
        print!("{cell} ({}): {}", dir.display(), equibench::diagnostics::etseed_chain::describe(&d));
    }
    Ok(())
}
