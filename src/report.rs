//! `results/REPORT.md` from its source, `results/REPORT.in.md`, and the committed cells.
//!
//! The source is Markdown written by hand, with two kinds of directive:
//! - a line that is exactly `{{bench table --out DIR [--paper | --budget | --claims |
//!   --beside REF | --appendix]}}` becomes what that command prints, between a marker
//!   line naming the command and an end marker;
//! - inline, `{{success S CELLS}}` (the mean success in setting `S`, e.g. "81.5%"),
//!   `{{seeds S CELLS}}` (each seed's, "81 and 82%"), `{{distance S CELLS}}` (the mean
//!   geodesic distance, "0.205"), `{{progress S CELLS}}` (the median of the task's
//!   progress over every episode of every seed, "0.54"), `{{slipped S CELLS}}` (the
//!   mean share of episodes in which a grip let go uncommanded, "46.0%") and `{{diff S
//!   CELLS CELLS}}` (a difference in success with its 95% bootstrap interval, "+11.5
//!   points [+3.0, +20.5]"), where `CELLS` is
//!   `[FOLDER:]task/method/n<demos>`, every seed of that cell in `results/FOLDER`
//!   (default `results/reference/small`).
//!
//! So a finding quotes its numbers from the cells, and a test that compares REPORT.md
//! with what `bench report` renders fails as soon as a cell changes under a finding.

use crate::grid;
use anyhow::{Context, Result, bail, ensure};
use results::cell::CellResult;
use results::stats::{bootstrap_difference, mean, median};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// The report's source and the report, relative to the repository's root.
pub const SOURCE: &str = "results/REPORT.in.md";
pub const REPORT: &str = "results/REPORT.md";

/// Where an unprefixed `CELLS` reference looks.
const DEFAULT_FOLDER: &str = "results/reference/small";

const END: &str = "<!-- end of generated block -->";

/// What `bench table` prints in Markdown: one view of a results folder.
#[derive(Debug, Clone, PartialEq)]
pub enum View {
    /// Tables 1 and 2, with the paper's figures beside ours when `paper`.
    Tables { paper: bool },
    /// Each trained method's budget.
    Budget,
    /// The paper's claims with their bootstrap intervals.
    Claims,
    /// The folder's cells beside a reference folder's, episode for episode.
    Beside(PathBuf),
    /// The appendix experiment's losses, from `bench appendix`'s CSV files in the folder.
    Appendix,
}

/// Which of a folder's cells a view reads (`bench table --tasks/--methods/--demos`); an
/// empty list keeps all. The expert (demos 0) stands under every demo count, so a demo
/// filter keeps it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Filter {
    pub tasks: Vec<String>,
    pub methods: Vec<String>,
    pub demos: Vec<usize>,
}

impl Filter {
    fn keeps(&self, c: &CellResult) -> bool {
        let k = &c.key;
        (self.tasks.is_empty() || self.tasks.contains(&k.task))
            && (self.methods.is_empty() || self.methods.contains(&k.method))
            && (self.demos.is_empty() || k.demos == 0 || self.demos.contains(&k.demos))
    }

    /// The cells of `out` this filter keeps; none kept is an error naming the folder.
    pub fn cells(&self, out: &Path) -> Result<Vec<CellResult>> {
        let all = grid::read_cells(out)?;
        let kept: Vec<CellResult> = all.into_iter().filter(|c| self.keeps(c)).collect();
        ensure!(!kept.is_empty(), "{}: no cell results of those tasks, methods and demo counts", out.display());
        Ok(kept)
    }
}

impl View {
    /// The Markdown `bench table --out <out>` prints for this view of the cells `filter` keeps.
    pub fn markdown(&self, out: &Path, filter: &Filter) -> Result<String> {
        Ok(match self {
            Self::Tables { paper } => {
                let summary = grid::summary_of(out, &filter.cells(out)?)?;
                let paper = paper.then(results::paper::PaperTable::load);
                results::table::render(
                    &summary.rows,
                    results::table::Format::Markdown,
                    paper.as_ref(),
                    Some(&summary.protocol),
                )
            }
            Self::Budget => {
                let rows = crate::budget::budgets(&filter.cells(out)?)?;
                ensure!(!rows.is_empty(), "{}: no trained cell to take a budget of", out.display());
                crate::budget::render(&rows)
            }
            Self::Claims => {
                let rows = results::claims::claims(&filter.cells(out)?);
                ensure!(!rows.is_empty(), "{}: no cells that a claim compares", out.display());
                results::claims::render(&rows)
            }
            Self::Beside(reference) => {
                let report = results::reference::compare(&filter.cells(out)?, &grid::read_cells(reference)?);
                results::reference::render(&report, &reference.display().to_string())
            }
            Self::Appendix => appendix(out)?,
        })
    }

