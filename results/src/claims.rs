//! The paper's claims, each as one difference between cells with its 95% bootstrap
//! interval over seeds and episodes ([`crate::stats::bootstrap_difference`]) and a
//! verdict read off the interval: the claim *holds* when the whole interval lies on the
//! paper's side of its bound, is *refuted* when the whole interval lies on the other
//! side, and is *not settled* otherwise. Every row names the cells behind it.
//!
//! C1–C5 are the paper's Results paragraph and Tables 1–2, C6 its question (2), C7 its
//! ablation table. A claim is tested on every task and demo count whose cells it needs.

use crate::cell::CellResult;
use crate::stats::{Interval, bootstrap_difference};
use crate::table::{method_title, task_title};
use std::collections::BTreeMap;

/// Draws of every bootstrap, and its generator's seed (fixed: the report is compared as text).
pub const REPS: usize = 4000;
pub const SEED: u64 = 0x00E7_5EED;

/// The ET-SEED variants a claim about ET-SEED is tested on, where they have cells: the
/// paper's (world poses), the cloud-anchored chain, and the end-effector-frame one.
const ETSEEDS: [&str; 3] = ["etseed_world", "etseed_cloud", "etseed"];

/// What a claim compares: one side of a difference.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Side {
    method: &'static str,
    /// `None`: the row's demo count.
    demos: Option<usize>,
    setting: &'static str,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Metric {
    /// Success, percentage points.
    Success,
    /// Mean geodesic distance to the expert's trajectory.
    Distance,
}

/// One testable statement: `a − b` compared with `bound` (`above`: the paper says the
/// difference exceeds it; otherwise that it falls below it).
#[derive(Debug, Clone, Copy)]
struct Test {
    claim: &'static str,
    says: &'static str,
    metric: Metric,
    a: Side,
    b: Side,
    above: bool,
    bound: f64,
}

/// How far below T an NP rate may fall and still be "near" it (C3), and how far below
/// the baseline ET-SEED may fall at half the demos and still be "comparable" (C6):
/// 10 points, a tenth of the scale.
const NEAR: f64 = -10.0;

fn side(method: &'static str, setting: &'static str) -> Side {
    Side { method, demos: None, setting }
}

/// The claims, expanded over the ET-SEED variants and settings they concern.
fn tests() -> Vec<Test> {
    let t = |claim, says, metric, a, b, above, bound| Test { claim, says, metric, a, b, above, bound };
    let mut v = vec![
        t("C1", "DP3 collapses in NP", Metric::Success, side("dp3", "NP"), side("dp3", "T"), false, 0.0),
        t("C2", "DP3+Aug gains NP over DP3", Metric::Success, side("dp3_aug", "NP"), side("dp3", "NP"), true, 0.0),
        t("C2", "DP3+Aug pays for it in T", Metric::Success, side("dp3_aug", "T"), side("dp3", "T"), false, 0.0),
        t("C3", "EquiBot holds NP near T", Metric::Success, side("equibot", "NP"), side("equibot", "T"), true, NEAR),
    ];
    for e in ETSEEDS {
        v.push(t("C3", "ET-SEED holds NP near T", Metric::Success, side(e, "NP"), side(e, "T"), true, NEAR));
    }
    // The control the paper lacks: the same rule for DP3 in the end effector's frame.
    let says = "(control) DP3 in the end effector's frame holds NP near T";
    v.push(t("C3", says, Metric::Success, side("dp3_canon", "NP"), side("dp3_canon", "T"), true, NEAR));
    for e in ETSEEDS {
        for s in ["T", "NP"] {
            v.push(t("C4", "ET-SEED beats EquiBot", Metric::Success, side(e, s), side("equibot", s), true, 0.0));
        }
    }
    for e in ETSEEDS {
        for s in ["T", "NP"] {
            let says = "ET-SEED follows the expert more closely than EquiBot";
            v.push(t("C5", says, Metric::Distance, side(e, s), side("equibot", s), false, 0.0));
        }
    }
    for e in ETSEEDS {
        let a = Side { method: e, demos: Some(25), setting: "NP" };
        let b = Side { method: "equibot", demos: Some(50), setting: "NP" };
        v.push(t("C6", "ET-SEED at 25 demos is comparable to EquiBot at 50", Metric::Success, a, b, true, NEAR));
    }
    for ablation in ["etseed_no_se3", "etseed_no_eqvdiff"] {
        let says = if ablation == "etseed_no_se3" {
            "ET-SEED beats itself without SE(3) networks"
        } else {
            "ET-SEED beats itself without the equivariant diffusion"
        };
        v.push(t("C7", says, Metric::Success, side("etseed", "NP"), side(ablation, "NP"), true, 0.0));
    }
    v
}

