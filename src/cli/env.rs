//! `bench env`: what was built and linked, and a check of the chosen device.

use super::*;

#[derive(clap::Args, Debug, Clone)]
pub(crate) struct EnvArgs {
    /// Where to run the check: cpu, or cuda (needs `scripts/setup --cuda` and a GPU).
    #[arg(long, default_value = "cpu")]
    pub(crate) device: DeviceChoice,
}

/// Prints what was built and linked, then multiplies two matrices on `choice`
/// and checks the product against the CPU's, so a device that is listed but
/// unusable fails here.
pub(crate) fn env(choice: DeviceChoice, threads: usize) -> Result<()> {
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
