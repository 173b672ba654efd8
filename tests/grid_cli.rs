//! End-to-end tests of the grid: `bench run`, `bench table`, `bench check`. Tiny grids
//! (two demos, a few dozen training steps, two rollouts per setting) so that each
//! runs in seconds; what they check does not depend on the policies being good.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn bench(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_bench")).args(args).output().expect("bench runs");
    let text = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
    (out.status.success(), text(&out.stdout), text(&out.stderr))
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("equibench-grid-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A grid of four cells: dp3 and the expert on `open_door`, two seeds.
fn tiny_grid<'a>(out: &'a str, data: &'a str) -> Vec<&'a str> {
    let args = "run --preset ci --methods dp3,expert --demos 2 --seeds 2 --rollouts 2 --steps 40";
    let mut v: Vec<&str> = args.split(' ').collect();
    v.extend(["--out", out, "--data", data]);
    v
}

fn csv_table(out: &str) -> String {
    let (ok, table, err) = bench(&["table", "--format", "csv", "--out", out]);
    assert!(ok, "{err}");
    table
}

fn cell_files(out: &Path) -> usize {
    let dir = out.join("cells/open_door");
    ["dp3", "expert"].iter().filter_map(|m| std::fs::read_dir(dir.join(m)).ok()).map(|d| d.count()).sum()
}

/// The JSON file at `p`, named in the panic if it cannot be read.
fn read_json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))).unwrap()
}

/// Each trained cell's training time is its run's, as the run's checkpoint records it
/// (summed over the processes that trained it, so a resumed run is timed whole), and
/// it names the build that trained it (one here, however many processes).
fn assert_cells_timed_by_their_runs(out: &Path) {
    for seed in 0..2 {
        let cell = read_json(&out.join(format!("cells/open_door/dp3/n2_s{seed}.json")));
        let meta = read_json(&out.join(format!("runs/open_door/dp3_small/n2_s{seed}/checkpoint/checkpoint.json")));
        let seconds = meta["provenance"]["train_seconds"].as_f64();
        assert!(seconds.is_some_and(|s| s > 0.0), "{meta}");
        assert_eq!(cell["timings"]["train"].as_f64(), seconds, "{cell}");
        assert_eq!(cell["trained_by"], serde_json::json!([cell["git_revision"]]), "{cell}");
        assert_eq!(meta["provenance"]["git_revision"], cell["git_revision"], "{meta}");
    }
}

