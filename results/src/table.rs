//! The paper's two tables from summary rows: tasks in blocks of three (the paper's
//! order), each task split into T and NP and each setting into demo counts, a row per
//! method. Rendered as Markdown, LaTeX (booktabs, the paper's layout) or CSV.

use crate::cell::SETTINGS;
use crate::paper::{Metric, PaperTable, PaperValue};
use crate::summary::{SummaryRow, to_csv};

/// The paper's task order (its Tables 1 and 2 read in two blocks of three).
pub const TASK_ORDER: &[&str] = &[
    "open_bottle_cap",
    "open_door",
    "rotate_triangle",
    "calligraphy",
    "fold_garment",
    "fling_garment",
    #[cfg(feature = "example")]
    "example_reach",
];

/// Row order: the baselines, ET-SEED and its ablations, then the scripted bounds
/// (`still`, the lower, and the expert, the upper) last.
pub const METHOD_ORDER: &[&str] = &[
    "dp3",
    "dp3_aug",
    "dp3_canon",
    "equibot",
    "equibot_etseed_inputs",
    "etseed_world",
    "etseed_cloud",
    "etseed",
    "etseed_no_se3",
    "etseed_no_se3_world",
    "etseed_no_eqvdiff",
    #[cfg(feature = "example")]
    "example_mlp",
    "still",
    "expert",
];

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Markdown,
    Csv,
    Tex,
}

impl std::str::FromStr for Format {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "md" => Ok(Self::Markdown),
            "csv" => Ok(Self::Csv),
            "tex" => Ok(Self::Tex),
            other => Err(format!("unknown format '{other}' (known: md, csv, tex)")),
        }
    }
}

/// A task's own name and its start: `open_door@object` → (`open_door`, `Some("object")`).
pub fn task_and_start(task: &str) -> (&str, Option<&str>) {
    match task.split_once('@') {
        Some((base, start)) => (base, Some(start)),
        None => (task, None),
    }
}

/// `open_door` → "Open Door"; a start other than the task's own is named after it:
/// `open_door@object` → "Open Door (object start)".
pub fn task_title(task: &str) -> String {
    let (base, start) = task_and_start(task);
    let title = base.split('_').map(|w| w[..1].to_uppercase() + &w[1..]).collect::<Vec<_>>().join(" ");
    match start {
        Some(s) => format!("{title} ({s} start)"),
        None => title,
    }
}

/// Where a task (at either start) stands in the paper's order: its own name's place,
/// its object start after it.
pub fn task_position(task: &str) -> (usize, Option<&str>) {
    let (base, start) = task_and_start(task);
    (TASK_ORDER.iter().position(|k| *k == base).unwrap_or(TASK_ORDER.len()), start)
}

pub fn method_title(method: &str) -> String {
    match method {
        "dp3" => "DP3".into(),
        "dp3_aug" => "DP3+Aug".into(),
        "dp3_canon" => "DP3 (EE frame)".into(),
        "equibot" => "EquiBot".into(),
        "equibot_etseed_inputs" => "EquiBot, ET-SEED's inputs".into(),
        "etseed_world" => "ET-SEED".into(),
        "etseed_cloud" => "ET-SEED, cloud anchor".into(),
        "etseed" => "ET-SEED (EE frame)".into(),
        "etseed_no_se3" => "ET-SEED w/o SE(3)".into(),
        "etseed_no_se3_world" => "ET-SEED w/o SE(3), world inputs".into(),
        "etseed_no_eqvdiff" => "ET-SEED w/o EqvDiff".into(),
        #[cfg(feature = "example")]
        "example_mlp" => "Example MLP".into(),
        "still" => "Still".into(),
        "expert" => "Expert".into(),
        other => other.into(),
    }
}

/// The paper's method a row of ours reproduces: ET-SEED for every ET-SEED.
pub fn paper_method(method: &str) -> &str {
    match method {
        "etseed_world" | "etseed_cloud" => "etseed",
        other => other,
    }
}

fn order<'a>(names: impl Iterator<Item = &'a str>, known: &[&str]) -> Vec<String> {
    let mut v: Vec<String> = names.map(str::to_string).collect();
    v.sort_by_key(|n| (known.iter().position(|k| k == n).unwrap_or(known.len()), n.clone()));
    v.dedup();
    v
}