/// One tested claim.
#[derive(Debug, Clone, PartialEq)]
pub struct ClaimRow {
    pub claim: &'static str,
    pub says: &'static str,
    pub task: String,
    pub demos: usize,
    /// "`etseed` NP − `equibot` NP", with the demo counts where they differ.
    pub comparison: String,
    /// The cells behind it, `task/method/n<demos>` with their seeds.
    pub cells: Vec<String>,
    pub interval: Interval,
    pub distance: bool,
    pub verdict: Verdict,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Holds,
    Refuted,
    NotSettled,
    /// Both sides succeed in no episode: the task tells the methods apart by nothing.
    NoSignal,
}

impl Verdict {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Holds => "holds",
            Self::Refuted => "refuted",
            Self::NotSettled => "not settled",
            Self::NoSignal => "no signal (both 0%)",
        }
    }
}

/// Per (task, method, demos, setting): the seeds' values, `[seed][episode]`, and the seeds.
type Index = BTreeMap<(String, String, usize, String), (Vec<u64>, Vec<Vec<f64>>, Vec<Vec<f64>>)>;

fn index(cells: &[CellResult]) -> Index {
    let mut idx = Index::new();
    let mut sorted: Vec<&CellResult> = cells.iter().collect();
    sorted.sort_by(|a, b| a.key.cmp(&b.key));
    for c in sorted {
        for s in &c.settings {
            let e = idx.entry((c.key.task.clone(), c.key.method.clone(), c.key.demos, s.setting.clone())).or_default();
            let (success, geodesic) = s.episode_values();
            e.0.push(c.key.seed);
            e.1.push(success);
            e.2.push(geodesic);
        }
    }
    idx
}

/// Every claim on every task and demo count that has the cells it compares, in claim,
/// then table, order.
pub fn claims(cells: &[CellResult]) -> Vec<ClaimRow> {
    let idx = index(cells);
    let mut tasks: Vec<(String, usize)> =
        idx.keys().map(|(t, _, d, _)| (t.clone(), *d)).filter(|(_, d)| *d > 0).collect();
    tasks.sort_by(|a, b| {
        (crate::table::task_position(&a.0), &a.0, a.1).cmp(&(crate::table::task_position(&b.0), &b.0, b.1))
    });
    tasks.dedup();
    let mut rows = Vec::new();
    for test in tests() {
        for (task, demos) in &tasks {
            // A claim across demo counts is tested once per task, at the row's count of its first side.
            if test.a.demos.is_some_and(|d| d != *demos) {
                continue;
            }
            let key = |s: &Side| (task.clone(), s.method.to_string(), s.demos.unwrap_or(*demos), s.setting.to_string());
            let (Some(a), Some(b)) = (idx.get(&key(&test.a)), idx.get(&key(&test.b))) else { continue };
            let pick = |e: &(Vec<u64>, Vec<Vec<f64>>, Vec<Vec<f64>>)| match test.metric {
                Metric::Success => e.1.clone(),
                Metric::Distance => e.2.clone(),
            };
            let (va, vb) = (pick(a), pick(b));
            if va.iter().chain(&vb).any(Vec::is_empty) {
                continue;
            }
            let paired = test.a.method == test.b.method && test.a.demos == test.b.demos;
            let interval = bootstrap_difference(&va, &vb, paired, REPS, 0.95, SEED);
            let none = |v: &[Vec<f64>]| v.iter().flatten().all(|&x| x == 0.0);
            let verdict = if test.metric == Metric::Success && none(&va) && none(&vb) {
                Verdict::NoSignal
            } else if test.above {
                if interval.lo > test.bound {
                    Verdict::Holds
                } else if interval.hi < test.bound {
                    Verdict::Refuted
                } else {
                    Verdict::NotSettled
                }
            } else if interval.hi < test.bound {
                Verdict::Holds
            } else if interval.lo > test.bound {
                Verdict::Refuted
            } else {
                Verdict::NotSettled
            };
            let name = |s: &Side| {
                let n = if test.a.demos != test.b.demos {
                    format!(" n{}", s.demos.unwrap_or(*demos))
                } else {
                    String::new()
                };
                format!("`{}`{n} {}", s.method, s.setting)
            };
            let seeds = |seeds: &[u64]| seeds.iter().map(u64::to_string).collect::<Vec<_>>().join(", ");
            let cell = |s: &Side, e: &(Vec<u64>, _, _)| {
                format!("{task}/{}/n{} ({})", s.method, s.demos.unwrap_or(*demos), seeds(&e.0))
            };
            let mut cells = vec![cell(&test.a, a)];
            if !paired {
                cells.push(cell(&test.b, b));
            }
            rows.push(ClaimRow {
                claim: test.claim,
                says: test.says,
                task: task.clone(),
                demos: *demos,
                comparison: format!("{} − {}", name(&test.a), name(&test.b)),
                cells,
                interval,
                distance: test.metric == Metric::Distance,
                verdict,
            });
        }
    }
    rows
}

/// What the paper says a difference does, for the table: "> 0", "< 0", "> −10 points".
fn bound_text(test_above: bool, bound: f64, distance: bool) -> String {
    let unit = if distance || bound == 0.0 { "" } else { " points" };
    let sign = if test_above { ">" } else { "<" };
    let b = if bound < 0.0 { format!("−{}", -bound) } else { format!("{bound}") };
    format!("{sign} {b}{unit}")
}

