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
    assert_eq!(
        commands,
        [
            "env",
            "demos",
            "train",
            "eval",
            "viz",
            "run",
            "table",
            "report",
            "check",
            "appendix",
            "calibrate",
            "perf",
            "chain",
            "help"
        ]
    );
}

#[test]
fn chain_diagnoses_a_trained_etseed_from_the_object_start_and_refuses_a_method_without_a_chain() {
    let root = scratch("chain");
    let (data, runs) = (root.join("demos"), root.join("runs"));
    let (data, runs) = (data.to_str().unwrap(), runs.to_str().unwrap());
    let cell = ["--task", "open_door@object", "--demos", "2", "--seed", "5", "--runs", runs];
    for method in ["etseed_cloud", "dp3"] {
        let (ok, _, err) =
            bench(&[&["train", "--method", method][..], &cell, &["--steps", "3", "--data", data]].concat());
        assert!(ok, "{err}");
    }
    let (ok, out, err) =
        bench(&[&["chain", "--method", "etseed_cloud", "--json", "--windows", "5"][..], &cell].concat());
    assert!(ok, "{err}");
    let row: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(row["cell"], "open_door@object etseed_cloud n2 s5");
    let chain = &row["chain"];
    assert_eq!(chain["windows"], 5);
    assert_eq!(chain["loss_by_k"].as_array().unwrap().len(), 5, "five k-buckets at K = 100");
    assert!(chain["anchor"]["translation"].as_f64().unwrap() > 0.0, "{chain}");
    assert!(chain["last_step_from_sampler"]["rotation"].as_f64().unwrap() >= 0.0, "{chain}");
    let (ok, _, err) = bench(&[&["chain", "--method", "dp3"][..], &cell].concat());
    assert!(!ok && err.contains("method dp3 has no SE(3) chain"), "{err}");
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
    let args =
        ["eval", "--task", "open_door", "--method", "expert", "--episodes", "2", "--json", "--setting", "NPO,T,NP"];
    let (ok, out, err) = bench(&args);
    assert!(ok, "{err}");
    let rows: Vec<serde_json::Value> = out.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(rows.len(), 3, "{out}");
    for (row, setting) in rows.iter().zip(["T", "NP", "NPO"]) {
        assert_eq!(row["task"], "open_door");
        assert_eq!(row["method"], "expert");
        assert_eq!(row["setting"], setting);
        assert_eq!(row["episodes"], 2);
        assert_eq!(row["success_rate"], 1.0);
        assert!(row["progress_mean"].as_f64().unwrap() > 0.99);
        // The expert is its own reference trajectory.
        assert!(row["geodesic_mean"].as_f64().unwrap() < 1e-9, "{row}");
        assert_eq!(row["seed"], 0, "development's first seed by default");
    }
    let (ok, out, err) = bench(&[
        "eval",
        "--task",
        "open_door",
        "--method",
        "still",
        "--episodes",
        "1",
        "--json",
        "--protocol",
        "report",
    ]);
    assert!(ok, "{err}");
    assert!(out.lines().all(|l| l.contains("\"seed\":100")), "report's first seed: {out}");
}

