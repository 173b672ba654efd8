//! `bench perf`: throughput of the simulator and of each method.

use super::*;

#[derive(clap::Args, Debug, Clone)]
pub(crate) struct PerfArgs {
    #[arg(long, value_delimiter = ',', help = tasks_help("Tasks to time (all by default)"))]
    task: Vec<TaskName>,
    /// Expert episodes timed per task.
    #[arg(long, default_value_t = 5, value_parser = AtLeastOne)]
    episodes: usize,
    /// One JSON object per line.
    #[arg(long)]
    json: bool,
    /// What to time: sim (tasks, cloth, reference scene), policy (training and planning of each method at its sizes), or all.
    #[arg(long, default_value = "all")]
    only: PerfPart,
    /// Time only these methods' networks (all by default).
    #[arg(long, value_delimiter = ',')]
    method: Vec<Method>,
    /// Time only these sizes, small, medium or paper (all by default; ET-SEED's paper network takes over 20 min on a 2-core CPU).
    #[arg(long, value_delimiter = ',')]
    size: Vec<Size>,
    /// Where the policy runs: cpu, or cuda.
    #[arg(long, default_value = "cpu")]
    device: DeviceChoice,
}

/// `bench perf --only`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum PerfPart {
    Sim,
    Policy,
    All,
}

pub(crate) fn perf_command(args: &PerfArgs) -> Result<()> {
    if args.only != PerfPart::Sim {
        equibench::perf::run_policy(args.device.resolve()?, &args.method, &args.size, args.json)?;
    }
    if args.only == PerfPart::Policy {
        return Ok(());
    }
    let tasks: Vec<TaskName> = if args.task.is_empty() { TaskName::all().collect() } else { args.task.clone() };
    equibench::perf::run(&tasks, args.episodes, args.json)
}
