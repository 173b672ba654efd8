//! `bench demos`: expert demonstrations into a dataset, its recording and its grasps.

use super::*;

#[derive(clap::Args, Debug, Clone)]
pub(crate) struct DemosArgs {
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
    /// leave-one-out by the other demos' mean and by the nearest first cloud, and on the
    /// fling by the topmost point of each arm's shoulder seam in the demo's own cloud.
    #[arg(long)]
    grasps: bool,
    /// Points of each first cloud that --grasps compares (its first, as the policies read them).
    #[arg(long, default_value_t = 128, requires = "grasps", value_parser = AtLeastOne)]
    grasp_points: usize,
}

pub(crate) fn demos_command(args: &DemosArgs) -> Result<()> {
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
        // The fling marks its grasps, the shoulder seams, by colour.
        let marks = (cfg.task.base() == tasks::fling_garment::NAME).then_some(&tasks::fling_garment::SEAM_COLOURS[..]);
        println!("{}", equibench::diagnostics::first_grasps::grasp_report(&demos, args.grasp_points, marks)?);
    }
    if let Some(file) = &args.viz {
        record_demos(cfg.task, cfg.setting, &path, file)?;
    }
    Ok(())
}

/// `bench demos --viz`: the dataset's episodes, by their recorded seeds.
#[cfg(feature = "viz")]
pub(crate) fn record_demos(
    task: TaskName,
    setting: Setting,
    dataset: &std::path::Path,
    file: &std::path::Path,
) -> Result<()> {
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
pub(crate) fn record_demos(_: TaskName, _: Setting, _: &std::path::Path, _: &std::path::Path) -> Result<()> {
    bail!(NO_VIZ)
}