    /// Reads the flags of a `bench table` directive: the folder, the view, the filter.
    fn parse(args: &[&str]) -> Result<(PathBuf, Self, Filter)> {
        let (mut out, mut view, mut filter) = (None, None, Filter::default());
        let list = |v: Option<&&str>, flag: &str| -> Result<Vec<String>> {
            Ok(v.with_context(|| format!("{flag} needs a comma-separated list"))?
                .split(',')
                .map(String::from)
                .collect())
        };
        let mut set = |v: View| -> Result<()> {
            ensure!(view.is_none(), "more than one view flag");
            view = Some(v);
            Ok(())
        };
        let mut it = args.iter();
        while let Some(&a) = it.next() {
            match a {
                "--out" => out = Some(PathBuf::from(it.next().context("--out needs a folder")?)),
                "--paper" => set(View::Tables { paper: true })?,
                "--budget" => set(View::Budget)?,
                "--claims" => set(View::Claims)?,
                "--appendix" => set(View::Appendix)?,
                "--beside" => set(View::Beside(PathBuf::from(it.next().context("--beside needs a folder")?)))?,
                "--tasks" => filter.tasks = list(it.next(), a)?,
                "--methods" => filter.methods = list(it.next(), a)?,
                "--demos" => {
                    filter.demos = list(it.next(), a)?
                        .iter()
                        .map(|d| d.parse().with_context(|| format!("--demos: '{d}' is not a count")))
                        .collect::<Result<_>>()?
                }
                other => bail!(
                    "unknown flag '{other}' (known: --out, --paper, --budget, --claims, --beside, --appendix, --tasks, --methods, --demos)"
                ),
            }
        }
        Ok((out.context("--out is required")?, view.unwrap_or(View::Tables { paper: false }), filter))
    }
}

/// The epochs the appendix table shows (those the files hold).
const APPENDIX_EPOCHS: [usize; 5] = [1, 3, 6, 10, 20];

/// `bench appendix`'s two CSV files (`epoch,<net>…`) as one table: single-step training
/// losses, then the multi-step processes' final losses.
fn appendix(dir: &Path) -> Result<String> {
    let read = |name: &str| -> Result<(Vec<String>, Vec<Vec<f64>>)> {
        let path = dir.join(name);
        let text = std::fs::read_to_string(&path).with_context(|| path.display().to_string())?;
        let mut lines = text.lines();
        let head: Vec<String> =
            lines.next().context(format!("{}: empty", path.display()))?.split(',').skip(1).map(String::from).collect();
        let rows = lines
            .enumerate()
            .map(|(i, l)| {
                l.split(',')
                    .skip(1)
                    .map(|v| {
                        v.parse::<f64>()
                            .with_context(|| format!("{} line {}: '{v}' is not a number", path.display(), i + 2))
                    })
                    .collect::<Result<Vec<_>>>()
            })
            .collect::<Result<Vec<_>>>()?;
        ensure!(
            rows.iter().all(|r| r.len() == head.len()),
            "{}: a row's length differs from the header's",
            path.display()
        );
        Ok((head, rows))
    };
    let (single, multi) = (read("single_step.csv")?, read("multi_step.csv")?);
    let title = |n: &str| {
        match n {
            "p1net" => "P1Net",
            "p2net" => "P2Net",
            "p3net" => "P3Net",
            "inv_eqv" => "Inv.+Eqv.",
            "pure_eqv" => "Pure Eqv.",
            other => other,
        }
        .to_string()
    };
    let names: Vec<String> =
        single.0.iter().map(|n| title(n)).chain([String::new()]).chain(multi.0.iter().map(|n| title(n))).collect();
    let mut out = format!("| epoch | {} |\n|---|{}\n", names.join(" | "), "---|".repeat(names.len()));
    let num = |v: f64| if v != 0.0 && v.abs() < 0.01 { format!("{v:.1e}") } else { format!("{v:.3}") };
    for e in APPENDIX_EPOCHS.into_iter().filter(|&e| e <= single.1.len() && e <= multi.1.len()) {
        let cells: Vec<String> = single.1[e - 1]
            .iter()
            .map(|&v| num(v))
            .chain([String::new()])
            .chain(multi.1[e - 1].iter().map(|&v| num(v)))
            .collect();
        out += &format!("| {e} | {} |\n", cells.join(" | "));
    }
    Ok(out)
}

