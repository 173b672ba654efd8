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
    assert_eq!(commands, ["env", "help"]);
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
