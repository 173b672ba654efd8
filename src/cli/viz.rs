//! `bench viz`: rollouts recorded for the rerun viewer.

use super::*;

#[derive(clap::Args, Debug, Clone)]
#[command(group(clap::ArgGroup::new("target").required(true).args(["out", "spawn"])))]
pub(crate) struct VizArgs {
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

#[cfg(not(feature = "viz"))]
pub(crate) const NO_VIZ: &str = "this bench was built without the `viz` feature (rerun); rebuild with default features";

/// `bench viz`: rollouts of a controller or a trained cell into a recording.
#[cfg(feature = "viz")]
pub(crate) fn viz_command(args: &VizArgs) -> Result<()> {
    use equibench::viz::{self, Actor, Target};
    let (task, setting, episodes) = (args.task, args.setting, args.episodes);
    let target = args.out.clone().map_or(Target::Spawn, Target::File);
    let seeds = equibench::eval::episode_seeds(args.cell.seed()?, episodes);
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