#[test]
fn a_killed_grid_and_a_sharded_grid_give_the_uninterrupted_table() {
    let data = scratch("data");
    let data = data.to_str().unwrap();
    // Uninterrupted.
    let whole = scratch("whole");
    let (ok, stdout, err) = bench(&tiny_grid(whole.to_str().unwrap(), data));
    assert!(ok, "{err}");
    assert!(
        stdout.contains("**Table 1") && stdout.contains("**Table 2") && stdout.contains("| Expert | 100.0"),
        "{stdout}"
    );
    assert!(stdout.contains("over seeds, protocol dev (training seeds 0, 1)"), "the ci preset's seeds: {stdout}");
    for f in ["table.md", "table.csv", "table.tex", "success.png", "success.svg"] {
        assert!(whole.join(f).is_file(), "{f}");
    }
    let expected = csv_table(whole.to_str().unwrap());
    assert_eq!(expected.lines().count(), 1 + 4, "dp3 and expert × T and NP: {expected}");
    assert!(expected.contains("open_door,expert,T,0,100.0000,0.0000,0.000000,0.000000,0.000000,2,2"), "{expected}");
    // The budget: the trained method only; its 40 steps took under a minute, which
    // reads as a checkpoint found trained, not as a training time.
    let (ok, budget, err) = bench(&["table", "--budget", "--out", whole.to_str().unwrap()]);
    assert!(ok, "{err}");
    assert_eq!(budget.lines().count(), 3, "{budget}");
    assert!(budget.lines().nth(2).unwrap().starts_with("| DP3 | 128 × 2 | "), "{budget}");
    assert!(budget.contains("| 40 | – | open_door (0, 1) |") && !budget.contains("Expert"), "{budget}");
    assert_cells_timed_by_their_runs(&whole);
    // A cell evaluated anew from a finished run names the builds that trained it, not
    // the one that only loaded it (here, as if an older build had trained the run).
    let cell_path = whole.join("cells/open_door/dp3/n2_s0.json");
    let meta_path = whole.join("runs/open_door/dp3_small/n2_s0/checkpoint/checkpoint.json");
    let mut meta = read_json(&meta_path);
    meta["provenance"]["git_revision"] = "an-older-build".into();
    std::fs::write(&meta_path, serde_json::to_string_pretty(&meta).unwrap()).unwrap();
    std::fs::remove_file(&cell_path).unwrap();
    let (ok, _, err) = bench(&tiny_grid(whole.to_str().unwrap(), data));
    assert!(ok && err.contains("3 already done"), "{err}");
    assert_eq!(read_json(&cell_path)["trained_by"], serde_json::json!(["an-older-build"]));

    // Killed (SIGKILL) once the first cell is written, then run again.
    let killed = scratch("killed");
    let mut child = Command::new(env!("CARGO_BIN_EXE_bench"))
        .args(tiny_grid(killed.to_str().unwrap(), data))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while cell_files(&killed) == 0 && start.elapsed() < Duration::from_secs(600) {
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let before = cell_files(&killed);
    assert!((1..4).contains(&before), "killed with {before} of 4 cells written");
    let (ok, _, err) = bench(&tiny_grid(killed.to_str().unwrap(), data));
    assert!(ok, "{err}");
    assert!(err.contains(&format!("{before} already done")), "{err}");
    assert_eq!(csv_table(killed.to_str().unwrap()), expected);
    assert_cells_timed_by_their_runs(&killed);

    // Set beside the uninterrupted grid as its reference, every episode ends alike (one machine).
    let mut args = tiny_grid(killed.to_str().unwrap(), data);
    args.extend(["--reference", whole.to_str().unwrap()]);
    let (ok, stdout, err) = bench(&args);
    assert!(ok, "{err}");
    let rows: Vec<&str> = stdout.lines().filter(|l| l.starts_with("| open_door ")).collect();
    assert!(stdout.contains("This run beside the reference set"), "{stdout}");
    assert_eq!(rows.len(), 4 * 2, "four cells × T and NP: {stdout}");
    assert!(rows.iter().all(|r| r.split(" | ").nth(4) == Some("2/2")), "{stdout}");

    // Another schedule is another cell, recomputed afresh: its run folder's checkpoint,
    // trained on the old one, is named and refused (extending it would not be the cell),
    // and the cell files stay as they were.
    let mut longer = tiny_grid(killed.to_str().unwrap(), data);
    let steps = longer.iter().position(|&a| a == "40").unwrap();
    longer[steps] = "41";
    let (ok, _, err) = bench(&longer);
    assert!(
        !ok && err.contains("checkpoint.json") && err.contains("a schedule of 40 steps, the cell's is 41"),
        "{err}"
    );
    assert_eq!(csv_table(killed.to_str().unwrap()), expected);

    // Two shards into one folder; the first shard's rerun does nothing.
    let sharded = scratch("sharded");
    for shard in ["2/2", "1/2", "1/2"] {
        let mut args = tiny_grid(sharded.to_str().unwrap(), data);
        args.extend(["--shard", shard]);
        let (ok, _, err) = bench(&args);
        assert!(ok, "{err}");
        assert!(err.contains("(shard ") && err.contains(" 2 cells"), "{err}");
    }
    assert_eq!(csv_table(sharded.to_str().unwrap()), expected);

    // A corrupt cell file is named and recomputed, never counted.
    let corrupt = sharded.join("cells/open_door/expert/n0_s1.json");
    std::fs::write(&corrupt, "{\"format_version\": 1,").unwrap();
    let (ok, _, err) = bench(&["table", "--format", "csv", "--out", sharded.to_str().unwrap()]);
    assert!(ok && err.contains("n0_s1.json: not a cell result"), "{err}");
    let (ok, _, err) = bench(&tiny_grid(sharded.to_str().unwrap(), data));
    assert!(ok && err.contains("n0_s1.json: not a cell result") && err.contains("1 to run"), "{err}");
    assert_eq!(csv_table(sharded.to_str().unwrap()), expected);
}

#[test]
fn check_names_an_injected_regression_and_passes_an_unchanged_grid() {
    let data = scratch("check-data");
    let out = scratch("check");
    let (ok, _, err) = bench(&tiny_grid(out.to_str().unwrap(), data.to_str().unwrap()));
    assert!(ok, "{err}");
    let out = out.to_str().unwrap();
    let baseline = Path::new(out).join("baseline.csv");
    // The grid against its own table passes.
    std::fs::write(&baseline, csv_table(out)).unwrap();
    let (ok, stdout, err) = bench(&["check", "--out", out, "--baseline", baseline.to_str().unwrap()]);
    assert!(ok, "{stdout}{err}");
    assert!(stdout.contains("ok: 4 cells within tolerance"), "{stdout}");
    // A baseline in which the expert fails everywhere: measuring 100% is no regression.
    // One in which dp3 succeeded in NP: the untrained dp3 (0%) regresses, by name.
    let table = csv_table(out);
    let edited: String = table
        .lines()
        .map(|l| if l.starts_with("open_door,dp3,NP,2,") { l.replacen(",0.0000,", ",100.0000,", 1) } else { l.into() })
        .map(|l| if l.starts_with("open_door,expert,") { l.replacen(",100.0000,", ",0.0000,", 1) } else { l })
        .collect::<Vec<_>>()
        .join("\n");
    std::fs::write(&baseline, edited).unwrap();
    let (ok, stdout, err) = bench(&["check", "--out", out, "--baseline", baseline.to_str().unwrap()]);
    assert!(!ok);
    assert!(stdout.contains("REGRESSION open_door dp3 NP n2: 0.0% < "), "{stdout}");
    assert_eq!(stdout.matches("REGRESSION").count(), 1, "{stdout}");
    assert!(err.contains("1 of 4 baseline cells regressed or are missing"), "{err}");

    // A baseline in which dp3 followed the expert exactly in T (distance 0, no
    // spread): the measured distance lies above its ceiling.
    let edited = with_fields(&table, "open_door,dp3,T,2,", &[(6, "0.000000"), (8, "0.000000")]);
    std::fs::write(&baseline, edited).unwrap();
    let (ok, stdout, err) = bench(&["check", "--out", out, "--baseline", baseline.to_str().unwrap()]);
    assert!(!ok);
    assert!(stdout.contains("REGRESSION open_door dp3 T n2: geodesic distance "), "{stdout}");
    assert!(stdout.contains("> 0.0000 (baseline 0.0000"), "{stdout}");
    assert_eq!(stdout.matches("REGRESSION").count(), 1, "{stdout}");
    assert!(err.contains("1 of 4 baseline cells regressed or are missing"), "{err}");

    // The expert's NP episodes rewritten as timeouts in its cell files, checked against
    // a baseline in which it failed in T as in NP (no gap): every cell is at or above
    // its baseline, but the expert acts alike under NP's motion, so NP at 0% while T
    // rose to 100% is a gap that grew.
    for entry in std::fs::read_dir(Path::new(out).join("cells/open_door/expert")).unwrap() {
        let path = entry.unwrap().path();
        let mut cell = read_json(&path);
        for setting in cell["settings"].as_array_mut().unwrap() {
            if setting["setting"] == "NP" {
                for r in setting["rollouts"].as_array_mut().unwrap() {
                    (r["success"], r["outcome"]) = (false.into(), "timeout".into());
                }
            }
        }
        std::fs::write(&path, cell.to_string()).unwrap();
    }
    std::fs::write(&baseline, with_fields(&csv_table(out), "open_door,expert,T,", &[(4, "0.0000")])).unwrap();
    let (ok, stdout, err) = bench(&["check", "--out", out, "--baseline", baseline.to_str().unwrap()]);
    assert!(!ok);
    assert!(stdout.contains("REGRESSION open_door expert NP n0: NP 0.0% < 51.0%, the floor of 100.0%"), "{stdout}");
    assert_eq!(stdout.matches("REGRESSION").count(), 1, "{stdout}");
    assert!(err.contains("1 of 4 baseline cells regressed or are missing"), "{err}");
}

/// `table` (CSV) with the numbered fields of the line starting with `prefix` replaced.
fn with_fields(table: &str, prefix: &str, fields: &[(usize, &str)]) -> String {
    let line = |l: &str| {
        let mut f: Vec<String> = l.split(',').map(String::from).collect();
        for &(i, value) in fields {
            f[i] = value.into();
        }
        f.join(",")
    };
    table.lines().map(|l| if l.starts_with(prefix) { line(l) } else { l.into() }).collect::<Vec<_>>().join("\n")
}

#[test]
fn the_committed_ci_baseline_catches_a_policy_trained_for_zero_steps() {
    // The ci preset's dp3, untrained, on half of the baseline's rollouts.
    let out = scratch("zero");
    let data = scratch("zero-data");
    let (ok, _, err) = bench(&[
        "run",
        "--preset",
        "ci",
        "--methods",
        "dp3",
        "--steps",
        "0",
        "--rollouts",
        "10",
        "--out",
        out.to_str().unwrap(),
        "--data",
        data.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let baseline = concat!(env!("CARGO_MANIFEST_DIR"), "/results/baselines/ci.csv");
    let (ok, stdout, _) = bench(&["check", "--out", out.to_str().unwrap(), "--baseline", baseline]);
    assert!(!ok);
    assert!(stdout.contains("REGRESSION open_door dp3 T n25"), "{stdout}");
}

#[test]
fn bad_grid_arguments_get_one_clear_line() {
    let missing = scratch("missing");
    let missing = missing.to_str().unwrap();
    for (args, expect) in [
        (vec!["run", "--tasks", "nope"], "for '--tasks <TASKS>': unknown task 'nope'"),
        (vec!["run", "--seeds", "0"], "--seeds must be at least 1"),
        (vec!["run", "--demos", "25,0"], "--demos must be at least 1"),
        (vec!["run", "--methods", "dp9"], "unknown method 'dp9'"),
        (vec!["run", "--shard", "3/2"], "'3/2' is not i/n with 1 ≤ i ≤ n"),
        (vec!["run", "--settings", "T,NQ"], "unknown setting 'NQ' (expected T, NP or NPO)"),
        (vec!["run", "--rollouts", "0", "--out", missing], "--rollouts must be at least 1"),
        (vec!["run", "--workers", "1000"], "exceeds the"),
        (vec!["run", "--preset", "huge"], "invalid value 'huge'"),
        (
            vec![
                "run",
                "--preset",
                "reference",
                "--tasks",
                "fold_garment",
                "--methods",
                "equibot_etseed_inputs",
                "--plan",
            ],
            "--tasks, --methods: the preset has no cell of those tasks with those methods",
        ),
        (vec!["table", "--out", missing], &format!("results folder {missing}: No such file")),
        (vec!["table", "--format", "xls", "--out", missing], "unknown format 'xls'"),
        (vec!["table", "--budget", "--format", "csv", "--out", missing], "--budget prints Markdown only"),
        (vec!["table", "--budget", "--paper"], "'--budget' cannot be used with '--paper'"),
        (vec!["check", "--out", missing, "--baseline", "/nonexistent.csv"], "/nonexistent.csv"),
    ] {
        let (ok, _, err) = bench(&args);
        assert!(!ok, "{args:?} succeeded");
        let first = err.lines().next().unwrap_or_default();
        assert!(first.contains(expect), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

#[test]
fn a_grid_evaluates_the_settings_it_is_given_and_a_cell_missing_one_is_rerun_keeping_the_rest() {
    let out = scratch("settings");
    let out = out.to_str().unwrap();
    let grid = |settings: &str| {
        let (ok, _, err) = bench(&[
            "run",
            "--preset",
            "ci",
            "--methods",
            "expert",
            "--rollouts",
            "2",
            "--settings",
            settings,
            "--out",
            out,
        ]);
        assert!(ok, "{err}");
        err
    };
    grid("T");
    let table = csv_table(out);
    assert_eq!(table.lines().count(), 1 + 1, "T only: {table}");
    // A grid of NP alone reruns the cell and keeps its T.
    let err = grid("NP");
    assert!(err.contains("n0_s0.json: does not hold 2 rollouts of each of NP; recomputing it in T, NP"), "{err}");
    assert_eq!(csv_table(out).lines().count(), 1 + 2);
    let err = grid("all");
    assert!(err.contains("0 already done, 1 to run"), "a T, NP cell does not answer T, NP, NPO: {err}");
    let table = csv_table(out);
    let settings: Vec<&str> = table.lines().skip(1).map(|l| l.split(',').nth(2).unwrap()).collect();
    assert_eq!(settings, ["T", "NP", "NPO"], "{table}");
    assert!(table.contains("open_door,expert,NPO,0,100.0000,"), "the expert's transit and task in NPO: {table}");
    let err = grid("NPO");
    assert!(err.contains("1 already done, 0 to run"), "a cell with NPO answers an NPO grid: {err}");
    let (ok, md, err) = bench(&["table", "--out", out]);
    assert!(ok, "{err}");
    assert!(md.contains("| method | Open Door T | Open Door NP | Open Door NPO |"), "{md}");
}

#[test]
fn a_cell_from_another_expert_revision_is_recomputed_and_the_field_named() {
    let out = scratch("revision");
    let out = out.to_str().unwrap();
    let args = ["run", "--preset", "ci", "--methods", "expert", "--rollouts", "2", "--settings", "T", "--out", out];
    let (ok, _, err) = bench(&args);
    assert!(ok, "{err}");
    let file = Path::new(out).join("cells/open_door/expert/n0_s0.json");
    let written = read_json(&file);
    assert_eq!(written["config"]["expert_revision"], 1, "{written}");
    let mut older = written.clone();
    older["config"]["expert_revision"] = 0.into();
    std::fs::write(&file, serde_json::to_string_pretty(&older).unwrap()).unwrap();
    let (ok, _, err) = bench(&args);
    assert!(ok, "{err}");
    assert!(
        err.contains("n0_s0.json: from another configuration (expert_revision: 0 in the file, 1 here); recomputing"),
        "{err}"
    );
    assert!(err.contains("0 already done, 1 to run"), "{err}");
    assert_eq!(read_json(&file)["config"], written["config"]);
}

/// `bench run --preset reference --plan` lists every committed reference cell: as done
/// when the results folder is the reference set, with a time estimate for each of them
/// (training and evaluation) when it is empty; it runs nothing.
#[test]
fn the_reference_plan_lists_every_committed_cell() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let committed = walk_json(&root.join("results/reference/small/cells"));
    assert!(committed > 50, "only {committed} committed cells");
    let plan = |out: &str| {
        let o = Command::new(env!("CARGO_BIN_EXE_bench"))
            .current_dir(root)
            .args(["run", "--preset", "reference", "--plan", "--workers", "1", "--out", out])
            .output()
            .expect("bench runs");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    let done = plan("results/reference/small");
    assert!(done.contains(&format!("{committed} cells, {committed} done, 0 to run")), "{done}");
    let empty = scratch("reference-plan");
    let todo = plan(empty.to_str().unwrap());
    assert!(todo.contains(&format!("{committed} cells, 0 done, {committed} to run")), "{todo}");
    let rows: Vec<&str> = todo.lines().filter(|l| l.contains("| to run |")).collect();
    assert_eq!(rows.len(), committed, "{todo}");
    assert!(rows.iter().all(|r| !r.contains('?')), "a cell without an estimate: {todo}");
    assert!(!empty.exists(), "a plan writes nothing");
}

fn walk_json(dir: &Path) -> usize {
    std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .map(|p| if p.is_dir() { walk_json(&p) } else { usize::from(p.extension().is_some_and(|x| x == "json")) })
        .sum()
}