/// The cells of the folders a report reads, each read once.
#[derive(Default)]
struct Cells(HashMap<PathBuf, Vec<CellResult>>);

/// One reference's values in one setting, seed by seed (`[seed][episode]`).
#[derive(Default)]
struct SeedValues {
    /// Success as 100 or 0 (percentage points).
    success: Vec<Vec<f64>>,
    geodesic: Vec<Vec<f64>>,
    /// The task's progress measure in [0, 1].
    progress: Vec<Vec<f64>>,
    /// Whether a grip let go without a command, as 100 or 0.
    slipped: Vec<Vec<f64>>,
}

impl Cells {
    /// The per-seed values of `reference` (`[FOLDER:]task/method/n<demos>`) in `setting`,
    /// seeds in ascending order.
    fn get(&mut self, reference: &str, setting: &str) -> Result<SeedValues> {
        let (folder, cell) = match reference.split_once(':') {
            Some((f, c)) => (PathBuf::from("results").join(f), c),
            None => (PathBuf::from(DEFAULT_FOLDER), reference),
        };
        let parts: Vec<&str> = cell.split('/').collect();
        let [task, method, demos] = parts[..] else { bail!("'{reference}' is not [FOLDER:]task/method/n<demos>") };
        let demos: usize = demos
            .strip_prefix('n')
            .and_then(|d| d.parse().ok())
            .with_context(|| format!("'{reference}': '{demos}' is not n<demos>"))?;
        if !self.0.contains_key(&folder) {
            let cells = grid::read_cells(&folder)?;
            self.0.insert(folder.clone(), cells);
        }
        let mut found: Vec<&CellResult> = self.0[&folder]
            .iter()
            .filter(|c| c.key.task == task && c.key.method == method && c.key.demos == demos)
            .collect();
        found.sort_by_key(|c| c.key.seed);
        ensure!(!found.is_empty(), "'{reference}': no such cell in {}", folder.display());
        let mut v = SeedValues::default();
        for c in found {
            let s = c
                .setting(setting)
                .with_context(|| format!("'{reference}' seed {}: no {setting} rollouts", c.key.seed))?;
            let (success, geodesic) = s.episode_values();
            v.success.push(success);
            v.geodesic.push(geodesic);
            v.progress.push(s.rollouts.iter().map(|r| r.progress).collect());
            v.slipped.push(s.rollouts.iter().map(|r| if r.slips > 0 { 100.0 } else { 0.0 }).collect());
        }
        Ok(v)
    }
}

/// One inline directive's text.
fn inline(words: &[&str], cells: &mut Cells) -> Result<String> {
    let seed_means = |v: &[Vec<f64>]| v.iter().map(|s| mean(s)).collect::<Vec<_>>();
    match words {
        ["success", setting, c] => Ok(format!("{:.1}%", mean(&seed_means(&cells.get(c, setting)?.success)))),
        ["seeds", setting, c] => {
            let v: Vec<String> =
                seed_means(&cells.get(c, setting)?.success).iter().map(|x| format!("{x:.0}")).collect();
            Ok(match v.split_last() {
                Some((last, [])) => format!("{last}%"),
                Some((last, rest)) => format!("{} and {last}%", rest.join(", ")),
                None => unreachable!("a cell has a seed"),
            })
        }
        ["distance", setting, c] => Ok(format!("{:.3}", mean(&seed_means(&cells.get(c, setting)?.geodesic)))),
        // The median over every episode of every seed: where a typical episode stopped.
        ["progress", setting, c] => Ok(format!("{:.2}", median(&cells.get(c, setting)?.progress.concat()))),
        ["slipped", setting, c] => Ok(format!("{:.1}%", mean(&seed_means(&cells.get(c, setting)?.slipped)))),
        ["diff", setting, a, b] => {
            let (va, vb) = (cells.get(a, setting)?.success, cells.get(b, setting)?.success);
            let i = bootstrap_difference(&va, &vb, a == b, results::claims::REPS, 0.95, results::claims::SEED);
            let f = |x: f64| format!("{x:+.1}").replace('-', "−");
            Ok(format!("{} points [{}, {}]", f(i.estimate), f(i.lo), f(i.hi)))
        }
        _ => bail!(
            "'{{{{{}}}}}' is not one of success|seeds|distance|progress|slipped SETTING CELLS, diff SETTING CELLS CELLS",
            words.join(" ")
        ),
    }
}

