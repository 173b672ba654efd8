//! `bench table`: Tables 1 and 2, the budget, the claims, a run beside a reference set or
//! the appendix's losses, from a folder's saved results.

use super::*;
use equibench::report::{Filter, View};

#[derive(clap::Args, Debug, Clone)]
pub(crate) struct TableArgs {
    #[command(flatten)]
    results: ResultsArgs,
    /// md, csv or tex (Tables 1 and 2; the other views are Markdown).
    #[arg(long, default_value = "md")]
    format: Format,
    /// Put the paper's figures beside ours.
    #[arg(long)]
    paper: bool,
    /// Also write the success figure as <out>/success.png and <out>/success.svg.
    #[arg(long)]
    plot: bool,
    /// Print each trained method's budget instead (points × frames read, parameters,
    /// steps, training time per cell).
    #[arg(long, conflicts_with_all = ["paper", "plot", "claims", "beside", "appendix"])]
    budget: bool,
    /// Print the paper's claims C1–C7 instead, each as a difference between cells with
    /// its 95% bootstrap interval over seeds and episodes, and its verdict.
    #[arg(long, conflicts_with_all = ["paper", "plot", "beside", "appendix"])]
    claims: bool,
    /// Print the folder's cells beside this reference folder's, episode for episode (as `bench run` does after its tables).
    #[arg(long, value_name = "REFERENCE", conflicts_with_all = ["paper", "plot", "appendix"])]
    beside: Option<PathBuf>,
    /// Print the appendix experiment's losses from the folder's `bench appendix` CSV files.
    #[arg(long, conflicts_with_all = ["paper", "plot"])]
    appendix: bool,
    /// Read only these tasks' cells (comma-separated names as the cell folders spell them).
    #[arg(long, value_delimiter = ',')]
    tasks: Vec<String>,
    /// Read only these methods' cells (and `expert` / `still` when named).
    #[arg(long, value_delimiter = ',')]
    methods: Vec<String>,
    /// Read only cells of these demo counts (the expert's stand under every one).
    #[arg(long, value_delimiter = ',')]
    demos: Vec<usize>,
}

impl TableArgs {
    fn view(&self) -> View {
        match (&self.beside, self.budget, self.claims, self.appendix) {
            (Some(reference), ..) => View::Beside(reference.clone()),
            (_, true, ..) => View::Budget,
            (_, _, true, _) => View::Claims,
            (_, _, _, true) => View::Appendix,
            _ => View::Tables { paper: self.paper },
        }
    }
}

pub(crate) fn table_command(args: &TableArgs) -> Result<()> {
    let out = args.results.dir();
    let view = args.view();
    let filter = Filter { tasks: args.tasks.clone(), methods: args.methods.clone(), demos: args.demos.clone() };
    let flag = match view {
        View::Tables { .. } => None,
        View::Budget => Some("--budget"),
        View::Claims => Some("--claims"),
        View::Beside(_) => Some("--beside"),
        View::Appendix => Some("--appendix"),
    };
    if let Some(flag) = flag {
        anyhow::ensure!(args.format == Format::Markdown, "{flag} prints Markdown only: leave out --format");
    }
    if let (View::Tables { paper }, Format::Csv | Format::Tex) = (&view, args.format) {
        let summary = grid::summary_of(&out, &filter.cells(&out)?)?;
        let paper_table = paper.then(results::paper::PaperTable::load);
        print!("{}", results::table::render(&summary.rows, args.format, paper_table.as_ref(), Some(&summary.protocol)));
    } else {
        print!("{}", view.markdown(&out, &filter)?);
    }
    if args.plot {
        let written = grid::write_plot(&out, &grid::summary_of(&out, &filter.cells(&out)?)?.rows)?;
        eprintln!("wrote {}", written.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "));
    }
    Ok(())
}
