//! `bench check`: the CI gate against a baseline summary.

use super::*;

#[derive(clap::Args, Debug, Clone)]
pub(crate) struct CheckArgs {
    #[command(flatten)]
    results: ResultsArgs,
    /// A summary CSV (`bench table --format csv`), e.g. results/baselines/ci.csv.
    #[arg(long)]
    baseline: PathBuf,
    /// Width of the tolerance in standard deviations of the Wilson interval (1.96: 95%).
    #[arg(long, default_value_t = results::check::DEFAULT_Z)]
    z: f64,
}

pub(crate) fn check_command(args: &CheckArgs) -> Result<()> {
    let (out, baseline, z) = (args.results.dir(), &args.baseline, args.z);
    if !(z.is_finite() && z > 0.0) {
        bail!("--z must be a positive number, not {z}");
    }
    let base = results::summary::read_csv(baseline).map_err(anyhow::Error::msg)?;
    let rows = grid::summary(&out)?.rows;
    // The expert is equivariant too (it plans from the true state in the task frame).
    let equivariant = |name: &str| match name.parse::<Driver>() {
        Ok(Driver::Trained(m)) => m.equivariant(),
        Ok(driver) => driver == Driver::EXPERT,
        Err(_) => false,
    };
    let report = results::check::check(&base, &rows, z, &equivariant);
    for r in &report.regressions {
        println!("REGRESSION {}", r.describe(z));
    }
    for m in &report.missing {
        println!("MISSING {m}: in {} but not in {}", baseline.display(), out.display());
    }
    if !report.ok() {
        bail!("{} of {} baseline cells regressed or are missing", base.len() - report.passed, base.len());
    }
    println!("ok: {} cells within tolerance of {}", report.passed, baseline.display());
    Ok(())
}
