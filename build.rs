//! Build script of the `bench` binary: link libtorch, and record the git revision
//! that `bench --version` and every result file report.

#[path = "build/libtorch_link.rs"]
mod libtorch_link;

use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    out.status.success().then(|| String::from_utf8_lossy(&out.stdout).trim().to_owned())
}

/// What the binary is built from (beside `.git`): a tracked file here that differs from
/// HEAD makes the revision "-dirty". Result folders are left out, so that a grid writing
/// its tables into a committed folder does not mark the code it runs as changed.
const CODE: [&str; 13] = [
    "Cargo.toml",
    "Cargo.lock",
    "build.rs",
    "build",
    "src",
    "sim",
    "tasks",
    "scripted_demos",
    "policy",
    "results/src",
    "results/Cargo.toml",
    "results/paper_results.csv",
    "python/src",
];

fn main() {
    libtorch_link::emit();
    // Rerun on a commit and on any edit of the code, not only on a commit: a binary built
    // from uncommitted code must not record a clean revision.
    for path in [".git/HEAD", ".git/index", ".git/refs"].iter().chain(&CODE) {
        println!("cargo:rerun-if-changed={path}");
    }
    let revision = match git(&["rev-parse", "--short=12", "HEAD"]) {
        Some(rev) => {
            let status = [&["status", "--porcelain", "--untracked-files=no", "--"][..], &CODE].concat();
            let dirty = git(&status).is_some_and(|s| !s.is_empty());
            if dirty { format!("{rev}-dirty") } else { rev }
        }
        None => "unknown".to_owned(),
    };
    println!("cargo:rustc-env=EQUIBENCH_GIT_REVISION={revision}");
}
