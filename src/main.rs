//! `bench`: the one binary of equibench. Each subcommand is a thin layer over the
//! library crates; errors surface here, once, through `anyhow`.

use anyhow::Result;
use clap::{Parser, Subcommand};
use policy::device::{self, DeviceChoice};
use std::process::ExitCode;
use std::time::Instant;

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
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    device::set_threads(cli.threads);
    // Until the benchmark grid exists, the main job is the environment report.
    let result = match cli.command.unwrap_or(Command::Env { device: DeviceChoice::Cpu }) {
        Command::Env { device } => env(device, cli.threads),
    };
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
    println!("device {choice}: ok (256×256 matmul {:.2} ms, max deviation from the CPU {err:.1e})", elapsed.as_secs_f64() * 1e3);
    Ok(())
}