impl ClaimRow {
    /// The difference and its interval as the table prints them.
    pub fn interval_text(&self) -> String {
        let Interval { estimate, lo, hi } = self.interval;
        let f = |x: f64| {
            let s = if self.distance { format!("{:+.3}", x) } else { format!("{:+.1}", x) };
            s.replace('-', "−")
        };
        format!("{} [{}, {}]", f(estimate), f(lo), f(hi))
    }
}

/// The claims as a Markdown table, with the rule that reads each verdict.
pub fn render(rows: &[ClaimRow]) -> String {
    let bounds: BTreeMap<(&str, &str), String> = tests()
        .iter()
        .map(|t| ((t.claim, t.says), bound_text(t.above, t.bound, t.metric == Metric::Distance)))
        .collect();
    let mut out = String::from(
        "| claim | the paper says | task | demos | compares | the paper's side | difference and 95% interval | verdict | cells |\n|---|---|---|---:|---|---|---|---|---|\n",
    );
    for r in rows {
        out += &format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            r.claim,
            r.says,
            task_title(&r.task),
            r.demos,
            r.comparison,
            bounds[&(r.claim, r.says)],
            r.interval_text(),
            r.verdict.as_str(),
            r.cells.join("; "),
        );
    }
    out += &format!(
        "\nDifferences in success are percentage points, in distance the SE(3) geodesic distance; each \
         interval is the central 95% of {REPS} draws of a bootstrap over the training seeds and, within \
         each drawn seed, its episodes (the two settings of one method are drawn with the same seeds). \
         A claim *holds* where its whole interval lies on the paper's side, is *refuted* where the whole \
         interval lies on the other side, and is *not settled* where it straddles the bound; where neither side succeeds in any episode there is *no signal*. Methods: {}.\n",
        ETSEEDS
            .iter()
            .chain(&["equibot", "dp3", "dp3_aug"])
            .map(|m| format!("`{m}` ({})", method_title(m)))
            .collect::<Vec<_>>()
            .join(", ")
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cell::tests::cell;

    #[test]
    fn a_claim_holds_is_refuted_or_unsettled_by_its_interval() {
        // DP3 95% T and 0% NP: C1 holds. EquiBot 90% against ET-SEED 40%: C4 is refuted.
        let cells = vec![
            cell("open_door", "dp3", 25, 100, [95, 0], 100),
            cell("open_door", "dp3", 25, 101, [96, 1], 100),
            cell("open_door", "equibot", 25, 100, [90, 88], 100),
            cell("open_door", "equibot", 25, 101, [91, 87], 100),
            cell("open_door", "etseed", 25, 100, [40, 89], 100),
            cell("open_door", "etseed", 25, 101, [42, 86], 100),
        ];
        let rows = claims(&cells);
        let find = |claim: &str, cmp: &str| {
            rows.iter()
                .find(|r| r.claim == claim && r.comparison == cmp)
                .unwrap_or_else(|| panic!("{claim} {cmp}: {rows:#?}"))
        };
        let c1 = find("C1", "`dp3` NP − `dp3` T");
        assert_eq!(c1.verdict, Verdict::Holds);
        assert!((c1.interval.estimate + 95.0).abs() < 1e-9, "{c1:?}");
        assert_eq!(c1.cells, vec!["open_door/dp3/n25 (100, 101)"]);
        assert_eq!(find("C4", "`etseed` T − `equibot` T").verdict, Verdict::Refuted);
        // 87.5% against 88.5% NP: two seeds of 100 episodes cannot tell them apart.
        assert_eq!(find("C4", "`etseed` NP − `equibot` NP").verdict, Verdict::NotSettled);
        // C3 for ET-SEED: NP above T, far from the −10 bound.
        assert_eq!(find("C3", "`etseed` NP − `etseed` T").verdict, Verdict::Holds);
        // Nothing learned on either side is no evidence either way.
        let blank =
            vec![cell("calligraphy", "dp3", 25, 100, [0, 0], 50), cell("calligraphy", "dp3", 25, 101, [0, 0], 50)];
        assert_eq!(claims(&blank)[0].verdict, Verdict::NoSignal);
        // Equal distances (the helper's depend on the seed only): the interval is the point 0.
        let c5 = find("C5", "`etseed` T − `equibot` T");
        assert_eq!((c5.verdict, c5.interval.estimate), (Verdict::NotSettled, 0.0));
        // No DP3+Aug, no 50 demos, no ablations: those claims are not tested.
        assert!(rows.iter().all(|r| !matches!(r.claim, "C2" | "C6" | "C7")), "{rows:#?}");
        let table = render(&rows);
        assert!(
            table.contains("| C1 | DP3 collapses in NP | Open Door | 25 | `dp3` NP − `dp3` T | < 0 | −95.0 ["),
            "{table}"
        );
    }
}
