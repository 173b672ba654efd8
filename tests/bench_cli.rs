//! End-to-end tests of the `bench` binary's command line. This file belongs to the
//! root package (Cargo's `tests/*.rs`), which owns the binary; the cross-crate
//! tests of the `tests` crate live in `tests/tests/`.

use std::process::Command;

fn bench(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_bench")).args(args).output().expect("bench runs");
    let text = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
    (out.status.success(), text(&out.stdout), text(&out.stderr))
}

#[test]
fn version_names_the_git_revision() {
    let (ok, out, _) = bench(&["--version"]);
    assert!(ok);
    assert!(out.starts_with(&format!("bench {} (git ", env!("CARGO_PKG_VERSION"))), "{out}");
}

#[test]
fn help_lists_only_the_subcommands_that_exist() {
    let (ok, out, _) = bench(&["--help"]);
    assert!(ok);
    let commands: Vec<&str> = out
        .lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| l.split_whitespace().next())
        .collect();
    assert_eq!(commands, ["env", "demos", "eval", "perf", "help"]);
}

#[test]
fn env_runs_on_the_cpu_and_reports_libtorch() {
    let (ok, out, err) = bench(&["env", "--device", "cpu"]);
    assert!(ok, "{err}");
    assert!(out.contains("libtorch 2.13.0"), "{out}");
    assert!(out.contains("device cpu: ok"), "{out}");
}

#[test]
fn cuda_without_a_gpu_fails_with_the_fix() {
    if tch::Cuda::is_available() {
        return; // on a GPU machine the cuda check must pass instead
    }
    let (ok, _, err) = bench(&["env", "--device", "cuda"]);
    assert!(!ok);
    assert!(err.contains("scripts/setup --cuda"), "{err}");
}

#[test]
fn an_unknown_device_is_rejected_by_name() {
    let (ok, _, err) = bench(&["env", "--device", "tpu"]);
    assert!(!ok);
    assert!(err.contains("unknown device 'tpu'"), "{err}");
}

#[test]
fn eval_prints_one_json_object_per_setting() {
    let (ok, out, err) = bench(&["eval", "--task", "open_door", "--method", "expert", "--episodes", "2", "--json"]);
    assert!(ok, "{err}");
    let rows: Vec<serde_json::Value> = out.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(rows.len(), 2);
    for (row, setting) in rows.iter().zip(["T", "NP"]) {
        assert_eq!(row["task"], "open_door");
        assert_eq!(row["method"], "expert");
        assert_eq!(row["setting"], setting);
        assert_eq!(row["episodes"], 2);
        assert_eq!(row["success_rate"], 1.0);
        assert!(row["progress_mean"].as_f64().unwrap() > 0.99);
    }
}

#[test]
fn bad_arguments_get_one_clear_line() {
    for (args, expect) in [
        (vec!["eval", "--task", "nope", "--method", "expert"], "unknown task 'nope'"),
        (vec!["eval", "--task", "open_door", "--method", "dp9"], "unknown method 'dp9'"),
        (vec!["eval", "--task", "open_door", "--method", "still", "--episodes", "0"], "--episodes must be at least 1"),
        (vec!["demos", "--task", "open_door", "--setting", "T", "--count", "0"], "--count must be at least 1"),
        (vec!["demos", "--task", "open_door", "--setting", "sideways", "--count", "1"], "unknown setting 'sideways'"),
        (
            vec!["demos", "--task", "open_door", "--setting", "T", "--count", "1", "--out", "/proc/equibench"],
            "/proc/equibench",
        ),
    ] {
        let (ok, _, err) = bench(&args);
        assert!(!ok, "{args:?} succeeded");
        let first = err.lines().next().unwrap_or_default();
        assert!(first.contains(expect), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

#[test]
fn demos_writes_a_dataset_and_prints_its_path() {
    let out = std::env::temp_dir().join(format!("equibench-cli-demos-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let (ok, stdout, err) = bench(&[
        "demos",
        "--task",
        "rotate_triangle",
        "--setting",
        "NP",
        "--count",
        "2",
        "--seed",
        "3",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let path = std::path::PathBuf::from(stdout.trim());
    assert!(path.starts_with(&out) && path.join("data/point_cloud/.zarray").exists(), "{stdout}");
    let _ = std::fs::remove_dir_all(&out);
}