/// The tables' axes, from the rows: tasks, methods and demo counts that occur.
struct Layout {
    tasks: Vec<String>,
    methods: Vec<String>,
    /// The settings the rows hold, in [`SETTINGS`] order.
    settings: Vec<&'static str>,
    demos: Vec<usize>,
}

impl Layout {
    fn of(rows: &[SummaryRow]) -> Self {
        let mut demos: Vec<usize> = rows.iter().map(|r| r.demos).filter(|&d| d > 0).collect();
        demos.sort();
        demos.dedup();
        if demos.is_empty() {
            demos.push(0); // only the expert: one column per setting
        }
        Self {
            tasks: {
                let mut t: Vec<String> = rows.iter().map(|r| r.task.clone()).collect();
                t.sort_by(|a, b| (task_position(a), a).cmp(&(task_position(b), b)));
                t.dedup();
                t
            },
            methods: order(rows.iter().map(|r| r.method.as_str()), METHOD_ORDER),
            settings: SETTINGS.into_iter().filter(|s| rows.iter().any(|r| r.setting == *s)).collect(),
            demos,
        }
    }
}

/// What marks a table cell some of whose episodes the simulator's watchdog ended.
const FAILURE_MARK: &str = "†";

/// What one table cell shows: ours (marked when the simulator failed in some of its
/// episodes), and the paper's beside it when asked.
fn cell_text(
    rows: &[SummaryRow],
    paper: Option<&PaperTable>,
    metric: Metric,
    (task, method, setting, demos): (&str, &str, &str, usize),
    pm: &str,
) -> String {
    // The expert trains on nothing: its one row (demos 0) stands under every demo count.
    let ours = rows.iter().find(|r| {
        r.task == task && r.method == method && r.setting == setting && (r.demos == demos || r.method == "expert")
    });
    let num = |mean: f64, std: f64, seeds: usize| match metric {
        Metric::Success if seeds > 1 => format!("{mean:.1}{pm}{std:.1}"),
        Metric::Success => format!("{mean:.1}"),
        Metric::Geodesic if seeds > 1 => format!("{mean:.3}{pm}{std:.3}"),
        Metric::Geodesic => format!("{mean:.3}"),
    };
    let mut s = match ours {
        Some(r) if metric == Metric::Success => num(r.success_mean, r.success_std, r.seeds),
        Some(r) => num(r.geodesic_mean, r.geodesic_std, r.seeds),
        None => "–".into(),
    };
    if ours.is_some_and(|r| r.sim_failures > 0) {
        s += FAILURE_MARK;
    }
    // The paper ran each task from one start: its figure stands beside both of ours.
    if let Some(p) = paper.and_then(|p| p.get(metric, task_and_start(task).0, paper_method(method), setting, demos)) {
        let PaperValue { mean, std } = p;
        s += &match std {
            Some(sd) => format!(" ({mean}{pm}{sd})"),
            None => format!(" ({mean})"),
        };
    }
    s
}

fn caption(metric: Metric, paper: bool, protocol: Option<&str>) -> String {
    let what = match metric {
        Metric::Success => "Table 1: success rate (%, ↑), mean ± std over seeds",
        Metric::Geodesic => "Table 2: SE(3) geodesic distance to the expert's trajectory (↓), mean ± std over seeds",
    };
    let what = match protocol {
        Some(p) => format!("{what}, {p}"),
        None => what.to_owned(),
    };
    if paper { format!("{what}; the paper's figure in parentheses") } else { what }
}

/// The note under a table that names every marked cell: `None` when no cell is marked.
fn failure_note(rows: &[SummaryRow]) -> Option<String> {
    let marked: Vec<String> = rows
        .iter()
        .filter(|r| r.sim_failures > 0)
        .map(|r| format!("{} ({} of {} episodes)", r.label(), r.sim_failures, r.total_rollouts()))
        .collect();
    (!marked.is_empty()).then(|| format!("{FAILURE_MARK} simulator failures: {}", marked.join("; ")))
}

/// Both tables (or, for CSV, the summary rows, with the paper's figures as three
/// more columns when `paper` is given); their captions name `protocol`, the seeds
/// they come from (`crate::protocol::Protocol::describe`).
pub fn render(rows: &[SummaryRow], format: Format, paper: Option<&PaperTable>, protocol: Option<&str>) -> String {
    match format {
        Format::Csv => csv(rows, paper),
        Format::Markdown => [Metric::Success, Metric::Geodesic].map(|m| markdown(rows, m, paper, protocol)).join("\n"),
        Format::Tex => [Metric::Success, Metric::Geodesic].map(|m| tex(rows, m, paper, protocol)).join("\n"),
    }
}

