//! `bench report`: results/REPORT.md rendered from results/REPORT.in.md and the cells.

use super::*;
use equibench::report::{REPORT, SOURCE, render};

#[derive(clap::Args, Debug, Clone)]
pub(crate) struct ReportArgs {
    /// The report's source: Markdown with `{{bench table …}}` blocks and inline `{{success …}}`,
    /// `{{seeds …}}`, `{{distance …}}` and `{{diff …}}` numbers (see `equibench::report`).
    #[arg(long, default_value = SOURCE)]
    source: PathBuf,
    /// Where the report goes.
    #[arg(long, default_value = REPORT)]
    out: PathBuf,
    /// Write nothing; exit non-zero, naming the first line that differs, when the
    /// report on disk is not what the source and the cells render now.
    #[arg(long)]
    check: bool,
}

pub(crate) fn report_command(args: &ReportArgs) -> Result<()> {
    let source =
        std::fs::read_to_string(&args.source).map_err(|e| anyhow::anyhow!("{}: {e}", args.source.display()))?;
    let text = render(&source, &args.source.display().to_string())?;
    if args.check {
        let old = std::fs::read_to_string(&args.out).map_err(|e| anyhow::anyhow!("{}: {e}", args.out.display()))?;
        if old != text {
            let line = old
                .lines()
                .zip(text.lines())
                .position(|(a, b)| a != b)
                .unwrap_or(old.lines().count().min(text.lines().count()));
            bail!(
                "{} is not what `bench report` renders from {} and the cells now (first difference at line {}); run `bench report`",
                args.out.display(),
                args.source.display(),
                line + 1
            );
        }
        println!("{}: current", args.out.display());
        return Ok(());
    }
    results::write_atomic(&args.out, text.as_bytes()).map_err(|e| anyhow::anyhow!("{}: {e}", args.out.display()))?;
    println!("wrote {} ({} lines)", args.out.display(), text.lines().count());
    Ok(())
}
