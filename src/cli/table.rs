//! `bench table`: Tables 1 and 2 (or the budget) from a folder's cells.

use super::*;

#[derive(clap::Args, Debug, Clone)]
pub(crate) struct TableArgs {
    #[command(flatten)]
    results: ResultsArgs,
    /// md, csv or tex.
    #[arg(long, default_value = "md")]
    format: Format,
    /// Put the paper's figures beside ours.
    #[arg(long)]
    paper: bool,
    /// Also write the success figure as <out>/success.png and <out>/success.svg.
    #[arg(long)]
    plot: bool,
    /// Print each trained method's budget instead (points × frames read, parameters,
    /// steps, training time per cell; Markdown).
    #[arg(long, conflicts_with_all = ["paper", "plot"])]
    budget: bool,
}

pub(crate) fn table_command(args: &TableArgs) -> Result<()> {
    let out = args.results.dir();
    if args.budget {
        anyhow::ensure!(args.format == Format::Markdown, "--budget prints Markdown only: leave out --format");
        let rows = equibench::budget::budgets(&grid::read_cells(&out)?)?;
        anyhow::ensure!(!rows.is_empty(), "{}: no trained cell to take a budget of", out.display());
        print!("{}", equibench::budget::render(&rows));
        return Ok(());
    }
    let summary = grid::summary(&out)?;
    let paper_table = args.paper.then(results::paper::PaperTable::load);
    print!("{}", results::table::render(&summary.rows, args.format, paper_table.as_ref(), Some(&summary.protocol)));
    if args.plot {
        let written = grid::write_plot(&out, &summary.rows)?;
        eprintln!("wrote {}", written.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "));
    }
    Ok(())
}