#[test]
fn bad_arguments_get_one_clear_line() {
    for (args, expect) in [
        (vec!["eval", "--task", "nope", "--method", "expert"], "unknown task 'nope'"),
        (vec!["eval", "--task", "open_door", "--method", "dp9"], "unknown method 'dp9'"),
        (vec!["train", "--task", "open_door", "--method", "expert"], "unknown method 'expert'"),
        (vec!["train", "--task", "open_door", "--method", "dp3", "--size", "huge"], "unknown size 'huge'"),
        (vec!["train", "--task", "open_door", "--method", "dp3", "--demos", "0"], "--demos must be at least 1"),
        (
            vec!["eval", "--task", "open_door", "--method", "dp3", "--runs", "/nonexistent/runs"],
            "no checkpoint here (train first",
        ),
        (vec!["eval", "--task", "open_door", "--method", "still", "--episodes", "0"], "--episodes must be at least 1"),
        (
            vec!["eval", "--task", "open_door", "--method", "still", "--setting", "T,XP"],
            "unknown setting 'XP' (expected T, NP or NPO), a list of them, both or all",
        ),
        (vec!["demos", "--task", "open_door", "--setting", "T", "--count", "0"], "--count must be at least 1"),
        (vec!["demos", "--task", "open_door", "--setting", "sideways", "--count", "1"], "unknown setting 'sideways'"),
        (vec!["eval", "--task", "open_door", "--method", "still", "--seed", "2147483648"], "--seed must be below 2^31"),
        (
            vec!["eval", "--task", "open_door", "--method", "still", "--seed", "3", "--protocol", "report"],
            "--seed: seed 3 is a dev seed; report seeds are 100 and up",
        ),
        (vec!["run", "--protocol", "held-out"], "unknown protocol 'held-out' (dev or report)"),
        (
            vec!["train", "--task", "open_door", "--method", "dp3", "--demo-seed", "4294967296"],
            "--demo-seed must be below 2^31",
        ),
        (vec!["calibrate", "--errors", "0,2", "--tolerance", "3"], "--tolerance 3 mm is not one of --errors"),
        (vec!["calibrate", "--share", "1.5"], "must be a share between 0 and 1"),
        (vec!["calibrate", "--errors", "0,-1"], "must be a length in mm, 0 or more, not '-1'"),
        (vec!["calibrate", "--axes", "xy,z"], "--axes must include xyz"),
        (vec!["calibrate", "--axes", "xyz,yz"], "unknown error axes 'yz'"),
        (vec!["calibrate", "--demo-scenes"], "required arguments were not provided"),
        (vec!["calibrate", "--method", "dp3", "--run", "/nonexistent/run"], "/nonexistent/run"),
        (
            vec!["calibrate", "--task", "open_door"],
            "--task open_door: bench calibrate sets the thresholds of calligraphy, fling_garment and fold_garment, not of open_door",
        ),
        (
            vec!["calibrate", "--task", "fling_garment", "--errors", "0,2"],
            "--errors is calligraphy's and fold_garment's",
        ),
        (vec!["calibrate", "--task", "fling_garment", "--axes", "xyz"], "--axes is calligraphy's"),
        (vec!["calibrate", "--task", "fold_garment", "--tolerance", "2"], "--tolerance is calligraphy's"),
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
fn calibrate_prints_one_row_per_error_and_the_exact_expert_passes() {
    let (ok, out, err) = bench(&["calibrate", "--errors", "0,6", "--tolerance", "0", "--episodes", "3", "--json"]);
    assert!(ok, "{err}");
    let rows: Vec<serde_json::Value> =
        out.lines().map(|l| serde_json::from_str(l).expect("one JSON object per line")).collect();
    assert_eq!(rows.len(), 2);
    assert_eq!(rows[0]["rms_mm"], 0.0);
    assert_eq!(rows[0]["episodes"], 3);
    assert_eq!(rows[0]["pass_present"], 1.0);
    // Read off the exact paths, the thresholds pass them all and none 6 mm off.
    assert_eq!(rows[0]["pass_calibrated"], 1.0);
    assert_eq!(rows[1]["pass_calibrated"], 0.0);
    assert!(rows[1]["coverage_median"].as_f64().unwrap() < rows[0]["coverage_median"].as_f64().unwrap());
}

/// The fling's calibration: `still` and the expert on the same wrinkled shirts, the
/// expert spreading them past where `still` leaves them, and a threshold read off
/// the expert that `still` does not reach (or none); the expert's grips on its seam
/// tops, `still`'s none, and a policy trained for two steps read the same way.
#[test]
fn calibrate_fling_runs_still_and_the_expert_on_the_same_resets() {
    let root = scratch("calibrate-fling");
    let (run, data) = (root.join("run"), root.join("data"));
    let (run, data) = (run.to_str().unwrap(), data.to_str().unwrap());
    let train = ["train", "--task", "fling_garment", "--method", "dp3", "--demos", "2", "--steps", "2"];
    let (ok, _, err) = bench(&[&train[..], &["--run", run, "--data", data]].concat());
    assert!(ok, "{err}");
    let args = ["calibrate", "--task", "fling_garment", "--episodes", "2", "--json"];
    let (ok, out, err) = bench(&[&args[..], &["--method", "dp3", "--demos", "2", "--run", run]].concat());
    assert!(ok, "{err}");
    let rows: Vec<serde_json::Value> =
        out.lines().map(|l| serde_json::from_str(l).expect("one JSON object per line")).collect();
    assert_eq!(rows.len(), 4, "{out}");
    let (still, expert, policy, verdict) = (&rows[0], &rows[1], &rows[2], &rows[3]);
    assert_eq!(still["grips"]["closings"], 0.0, "{still}");
    let grips = &expert["grips"];
    assert_eq!((grips["both_closed"].as_f64(), grips["on_seam"].as_f64()), (Some(1.0), Some(1.0)), "{grips}");
    assert!(grips["grasp_off_p90_mm"].as_f64().unwrap() < 10.0, "{grips}");
    assert_eq!((policy["method"].as_str(), policy["episodes"].as_u64()), (Some("dp3"), Some(2)), "{policy}");
    assert!(policy["grips"]["closings"].is_number() && policy["teacher_forced"]["windows"].as_u64().unwrap() > 0);
    let _ = std::fs::remove_dir_all(&root);
    assert_eq!((still["controller"].as_str(), expert["controller"].as_str()), (Some("still"), Some("expert")));
    assert_eq!(still["reset_median"], expert["reset_median"]);
    assert_eq!(still["pass_present"], 0.0);
    let best = |r: &serde_json::Value| r["best_median"].as_f64().unwrap();
    assert!(best(expert) > best(still) + 0.1, "{out}");
    if let Some(t) = verdict["threshold"].as_f64() {
        assert!(t > still["best_max"].as_f64().unwrap(), "{out}");
    }
}

/// The fold's calibration: `still` and the expert on the same shirts, the expert
/// folding every one; the expert with its points off by 20 mm grasps and drops
/// exactly that far off, the exact expert 0 mm off; and a policy trained for two
/// steps gets the same measures of its grasps.
#[test]
fn calibrate_fold_measures_the_expert_its_placement_errors_and_a_policy() {
    let root = scratch("calibrate-fold");
    let (run, data) = (root.join("run"), root.join("data"));
    let (run, data) = (run.to_str().unwrap(), data.to_str().unwrap());
    let train = ["train", "--task", "fold_garment", "--method", "dp3", "--demos", "2", "--steps", "2"];
    let (ok, _, err) = bench(&[&train[..], &["--run", run, "--data", data]].concat());
    assert!(ok, "{err}");
    let args = ["calibrate", "--task", "fold_garment", "--episodes", "2", "--errors", "0,20", "--json"];
    let (ok, out, err) = bench(&[&args[..], &["--method", "dp3", "--demos", "2", "--run", run]].concat());
    assert!(ok, "{err}");
    let rows: Vec<serde_json::Value> =
        out.lines().map(|l| serde_json::from_str(l).expect("one JSON object per line")).collect();
    assert_eq!(rows.len(), 5, "{out}");
    let labels: Vec<_> = rows[..3].iter().map(|r| r["controller"].as_str().unwrap()).collect();
    assert_eq!(labels, ["still", "expert", "expert 20 mm off"]);
    assert_eq!(rows[0]["reset_median"], rows[1]["reset_median"]);
    assert_eq!((rows[0]["pass_present"].as_f64(), rows[1]["pass_present"].as_f64()), (Some(0.0), Some(1.0)));
    for (row, off) in [(&rows[1], 0.0), (&rows[2], 20.0)] {
        let folds = row["folds"].as_array().unwrap();
        assert_eq!(folds.len(), 2, "{row}");
        for f in folds {
            assert_eq!(f["reached"], 1.0, "{f}");
            for key in ["grasp_off_p50_mm", "drop_off_p50_mm"] {
                assert!((f[key].as_f64().unwrap() - off).abs() < 0.5, "{key} {f}");
            }
        }
    }
    let policy = &rows[3];
    assert_eq!((policy["method"].as_str(), policy["episodes"].as_u64()), (Some("dp3"), Some(2)), "{policy}");
    assert_eq!((policy["success"].as_f64(), policy["scenes"].as_str()), (Some(0.0), Some("new T scenes")));
    assert_eq!(policy["folds"].as_array().unwrap().len(), 2, "{policy}");
    assert!(policy["teacher_forced"]["windows"].as_u64().unwrap() > 0, "{policy}");
    assert!(rows[4]["threshold"].as_f64().unwrap() > rows[0]["best_max"].as_f64().unwrap(), "{out}");
    let _ = std::fs::remove_dir_all(&root);
}

/// A trained policy's paths on the same measures as the expert's: one trained for
/// two steps passes nothing, runs to the step limit, and still gets its trace.
#[test]
fn calibrate_traces_a_trained_policy_in_new_and_in_its_demos_scenes() {
    let dir = std::env::temp_dir().join(format!("equibench-calibrate-{}", std::process::id()));
    let run = dir.join("run");
    let data = dir.join("data");
    let (run_s, data_s) = (run.to_str().unwrap(), data.to_str().unwrap());
    let train = ["train", "--task", "calligraphy", "--method", "dp3", "--demos", "2", "--steps", "2"];
    let (ok, _, err) = bench(&[&train[..], &["--run", run_s, "--data", data_s]].concat());
    assert!(ok, "{err}");
    for (scenes, extra) in [("new T scenes", vec![]), ("its demos' T scenes", vec!["--demo-scenes"])] {
        let args = ["calibrate", "--errors", "0", "--tolerance", "0", "--episodes", "3", "--json"];
        let more = ["--method", "dp3", "--demos", "2", "--run", run_s];
        let (ok, out, err) = bench(&[&args[..], &more[..], &extra[..]].concat());
        assert!(ok, "{err}");
        let rows: Vec<serde_json::Value> = out.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
        assert_eq!(rows.len(), 2, "{out}");
        let expert = &rows[0]["path"];
        assert!(expert["reached"].as_f64().unwrap() > 0.9 && expert["lateral_rms_mm"].as_f64().unwrap() < 0.5, "{out}");
        let policy = &rows[1];
        assert_eq!((policy["method"].as_str(), policy["scenes"].as_str()), (Some("dp3"), Some(scenes)));
        // Its demos' scenes are only two.
        assert_eq!(policy["episodes"], if extra.is_empty() { 3 } else { 2 });
        assert_eq!(policy["success"], 0.0);
        let p = &policy["path"];
        assert_eq!(p["steps"], 150, "it never passes, so it runs to the step limit: {p}");
        for k in ["pressed", "reached", "lifted", "strayed", "missed"] {
            assert!((0.0..=1.0).contains(&p[k].as_f64().unwrap()), "{k}: {p}");
        }
        // The ink step by step: the exact expert covers the strokes and passes where it
        // stops; the policy never covers them, so no stop of its would pass.
        let (expert_ink, ink) = (&rows[0]["ink"], &policy["ink"]);
        assert_eq!((expert_ink["covered"].as_f64(), expert_ink["best_stop_passes"].as_f64()), (Some(1.0), Some(1.0)));
        assert_eq!((ink["covered"].as_f64(), ink["best_stop_passes"].as_f64()), (Some(0.0), Some(0.0)), "{ink}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn perf_times_only_the_chosen_methods_and_sizes() {
    let (ok, stdout, err) =
        bench(&["perf", "--only", "policy", "--method", "etseed_no_se3,dp3", "--size", "small", "--json"]);
    assert!(ok, "{err}");
    let configs: Vec<String> = stdout
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).expect("one JSON object per line")["config"].to_string())
        .collect();
    assert_eq!(configs, [r#""dp3 small""#, r#""etseed_no_se3 small""#], "{stdout}");
    let (ok, _, err) = bench(&["perf", "--only", "policy", "--size", "huge"]);
    assert!(!ok && err.contains("huge"), "{err}");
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

#[test]
fn demos_grasps_reports_where_the_first_grasps_lie() {
    let out = scratch("grasps");
    let args = |task: &'static str| {
        ["demos", "--task", task, "--setting", "T", "--count", "3", "--grasps", "--grasp-points", "64", "--out"]
    };
    let (ok, stdout, err) = bench(&[&args("open_bottle_cap")[..], &[out.to_str().unwrap()]].concat());
    assert!(ok, "{err}");
    let report = stdout.lines().nth(1).unwrap_or_default();
    assert!(
        report.starts_with("first grasps of 3 demos (1 arm)") && report.contains("(64 points) is nearest"),
        "{stdout}"
    );
    // The triangle's expert pushes it and never closes its gripper.
    let (ok, _, err) = bench(&[&args("rotate_triangle")[..], &[out.to_str().unwrap()]].concat());
    assert!(!ok && err.contains("demo 0's arm 0 never closes its gripper"), "{err}");
    let (ok, _, err) =
        bench(&["demos", "--task", "open_door", "--setting", "T", "--count", "1", "--grasp-points", "9"]);
    assert!(!ok && err.contains("--grasps"), "{err}");
    let _ = std::fs::remove_dir_all(&out);
}

fn scratch(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("equibench-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

#[test]
fn train_then_eval_with_the_same_cell_finds_the_checkpoint() {
    let root = scratch("train-eval");
    let (data, runs) = (root.join("demos"), root.join("runs"));
    let (data, runs) = (data.to_str().unwrap(), runs.to_str().unwrap());
    let cell = ["--task", "open_door", "--method", "dp3", "--demos", "2", "--seed", "5", "--runs", runs];
    let (ok, out, err) = bench(&[&["train"][..], &cell, &["--steps", "3", "--data", data]].concat());
    assert!(ok, "{err}");
    let run_dir = std::path::PathBuf::from(out.trim());
    assert!(run_dir.join("checkpoint/model.safetensors").is_file(), "{out}");
    // A second train of a finished cell does nothing and says so.
    let (ok, _, err) = bench(&[&["train"][..], &cell, &["--steps", "3", "--data", data]].concat());
    assert!(ok && err.contains("already trained"), "{err}");
    // Without `--steps`, the cell's own schedule: the folder's 3 steps are refused, not extended.
    let (ok, _, err) = bench(&[&["train"][..], &cell, &["--data", data]].concat());
    assert!(
        !ok && err.contains("checkpoint.json") && err.contains("a schedule of 3 steps, the cell's is 6000"),
        "{err}"
    );
    let (ok, out, err) = bench(&[&["eval"][..], &cell, &["--episodes", "2", "--json"]].concat());
    assert!(ok, "{err}");
    let rows: Vec<serde_json::Value> = out.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(rows.len(), 2);
    for (row, setting) in rows.iter().zip(["T", "NP"]) {
        assert_eq!((row["method"].as_str(), row["setting"].as_str()), (Some("dp3"), Some(setting)));
        assert_eq!(
            (row["demos"].as_u64(), row["train_seed"].as_u64(), row["seed"].as_u64()),
            (Some(2), Some(5), Some(5))
        );
        assert!(row["geodesic_mean"].as_f64().unwrap() > 0.0, "{row}");
        assert_eq!(row["episodes"], 2);
    }
    let result = read_json(&run_dir.join("eval.json"));
    assert_eq!(result["settings"][1]["rollouts"].as_array().unwrap().len(), 2);
    assert_eq!(result["checkpoint_step"], 3);
    // `--exec`: a shorter open loop from the same checkpoint, recorded in eval.json; one
    // past the prediction, or for a scripted controller, is refused by name.
    let (ok, _, err) = bench(&[&["eval"][..], &cell, &["--episodes", "1", "--setting", "T", "--exec", "2"]].concat());
    assert!(ok, "{err}");
    let result = read_json(&run_dir.join("eval.json"));
    assert_eq!(result["run"]["horizons"]["exec"], 2, "{result}");
    let (ok, _, err) = bench(&[&["eval"][..], &cell, &["--episodes", "1", "--exec", "16"]].concat());
    assert!(!ok && err.contains("--exec 16") && err.contains("exceeds pred = 16"), "{err}");
    let (ok, _, err) = bench(&["eval", "--task", "open_door", "--method", "expert", "--exec", "4"]);
    assert!(!ok && err.contains("--exec") && err.contains("expert"), "{err}");

    // The same folder named as another method's: the error names checkpoint.json.
    let (ok, _, err) = bench(&[
        "eval",
        "--task",
        "open_door",
        "--method",
        "dp3_aug",
        "--run",
        run_dir.to_str().unwrap(),
        "--episodes",
        "1",
    ]);
    assert!(!ok && err.contains("checkpoint.json") && err.contains("a checkpoint of dp3"), "{err}");
    // The same folder asked to train with another seed.
    let (ok, _, err) = bench(
        &[
            &["train", "--task", "open_door", "--method", "dp3", "--demos", "2", "--seed", "6", "--steps", "3"][..],
            &["--data", data, "--run", run_dir.to_str().unwrap()],
        ]
        .concat(),
    );
    assert!(!ok && err.contains("checkpoint.json") && err.contains("trained with seed 5"), "{err}");
    // The same folder asked to read fewer points: another configuration, refused.
    let points = |n: &str, run: &std::path::Path| {
        bench(
            &[&["train"][..], &cell, &["--steps", "3", "--data", data, "--points", n, "--run", run.to_str().unwrap()]]
                .concat(),
        )
    };
    let (ok, _, err) = points("64", &run_dir);
    assert!(!ok && err.contains("checkpoint.json") && err.contains("another configuration"), "{err}");
    // In a folder of its own it trains a network that reads them, and eval reads as it does.
    let (ok, out, err) = points("64", &root.join("p64"));
    assert!(ok, "{err}");
    let meta = read_json(&std::path::Path::new(out.trim()).join("checkpoint/checkpoint.json"));
    assert_eq!(meta["run"]["model"]["dp3"]["encoder"]["points"], 64, "{meta}");
    // `--steps` past the finished schedule extends it, as asked; the checkpoint names
    // the build that resumed it where another began it (here, as if an older one had).
    let p64 = root.join("p64");
    let json_path = p64.join("checkpoint/checkpoint.json");
    let mut began = read_json(&json_path);
    assert!(began["provenance"].get("resumed_by").is_none(), "{began}");
    began["provenance"]["git_revision"] = "an-older-build".into();
    std::fs::write(&json_path, serde_json::to_string_pretty(&began).unwrap()).unwrap();
    let (ok, _, err) = bench(
        &[&["train"][..], &cell, &["--steps", "4", "--data", data, "--points", "64", "--run", p64.to_str().unwrap()]]
            .concat(),
    );
    assert!(ok && err.contains("resuming") && err.contains("trained"), "{err}");
    let extended = read_json(&json_path);
    assert_eq!(extended["step"], 4, "{extended}");
    // The run's training time adds the extension's to the first process's.
    let seconds = |m: &serde_json::Value| m["provenance"]["train_seconds"].as_f64().unwrap_or(f64::NAN);
    assert!(seconds(&meta) > 0.0 && seconds(&extended) > seconds(&meta), "{meta}\n{extended}");
    let (_, version, _) = bench(&["--version"]);
    let revision = version.trim().trim_end_matches(')').rsplit("git ").next().unwrap().to_string();
    assert_eq!(extended["provenance"]["resumed_by"], serde_json::json!([revision]), "{version}\n{extended}");
    let (ok, _, err) =
        bench(&["eval", "--task", "open_door", "--method", "dp3", "--run", out.trim(), "--episodes", "1"]);
    assert!(ok, "{err}");
    let (ok, _, err) = points("4096", &root.join("p4096"));
    assert!(!ok && err.contains("--points 4096: open_door's clouds hold"), "{err}");
    // A dataset of another task.
    let (ok, tri, err) =
        bench(&["demos", "--task", "rotate_triangle", "--setting", "T", "--count", "2", "--out", data]);
    assert!(ok, "{err}");
    let (ok, _, err) = bench(
        &[
            &["train", "--task", "open_door", "--method", "dp3", "--demos", "2", "--runs", runs][..],
            &["--dataset", tri.trim(), "--seed", "6"],
        ]
        .concat(),
    );
    assert!(!ok && err.contains(tri.trim()) && err.contains("a dataset of rotate_triangle"), "{err}");
    // A truncated checkpoint.
    let weights = run_dir.join("checkpoint/ema.safetensors");
    let bytes = std::fs::read(&weights).unwrap();
    std::fs::write(&weights, &bytes[..100]).unwrap();
    let (ok, _, err) = bench(&[&["eval"][..], &cell, &["--episodes", "1"]].concat());
    assert!(!ok && err.contains("ema.safetensors") && !err.contains("panicked"), "{err}");
    let _ = std::fs::remove_dir_all(&root);
}

/// The JSON file at `p`, named in the panic if it cannot be read.
fn read_json(p: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))).unwrap()
}

/// The rollout records of each setting in `<run>/eval.json`.
fn records(run_dir: &std::path::Path) -> Vec<(String, Vec<serde_json::Value>)> {
    let result = read_json(&run_dir.join("eval.json"));
    let settings = result["settings"].as_array().unwrap();
    settings
        .iter()
        .map(|s| (s["setting"].as_str().unwrap().to_owned(), s["rollouts"].as_array().unwrap().clone()))
        .collect()
}

/// `--setting NP` gives the NP rows of `--setting both` (each episode's noise is its
/// own: `tests/episode_noise.rs` checks batching too).
#[test]
fn eval_of_one_setting_gives_that_settings_rows_of_both() {
    let root = scratch("episode-noise");
    let (data, runs) = (root.join("demos"), root.join("runs"));
    let (data, runs) = (data.to_str().unwrap(), runs.to_str().unwrap());
    let cell = ["--task", "open_door", "--method", "dp3", "--demos", "2", "--seed", "3", "--runs", runs];
    let (ok, out, err) = bench(&[&["train"][..], &cell, &["--steps", "2", "--data", data]].concat());
    assert!(ok, "{err}");
    let run_dir = std::path::PathBuf::from(out.trim());
    let eval = |setting: &str| {
        let (ok, _, err) = bench(&[&["eval"][..], &cell, &["--setting", setting, "--episodes", "4"]].concat());
        assert!(ok, "{err}");
        records(&run_dir)
    };
    let both = eval("both");
    assert_eq!((both[0].0.as_str(), both[1].0.as_str(), both[1].1.len()), ("T", "NP", 4));
    assert_eq!(eval("NP")[0], both[1]);
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn the_equivariant_methods_and_the_controls_train_and_evaluate_from_the_command_line() {
    let root = scratch("equivariant");
    let (data, runs) = (root.join("demos"), root.join("runs"));
    let (data, runs) = (data.to_str().unwrap(), runs.to_str().unwrap());
    let methods = [
        "equibot",
        "etseed",
        "etseed_no_se3",
        "etseed_no_se3_world",
        "etseed_no_eqvdiff",
        "dp3_canon",
        "equibot_etseed_inputs",
    ];
    for method in methods {
        let cell = ["--task", "open_door", "--method", method, "--demos", "2", "--seed", "1", "--runs", runs];
        let (ok, out, err) = bench(&[&["train"][..], &cell, &["--steps", "2", "--data", data]].concat());
        assert!(ok, "{method}: {err}");
        let run_dir = std::path::PathBuf::from(out.trim());
        let meta = read_json(&run_dir.join("checkpoint/checkpoint.json"));
        assert_eq!(meta["run"]["method"], method);
        // Each ablation is ET-SEED with one part swapped (the main method writes neither
        // field); the control is DP3 in another frame.
        let model = &meta["run"]["model"]["etseed"];
        let swapped = match method {
            "dp3_canon" => meta["run"]["model"]["dp3"]["frame"] == "end_effector",
            "equibot_etseed_inputs" => {
                meta["run"]["model"]["equibot"]["encoder"]["points"] == 64 && meta["run"]["horizons"]["obs"] == 1
            }
            "etseed_no_se3" | "etseed_no_se3_world" => {
                let inputs = if method == "etseed_no_se3" { "end_effector" } else { "world" };
                model["backbone"]["point_net"]["inputs"] == inputs && model.get("process").is_none()
            }
            "etseed_no_eqvdiff" => {
                // Its fitted translation range sits beside the normaliser, not in the configuration.
                let range = meta["fitted"]["translation_range"].as_f64().unwrap();
                model.get("backbone").is_none()
                    && model["process"].get("euclidean").is_some()
                    && range > 0.0
                    && range < 1.0
            }
            _ => model.get("backbone").is_none() && model.get("process").is_none(),
        };
        assert!(swapped, "{method}: {model}");
        let (ok, out, err) = bench(&[&["eval"][..], &cell, &["--episodes", "1", "--json"]].concat());
        assert!(ok, "{method}: {err}");
        let rows: Vec<serde_json::Value> = out.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
        assert_eq!(rows.len(), 2, "{out}");
        assert!(rows.iter().all(|r| r["method"] == method && r["geodesic_mean"].as_f64().unwrap() > 0.0), "{out}");
    }
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn appendix_writes_both_experiments_curves_and_figures() {
    let out = std::env::temp_dir().join(format!("equibench-cli-appendix-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let (ok, stdout, err) = bench(&["appendix", "--epochs", "2", "--samples", "8", "--out", out.to_str().unwrap()]);
    assert!(ok, "{err}");
    assert!(
        stdout.contains("single_step (epoch 1 → 2): p1net") && stdout.contains("multi_step (epoch 1 → 2): inv_eqv"),
        "{stdout}"
    );
    for (name, header) in [("single_step", "epoch,p1net,p2net,p3net"), ("multi_step", "epoch,inv_eqv,pure_eqv")] {
        let csv = std::fs::read_to_string(out.join(format!("{name}.csv"))).unwrap();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines[0], header);
        assert_eq!(lines.len(), 3, "{csv}");
        assert!(lines[2].starts_with("2,"));
        assert!(out.join(format!("{name}.png")).is_file() && out.join(format!("{name}.svg")).is_file());
    }
}

#[test]
fn the_report_is_what_bench_report_renders_now() {
    // Cargo runs integration tests from the package root, where the report's paths start.
    let (ok, out, err) = bench(&["report", "--check"]);
    assert!(ok, "results/REPORT.md is stale (run `bench report`): {err}");
    assert!(out.contains("results/REPORT.md: current"), "{out}");
}

#[test]
fn a_report_goes_stale_when_a_cell_it_quotes_changes() {
    let root = scratch("report");
    let cell = "cells/open_door/dp3/n25_s100.json";
    let dest = root.join(cell);
    std::fs::create_dir_all(dest.parent().unwrap()).unwrap();
    std::fs::copy(std::path::Path::new("results/reference/small").join(cell), &dest).unwrap();
    let folder = root.to_str().unwrap();
    let source = root.join("REPORT.in.md");
    std::fs::write(
        &source,
        format!("# A finding\n\nDP3 opens {{{{success T {folder}:open_door/dp3/n25}}}} of the doors.\n\n{{{{bench table --out {folder}}}}}\n"),
    )
    .unwrap();
    let (src, out) = (source.to_str().unwrap(), root.join("REPORT.md"));
    let args = ["report", "--source", src, "--out", out.to_str().unwrap()];
    let (ok, _, err) = bench(&args);
    assert!(ok, "{err}");
    let text = std::fs::read_to_string(&out).unwrap();
    // The seed-100 door cell of `dp3` opens 97 of its 100 T doors.
    assert!(text.contains("DP3 opens 97.0% of the doors."), "{text}");
    assert!(text.starts_with(&format!("<!-- Generated by `bench report` from {src} ")), "{text}");
    assert!(text.contains(&format!("<!-- generated by: bench table --out {folder} -->\n**Table 1")), "{text}");
    let check = [&args[..], &["--check"]].concat();
    let (ok, _, err) = bench(&check);
    assert!(ok, "{err}");
    // One episode's outcome flipped: the quoted number and the table change, the check fails.
    let json = std::fs::read_to_string(&dest).unwrap().replacen("\"success\": true", "\"success\": false", 1);
    std::fs::write(&dest, json).unwrap();
    let (ok, _, err) = bench(&check);
    assert!(!ok && err.contains("first difference at line 4") && err.contains("run `bench report`"), "{err}");
    // A directive that names no cell is an error naming the source's line, and writes nothing.
    std::fs::write(&source, format!("x\n{{{{success T {folder}:open_door/equibot/n25}}}}\n")).unwrap();
    let (ok, _, err) = bench(&args);
    assert!(!ok && err.contains("line 2") && err.contains("no such cell"), "{err}");
    assert_eq!(std::fs::read_to_string(&out).unwrap(), text);
    let _ = std::fs::remove_dir_all(&root);
}