fn columns(layout: &Layout, block: &[String]) -> Vec<(String, &'static str, usize)> {
    let mut cols = Vec::new();
    for t in block {
        for &s in &layout.settings {
            for &d in &layout.demos {
                cols.push((t.clone(), s, d));
            }
        }
    }
    cols
}

fn markdown(rows: &[SummaryRow], metric: Metric, paper: Option<&PaperTable>, protocol: Option<&str>) -> String {
    let layout = Layout::of(rows);
    let mut out = format!("**{}**\n", caption(metric, paper.is_some(), protocol));
    for block in layout.tasks.chunks(3) {
        let cols = columns(&layout, block);
        let head: Vec<String> = cols
            .iter()
            .map(
                |(t, s, d)| {
                    if *d > 0 { format!("{} {s} {d}", task_title(t)) } else { format!("{} {s}", task_title(t)) }
                },
            )
            .collect();
        out += &format!("\n| method | {} |\n|---|{}\n", head.join(" | "), "---|".repeat(cols.len()));
        for m in &layout.methods {
            let cells: Vec<String> =
                cols.iter().map(|(t, s, d)| cell_text(rows, paper, metric, (t, m, s, *d), " ± ")).collect();
            out += &format!("| {} | {} |\n", method_title(m), cells.join(" | "));
        }
    }
    if let Some(note) = failure_note(rows) {
        out += &format!("\n{note}\n");
    }
    out
}

fn tex(rows: &[SummaryRow], metric: Metric, paper: Option<&PaperTable>, protocol: Option<&str>) -> String {
    let layout = Layout::of(rows);
    let nd = layout.demos.len();
    let mut out = format!("% {}\n", caption(metric, paper.is_some(), protocol));
    for block in layout.tasks.chunks(3) {
        let cols = columns(&layout, block);
        out += &format!("\\begin{{tabular}}{{@{{}}l{}@{{}}}}\n\\toprule\n", "c".repeat(cols.len()));
        let ns = layout.settings.len();
        let tasks: Vec<String> =
            block.iter().map(|t| format!("\\multicolumn{{{}}}{{c}}{{{}}}", ns * nd, task_title(t))).collect();
        out += &format!("& {} \\\\\n", tasks.join(" & "));
        let rule = |width: usize, groups: usize| {
            (0..groups)
                .map(|g| format!("\\cmidrule(lr){{{}-{}}}", 2 + g * width, 1 + (g + 1) * width))
                .collect::<String>()
        };
        out += &format!("{}\n", rule(ns * nd, block.len()));
        let settings: Vec<String> = (0..block.len() * ns)
            .map(|i| format!("\\multicolumn{{{nd}}}{{c}}{{{}}}", layout.settings[i % ns]))
            .collect();
        out += &format!("& {} \\\\\n", settings.join(" & "));
        if nd > 1 || layout.demos[0] > 0 {
            out += &format!("{}\n", rule(nd, block.len() * ns));
            let demos: Vec<String> = cols.iter().map(|c| c.2.to_string()).collect();
            out += &format!("Method & {} \\\\\n", demos.join(" & "));
        }
        out += "\\midrule\n";
        for m in &layout.methods {
            let cells: Vec<String> =
                cols.iter().map(|(t, s, d)| cell_text(rows, paper, metric, (t, m, s, *d), "\\textpm")).collect();
            let cells = cells.join(" & ").replace('–', "--").replace(FAILURE_MARK, "\\textsuperscript{\\dag}");
            out += &format!("{} & {} \\\\\n", method_title(m).replace('&', "\\&"), cells);
        }
        out += "\\bottomrule\n\\end{tabular}\n";
    }
    if let Some(note) = failure_note(rows) {
        out += &format!("% {}\n", note.replace(FAILURE_MARK, "\\dag"));
    }
    out
}

