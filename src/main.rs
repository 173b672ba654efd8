//! `bench`: the one binary of equibench. Each subcommand is a thin layer over the
//! library crates; errors surface here, once, through `anyhow`.

mod cli;

use anyhow::Result;
use clap::{Parser, Subcommand};
use policy::device;
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "bench", version = cli::VERSION, about = "equibench: the ET-SEED simulation study in Rust")]
struct Cli {
    /// libtorch intra-op threads (1 is steady on small CPUs; see ARCHITECTURE.md).
    #[arg(long, global = true, default_value_t = 1, value_parser = cli::AtLeastOne)]
    threads: usize,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Report the build, the linked libtorch and the devices, and run a check on the chosen device.
    Env(cli::env::EnvArgs),
    /// Record expert demonstrations into a zarr dataset (DP3 layout) and print its path.
    Demos(cli::demos::DemosArgs),
    /// Train one cell's policy (task, method, size, demos, seed) on its T demos; resumes from its last checkpoint.
    Train(cli::train::TrainArgs),
    /// Roll out a scripted controller (expert, still) or a trained policy and print success, progress and geodesic distance per setting.
    Eval(cli::eval::EvalArgs),
    /// Record rollouts (scene, cloud, end effectors, executed and expert paths, predicted chunks, ET-SEED's denoising poses, progress) for the rerun viewer.
    Viz(cli::viz::VizArgs),
    /// Run a preset's grid (cells in parallel, resumable, shardable), write each cell's result and print both tables.
    Run(cli::run::RunArgs),
    /// Print Table 1 (success) and Table 2 (geodesic distance) from saved results, or their budget, the paper's claims with bootstrap intervals, a run beside a reference set, the appendix's losses.
    Table(cli::table::TableArgs),
    /// Write results/REPORT.md from results/REPORT.in.md and the committed cells (--check: only compare).
    Report(cli::report::ReportArgs),
    /// Exit non-zero, naming the cells, when saved success rates fall below a baseline CSV by more than a binomial tolerance.
    Check(cli::check::CheckArgs),
    /// The paper's appendix experiment: P1Net, P2Net and P3Net trained on the same clouds, and the Inv.+Eqv. and Pure Eqv. processes; loss curves as CSV and figures.
    Appendix(cli::appendix::AppendixArgs),
    /// A task's success threshold from its scripted controllers: calligraphy's criterion against the expert's own paths with smooth errors of known size (pass rates per error, and the thresholds that pass a share of the paths at the tolerated error); the garments' from the expert's and `still`'s episodes, and on the fold the expert's with its grasp and drop points off by errors of known length.
    Calibrate(cli::calibrate::CalibrateArgs),
    /// Throughput of the simulator (per task, and a fixed reference scene) and of each method's training and planning.
    Perf(cli::perf::PerfArgs),
    /// ET-SEED's SE(3) chain on a trained cell's own demos, teacher-forced: the training loss per k, the cloud anchor's error, and the last step's error from the forward process's H¹ and from the sampler's own.
    Chain(cli::chain::ChainArgs),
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
        return report(cli::run::run_command(&default_run(), cli.threads));
    };
    let result = match command {
        Command::Run(args) => cli::run::run_command(&args, cli.threads),
        Command::Table(args) => cli::table::table_command(&args),
        Command::Report(args) => cli::report::report_command(&args),
        Command::Check(args) => cli::check::check_command(&args),
        Command::Appendix(args) => cli::appendix::appendix_command(&args),
        Command::Env(args) => cli::env::env(args.device, cli.threads),
        Command::Perf(args) => cli::perf::perf_command(&args),
        Command::Chain(args) => cli::chain::chain_command(&args),
        Command::Calibrate(args) => cli::calibrate::calibrate_command(&args),
        Command::Demos(args) => cli::demos::demos_command(&args),
        #[cfg(feature = "viz")]
        Command::Viz(args) => cli::viz::viz_command(&args),
        #[cfg(not(feature = "viz"))]
        Command::Viz(_) => Err(anyhow::anyhow!(cli::viz::NO_VIZ)),
        Command::Train(args) => cli::train::train_command(&args),
        Command::Eval(args) => cli::eval::eval_command(&args),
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

/// What `bench` runs with no arguments: the default preset, as `bench run` would.
fn default_run() -> cli::run::RunArgs {
    match Cli::parse_from(["bench", "run"]).command {
        Some(Command::Run(args)) => args,
        _ => unreachable!("`bench run` parses as the run command"),
    }
}
