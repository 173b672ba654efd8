//! The build stops with one line naming `scripts/setup` when libtorch is missing
//! or of the wrong version. Builds the guard crate alone, in a scratch target
//! directory, against fake libtorch folders.

use std::path::{Path, PathBuf};
use std::process::Command;

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("equibench-guard-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("lib")).unwrap();
    dir
}

/// Builds `libtorch-guard` with `LIBTORCH = libtorch`; returns success and stderr.
fn build_guard(libtorch: &Path, target: &Path) -> (bool, String) {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR")).join("../Cargo.toml");
    let out = Command::new(cargo)
        .args(["build", "--quiet", "--offline", "-p", "libtorch-guard", "--manifest-path"])
        .arg(manifest)
        .arg("--target-dir")
        .arg(target)
        .env("LIBTORCH", libtorch)
        .env_remove("LIBTORCH_USE_PYTORCH")
        .output()
        .expect("cargo runs");
    (out.status.success(), String::from_utf8_lossy(&out.stderr).into_owned())
}

#[test]
fn missing_wrong_and_right_versions() {
    let target = scratch("target");
    let fake = scratch("libtorch");

    let (ok, err) = build_guard(&fake.join("absent"), &target);
    assert!(!ok);
    let line = err.lines().find(|l| l.contains("libtorch not found")).expect(&err);
    assert!(line.contains("scripts/setup"), "{line}");

    std::fs::write(fake.join("version.py"), "__version__ = '2.12.1+cpu'\n").unwrap();
    let (ok, err) = build_guard(&fake, &target);
    assert!(!ok);
    let line = err.lines().find(|l| l.contains("is PyTorch 2.12.1+cpu")).expect(&err);
    assert!(line.contains("needs 2.13.0") && line.contains("scripts/setup"), "{line}");

    std::fs::write(fake.join("version.py"), "__version__ = '2.13.0+cu130'\n").unwrap();
    std::fs::write(fake.join("lib/libtorch_cpu.so"), "").unwrap();
    let (ok, err) = build_guard(&fake, &target);
    assert!(ok, "{err}");

    let _ = std::fs::remove_dir_all(&target);
    let _ = std::fs::remove_dir_all(&fake);
}