/// Renders the report's `source` text, read from the file `name` (see the module's
/// doc); paths in it are relative to the working directory, the repository's root.
pub fn render(source: &str, name: &str) -> Result<String> {
    let mut cells = Cells::default();
    let mut out = format!(
        "<!-- Generated by `bench report` from {name} and the cells it names: edit that file, then run `bench report`. -->\n"
    );
    for (n, line) in source.lines().enumerate() {
        let at = || format!("{name} line {}", n + 1);
        let trimmed = line.trim();
        if let Some(cmd) = trimmed.strip_prefix("{{bench table ").and_then(|s| s.strip_suffix("}}")) {
            let args: Vec<&str> = cmd.split_whitespace().collect();
            let (folder, view, filter) =
                View::parse(&args).with_context(|| format!("{}: `bench table {cmd}`", at()))?;
            let text = view.markdown(&folder, &filter).with_context(|| format!("{}: `bench table {cmd}`", at()))?;
            out += &format!(
                "<!-- generated by: bench table {cmd} -->\n{text}{}{END}\n",
                if text.ends_with('\n') { "" } else { "\n" }
            );
            continue;
        }
        let mut rest = line;
        while let Some(start) = rest.find("{{") {
            let end = rest[start..].find("}}").with_context(|| format!("{}: '{{{{' without '}}}}'", at()))? + start;
            out += &rest[..start];
            let words: Vec<&str> = rest[start + 2..end].split_whitespace().collect();
            out += &inline(&words, &mut cells).with_context(at)?;
            rest = &rest[end + 2..];
        }
        out += rest;
        out.push('\n');
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn directives_parse_and_bad_ones_are_named() {
        assert_eq!(
            View::parse(&["--out", "x", "--claims"]).unwrap(),
            (PathBuf::from("x"), View::Claims, Filter::default())
        );
        let (_, _, f) = View::parse(&["--out", "x", "--tasks", "open_door,calligraphy", "--demos", "25,50"]).unwrap();
        assert_eq!(
            f,
            Filter { tasks: vec!["open_door".into(), "calligraphy".into()], methods: vec![], demos: vec![25, 50] }
        );
        let e = View::parse(&["--out", "x", "--demos", "2x"]).unwrap_err();
        assert!(format!("{e:#}").contains("'2x' is not a count"), "{e:#}");
        assert_eq!(View::parse(&["--out", "x"]).unwrap().1, View::Tables { paper: false });
        assert_eq!(View::parse(&["--out", "x", "--beside", "y"]).unwrap().1, View::Beside("y".into()));
        let e = View::parse(&["--out", "x", "--budget", "--claims"]).unwrap_err().to_string();
        assert!(e.contains("more than one view"), "{e}");
        let e = View::parse(&["--paper"]).unwrap_err().to_string();
        assert!(e.contains("--out is required"), "{e}");
        let e = View::parse(&["--out", "x", "--plot"]).unwrap_err().to_string();
        assert!(e.contains("'--plot'"), "{e}");
        let e = render("a {{mean T open_door/dp3/n25}} b", SOURCE).unwrap_err();
        assert!(format!("{e:#}").contains("line 1") && format!("{e:#}").contains("mean T"), "{e:#}");
        let e = render("a {{success T open_door/dp3}} b", SOURCE).unwrap_err();
        assert!(format!("{e:#}").contains("is not [FOLDER:]task/method/n<demos>"), "{e:#}");
        // The median of 50 episodes' progress, as the calligraphy table quoted it by hand.
        let progress = render("{{progress T dev/calligraphy_steps/dp3_12000:calligraphy/dp3/n25}}", SOURCE).unwrap();
        assert_eq!(progress.lines().nth(1), Some("0.54"));
        // 23 of 50 episodes in which a grip slipped.
        let slipped = render("{{slipped T dev/fling_steps/dp3_6000:fling_garment/dp3/n25}}", SOURCE).unwrap();
        assert_eq!(slipped.lines().nth(1), Some("46.0%"));
        let e = render("a {{progress T open_door/dp3}} b", SOURCE).unwrap_err();
        assert!(format!("{e:#}").contains("is not [FOLDER:]task/method/n<demos>"), "{e:#}");
        let e = render("text {{ without an end", SOURCE).unwrap_err();
        assert!(format!("{e:#}").contains("without"), "{e:#}");
        // Plain Markdown passes through, after the header.
        assert_eq!(
            render("# Title\n\nSome *text*.", SOURCE).unwrap().lines().skip(1).collect::<Vec<_>>(),
            ["# Title", "", "Some *text*."]
        );
    }
}