fn csv(rows: &[SummaryRow], paper: Option<&PaperTable>) -> String {
    let plain = to_csv(rows);
    let Some(p) = paper else { return plain };
    let fmt = |v: Option<PaperValue>, std: bool| match v {
        Some(v) if std => v.std.map(|s| s.to_string()).unwrap_or_default(),
        Some(v) => v.mean.to_string(),
        None => String::new(),
    };
    let mut lines = plain.lines();
    let mut out = format!("{},paper_success_mean,paper_success_std,paper_geodesic_mean\n", lines.next().unwrap());
    for (line, r) in lines.zip(rows) {
        let (task, method) = (task_and_start(&r.task).0, paper_method(&r.method));
        let s = p.get(Metric::Success, task, method, &r.setting, r.demos);
        let g = p.get(Metric::Geodesic, task, method, &r.setting, r.demos);
        out += &format!("{line},{},{},{}\n", fmt(s, false), fmt(s, true), fmt(g, false));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cell::tests::cell;
    use crate::summary::summarise;

    fn rows() -> Vec<SummaryRow> {
        summarise(&[
            cell("open_door", "etseed", 25, 0, [13, 12], 20),
            cell("open_door", "etseed", 25, 1, [14, 12], 20),
            cell("open_door", "dp3", 25, 0, [12, 2], 20),
            cell("rotate_triangle", "dp3", 25, 0, [10, 1], 20),
            cell("open_door", "expert", 0, 0, [20, 20], 20),
        ])
        .unwrap()
    }

    #[test]
    fn markdown_has_the_papers_layout() {
        let md = render(&rows(), Format::Markdown, None, Some("protocol report (training seeds 100)"));
        assert!(md.contains("mean ± std over seeds, protocol report (training seeds 100)"), "{md}");
        let lines: Vec<&str> = md.lines().collect();
        assert!(lines[0].starts_with("**Table 1"));
        assert!(
            lines.contains(
                &"| method | Open Door T 25 | Open Door NP 25 | Rotate Triangle T 25 | Rotate Triangle NP 25 |"
            )
        );
        // Methods in the paper's order, the expert last; two seeds give mean ± std, one seed a mean.
        let body: Vec<&&str> = lines.iter().filter(|l| l.starts_with("| ") && !l.starts_with("| method")).collect();
        assert_eq!(body[0], &"| DP3 | 60.0 | 10.0 | 50.0 | 5.0 |");
        assert_eq!(body[1], &"| ET-SEED (EE frame) | 67.5 ± 3.5 | 60.0 ± 0.0 | – | – |");
        assert_eq!(body[2], &"| Expert | 100.0 | 100.0 | – | – |");
        assert!(md.contains("**Table 2"));
        assert!(md.contains("| ET-SEED (EE frame) | 0.150 ± 0.071 | 0.150 ± 0.071 | – | – |"), "{md}");
    }

    #[test]
    fn npo_rows_add_a_column_per_task_and_the_paper_has_none_there() {
        let mut door = cell("open_door", "dp3", 25, 0, [12, 2], 20);
        let mut npo = door.settings[1].clone();
        npo.setting = "NPO".into();
        npo.rollouts.iter_mut().take(5).for_each(|r| r.success = true);
        door.settings.push(npo);
        let rows = summarise(&[door, cell("rotate_triangle", "dp3", 25, 0, [10, 1], 20)]).unwrap();
        let md = render(&rows, Format::Markdown, Some(&PaperTable::load()), None);
        let head = "| method | Open Door T 25 | Open Door NP 25 | Open Door NPO 25 | Rotate Triangle T 25 | \
                    Rotate Triangle NP 25 | Rotate Triangle NPO 25 |";
        assert!(md.lines().any(|l| l == head), "{md}");
        // The paper's figures stand under T and NP; it has no NPO column.
        assert!(md.contains("| 10.0 (9 ± 3.54) | 25.0 | 50.0 (67 ± 2.74) |"), "{md}");
        let tex = render(&rows, Format::Tex, None, None);
        assert!(tex.contains("\\multicolumn{3}{c}{Open Door}") && tex.contains("\\multicolumn{1}{c}{NPO}"), "{tex}");
    }

    #[test]
    fn a_task_from_the_object_start_is_a_row_block_of_its_own_after_its_task_with_the_papers_figure() {
        let rows = summarise(&[
            cell("open_door@object", "etseed_cloud", 25, 0, [13, 12], 20),
            cell("rotate_triangle", "dp3", 25, 0, [10, 1], 20),
            cell("open_door", "dp3", 25, 0, [12, 2], 20),
        ])
        .unwrap();
        let md = render(&rows, Format::Markdown, Some(&PaperTable::load()), None);
        let head = "| method | Open Door T 25 | Open Door NP 25 | Open Door (object start) T 25 | \
                    Open Door (object start) NP 25 | Rotate Triangle T 25 | Rotate Triangle NP 25 |";
        assert!(md.lines().any(|l| l == head), "{md}");
        // The paper ran the door from one start: its ET-SEED figure stands beside `etseed_cloud`'s.
        assert!(
            md.contains(
                "| ET-SEED, cloud anchor | – (66 ± 2.24) | – (66 ± 2.74) | 65.0 (66 ± 2.24) | 60.0 (66 ± 2.74) |"
            ),
            "{md}"
        );
        let csv = render(&rows, Format::Csv, Some(&PaperTable::load()), None);
        assert!(
            csv.lines().any(|l| l.starts_with("open_door@object,etseed_cloud,T,") && l.ends_with(",66,2.24,0.127")),
            "{csv}"
        );
    }

    #[test]
    fn the_paper_column_sits_beside_ours() {
        let md = render(&rows(), Format::Markdown, Some(&PaperTable::load()), None);
        assert!(md.contains("| ET-SEED (EE frame) | 67.5 ± 3.5 (66 ± 2.24) | 60.0 ± 0.0 (66 ± 2.74) |"), "{md}");
        assert!(md.contains("| DP3 | 0.100 (0.384) |"), "{md}");
        let csv = render(&rows(), Format::Csv, Some(&PaperTable::load()), None);
        assert!(csv.lines().next().unwrap().ends_with(",paper_success_mean,paper_success_std,paper_geodesic_mean"));
        assert!(
            csv.contains("open_door,etseed,NP,25,60.0000,0.0000,0.150000,0.070711,0.050637,2,20,0,66,2.74,"),
            "{csv}"
        );
    }

    #[test]
    fn cells_with_simulator_failures_are_marked_and_named_under_the_table() {
        let mut failing = cell("open_door", "dp3", 25, 1, [12, 2], 20);
        let np = failing.settings.iter_mut().find(|s| s.setting == "NP").unwrap();
        for r in &mut np.rollouts[18..] {
            r.outcome = "sim_failure: body 'door' left the world".into();
        }
        let rows = summarise(&[cell("open_door", "dp3", 25, 0, [12, 2], 20), failing]).unwrap();
        let md = render(&rows, Format::Markdown, None, None);
        assert!(md.contains("| DP3 | 60.0 ± 0.0 | 10.0 ± 0.0† |"), "{md}");
        assert_eq!(md.matches("† simulator failures: open_door dp3 NP n25 (2 of 40 episodes)").count(), 2, "{md}");
        let tex = render(&rows, Format::Tex, None, None);
        assert!(tex.contains("10.0\\textpm0.0\\textsuperscript{\\dag}") && !tex.contains('†'), "{tex}");
        let clean =
            render(&summarise(&[cell("open_door", "dp3", 25, 0, [12, 2], 20)]).unwrap(), Format::Markdown, None, None);
        assert!(!clean.contains('†'), "{clean}");
    }

    #[test]
    fn tex_is_a_booktabs_tabular_per_block() {
        let tex = render(&rows(), Format::Tex, None, None);
        assert_eq!(tex.matches("\\begin{tabular}").count(), 2, "one block per table here");
        assert!(tex.contains("& \\multicolumn{2}{c}{Open Door} & \\multicolumn{2}{c}{Rotate Triangle} \\\\"), "{tex}");
        assert!(tex.contains("ET-SEED (EE frame) & 67.5\\textpm3.5 & 60.0\\textpm0.0 & -- & -- \\\\"), "{tex}");
        assert!(!tex.contains('–'));
    }

    #[test]
    fn seven_tasks_make_three_blocks() {
        let cells: Vec<_> =
            TASK_ORDER.iter().chain(&["extra_task"]).map(|t| cell(t, "dp3", 25, 0, [1, 1], 2)).collect();
        let md = render(&summarise(&cells).unwrap(), Format::Markdown, None, None);
        assert_eq!(md.matches("| method |").count(), 6, "three blocks in each of two tables");
        assert!(md.contains("| method | Open Bottle Cap T 25"), "the paper's order");
    }
}
