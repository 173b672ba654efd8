//! The guides' example task and method (`example_reach`, `example_mlp`, beside this file),
//! compiled in only with the `example` feature and registered through the steps of
//! ARCHITECTURE.md's "Adding a task" and "Adding a method": with nothing else written
//! for them, they record demos, train, evaluate and fill the tables like the others.
//! A unit test of the library (so that the feature build leaves `target/debug/bench`
//! alone), run by `scripts/test` with the other unit tests, the completeness test
//! among them, which then holds the examples to every step:
//! `cargo test -p equibench --features example --lib`.

use crate::cell::{Driver, Scripted};
use crate::grid::{self, Grid, Preset, RunOptions};
use policy::config::Method;
use results::table::{Format, render};

/// The success rate (%) of `method` in `setting` in the CSV table.
fn success(table: &str, method: &str, setting: &str) -> f64 {
    let prefix = format!("example_reach,{method},{setting},");
    let line = table.lines().find(|l| l.starts_with(&prefix)).unwrap_or_else(|| panic!("no {prefix} row:\n{table}"));
    line.split(',').nth(4).and_then(|v| v.parse().ok()).unwrap_or_else(|| panic!("{line}"))
}

#[test]
fn the_example_task_and_method_run_through_the_grid_and_the_tables() {
    let dir = std::env::temp_dir().join(format!("equibench-example-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut g = Grid::preset(Preset::Ci);
    g.set_tasks(&["example_reach".parse().expect("registered")]);
    g.set_methods(&[Driver::Trained(Method::ExampleMlp), Driver::Scripted(Scripted::Still), Driver::EXPERT]);
    g.set_demos(&[10]);
    g.seeds = 1;
    g.set_rollouts(10);
    g.steps = Some(600);
    let opts = RunOptions { out: dir.join("out"), data_dir: dir.join("data"), device: tch::Device::Cpu, workers: 1 };
    grid::run(&g, &opts).expect("the grid runs");
    let summary = grid::summary(&opts.out).expect("its cells read back");
    let table = render(&summary.rows, Format::Csv, None, Some(&summary.protocol));
    for setting in ["T", "NP"] {
        assert_eq!(success(&table, "expert", setting), 100.0, "{table}");
        assert_eq!(success(&table, "still", setting), 0.0, "{table}");
    }
    // A regressor of the chunk reaches a point it sees, from the poses it was shown.
    let learned = success(&table, "example_mlp", "T");
    assert!(learned >= 50.0, "example_mlp reached {learned}% in T:\n{table}");
    let markdown = render(&summary.rows, Format::Markdown, None, Some(&summary.protocol));
    assert!(markdown.contains("Example Reach") && markdown.contains("Example MLP"), "{markdown}");
    std::fs::remove_dir_all(&dir).expect("its scratch folder");
}
