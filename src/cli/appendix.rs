//! `bench appendix`: the paper's appendix experiment.

use super::*;

#[derive(clap::Args, Debug, Clone)]
pub(crate) struct AppendixArgs {
    /// Training epochs of every net.
    #[arg(long, default_value_t = 20, value_parser = AtLeastOne)]
    epochs: usize,
    /// Training clouds (random rotations of one shape).
    #[arg(long, default_value_t = 64, value_parser = AtLeastOne)]
    samples: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Where the CSV files and figures go.
    #[arg(long, default_value = "results/out/appendix")]
    out: PathBuf,
}

/// `bench appendix`: both experiments, their CSV files and figures, and the last epoch's losses.
pub(crate) fn appendix_command(args: &AppendixArgs) -> Result<()> {
    use policy::appendix::{AppendixConfig, multi_step, single_step};
    let (epochs, out) = (args.epochs, &args.out);
    let cfg = AppendixConfig { epochs, samples: args.samples, seed: args.seed, ..Default::default() };
    std::fs::create_dir_all(out).map_err(|e| anyhow::anyhow!("{}: {e}", out.display()))?;
    let start = Instant::now();
    let experiments = [
        ("single_step", "Single step: training loss", single_step(&cfg)),
        ("multi_step", "Multi step: final loss", multi_step(&cfg)),
    ];
    for (name, title, curves) in &experiments {
        let figure = results::plot::Curves { title, names: &curves.names, values: &curves.values };
        for (file, bytes) in [
            (format!("{name}.csv"), curves.to_csv().into_bytes()),
            (format!("{name}.svg"), figure.svg().into_bytes()),
            (format!("{name}.png"), figure.png()),
        ] {
            let path = out.join(file);
            results::write_atomic(&path, &bytes).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        }
        let last = curves.values.last().expect("at least one epoch");
        let first = &curves.values[0];
        let cells: Vec<String> =
            curves.names.iter().zip(first.iter().zip(last)).map(|(n, (a, b))| format!("{n} {a:.4} → {b:.4}")).collect();
        println!("{name} (epoch 1 → {epochs}): {}", cells.join(", "));
    }
    eprintln!(
        "wrote {}/{{single_step,multi_step}}.{{csv,svg,png}} in {:.1} s",
        out.display(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}
