//! `bench`: the one binary of equibench. Each subcommand is a thin layer over the
//! library crates; errors surface here, once, through `anyhow`.

mod eval;
mod perf;

use anyhow::{Result, bail};
use clap::{Parser, Subcommand};
use policy::device::{self, DeviceChoice};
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
    },
    /// Roll out a controller and print success and progress per setting.
    Eval {
        /// Task names, comma-separated (rotate_triangle, open_bottle_cap, open_door, calligraphy, fold_garment, fling_garment).
        #[arg(long, value_delimiter = ',', required = true)]
        task: Vec<String>,
        /// expert (the scripted upper bound) or still (holds its pose).
        #[arg(long)]
        method: String,
        /// T, NP or both.
        #[arg(long, default_value = "both")]
        setting: SettingChoice,
        /// Episodes per setting.
        #[arg(long, default_value_t = 100)]
        episodes: usize,
        /// Base seed of the evaluation episodes (disjoint from every demo seed).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// One JSON object per line per (task, method, setting).
        #[arg(long)]
        json: bool,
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
    },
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

fn main() -> ExitCode {
    let cli = Cli::parse();
    device::set_threads(cli.threads);
    let Some(command) = cli.command else {
        return report(main_job(cli.threads));
    };
    let result = match command {
        Command::Env { device } => env(device, cli.threads),
        Command::Perf { task, episodes, json } => perf_command(task, episodes, json),
        Command::Demos { task, setting, count, seed, out } => demos_command(task, setting, count, seed, &out),
        Command::Eval { task, method, setting, episodes, seed, json } => {
            eval_command(&task, &method, setting, episodes, seed, json)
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

/// What `bench` runs with no arguments, until the benchmark grid exists: the
/// environment report, then the bounds of the tables to come — the scripted
/// expert and `still` on every task, 50 episodes per setting.
fn main_job(threads: usize) -> Result<()> {
    env(DeviceChoice::Cpu, threads)?;
    println!();
    let all: Vec<String> = tasks::TASKS.iter().map(|t| t.to_string()).collect();
    for method in eval::METHODS {
        eval_command(&all, method, SettingChoice::Both, 50, 0, false)?;
    }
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
    if !json {
        println!(
            "{:<18} {:<8} {:<3} {:>8} {:>8} {:>9} {:>8}",
            "task", "method", "set", "episodes", "success", "progress", "simfail"
        );
    }
    for task in tasks {
        for s in setting.settings() {
            let row = eval::evaluate(task, method, s, episodes, seed)?;
            if json {
                println!("{}", row.to_json(seed));
            } else {
                println!(
                    "{:<18} {:<8} {:<3} {:>8} {:>7.1}% {:>9.3} {:>8}",
                    row.task,
                    row.method,
                    s,
                    episodes,
                    100.0 * row.success_rate(),
                    row.progress_mean(),
                    row.sim_failures().len()
                );
                for (i, e) in row.sim_failures() {
                    eprintln!("  simulator failure in episode {i}: {e}");
                }
            }
        }
    }
    Ok(())
}

fn demos_command(task: String, setting: Setting, count: usize, seed: u64, out: &std::path::Path) -> Result<()> {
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
    Ok(())
}

fn perf_command(mut tasks: Vec<String>, episodes: usize, json: bool) -> Result<()> {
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
