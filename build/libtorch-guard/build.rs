//! Checks that `LIBTORCH` (set through `.cargo/config.toml`) holds PyTorch
//! `REQUIRED`, as `scripts/setup` installs it, and records what it found for
//! `bench env`. torch-sys checks `build-version` itself, but not `version.py`
//! (a pip install) nor the presence of the libraries; this crate has no
//! dependencies, so its check usually runs before torch-sys compiles its C++.

use std::path::Path;

const REQUIRED: &str = "2.13.0";
const FIX: &str = "run `scripts/setup` (or `scripts/setup --cuda`) from the repository root";

fn main() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    println!("cargo:rerun-if-env-changed=LIBTORCH_USE_PYTORCH");
    if std::env::var_os("LIBTORCH_USE_PYTORCH").is_some() {
        // torch-sys asks Python for the version and checks it itself.
        println!("cargo:rustc-env=EQUIBENCH_LIBTORCH_VERSION={REQUIRED}");
        println!("cargo:rustc-env=EQUIBENCH_LIBTORCH_DIR=(the Python environment's torch)");
        return;
    }
    let Some(libtorch) = std::env::var_os("LIBTORCH") else {
        fail("LIBTORCH is not set (.cargo/config.toml sets it)");
    };
    let libtorch = Path::new(&libtorch);
    // A pip install carries version.py; a standalone libtorch archive, build-version.
    let version_py = libtorch.join("version.py");
    let build_version = libtorch.join("build-version");
    println!("cargo:rerun-if-changed={}", version_py.display());
    println!("cargo:rerun-if-changed={}", build_version.display());
    println!("cargo:rerun-if-changed={}", libtorch.join("lib").display());
    let found = if let Ok(text) = std::fs::read_to_string(&version_py) {
        text.lines()
            .find_map(|l| l.strip_prefix("__version__ = "))
            .map(|v| v.trim_matches(|c| c == '\'' || c == '"').to_owned())
    } else {
        std::fs::read_to_string(&build_version).ok().map(|v| v.trim().to_owned())
    };
    let Some(found) = found else {
        fail(&format!("libtorch not found at {}", libtorch.display()));
    };
    if found.starts_with("missing") {
        fail("libtorch is not installed"); // LIBTORCH is still build/no-libtorch
    }
    let base = found.split('+').next().unwrap_or_default();
    if base != REQUIRED {
        fail(&format!("libtorch at {} is PyTorch {found}; tch 0.26 needs {REQUIRED}", libtorch.display()));
    }
    if !libtorch.join("lib").join("libtorch_cpu.so").exists() {
        fail(&format!("libtorch at {} has no lib/libtorch_cpu.so", libtorch.display()));
    }
    println!("cargo:rustc-env=EQUIBENCH_LIBTORCH_VERSION={found}");
    println!("cargo:rustc-env=EQUIBENCH_LIBTORCH_DIR={}", libtorch.display());
}

fn fail(why: &str) -> ! {
    eprintln!("error: {why}: {FIX}");
    std::process::exit(1);
}
