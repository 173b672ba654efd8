//! Build script shared by every package that links libtorch into a binary or
//! test (the root `bench`, `policy`, `tests`). torch-sys's rpath stops at its own
//! crate, so each final binary needs its own; with it, `bench` runs without
//! LD_LIBRARY_PATH. With the CUDA set installed, `libtorch_cuda.so` is forced in:
//! no Rust symbol refers to it, and `--as-needed` would otherwise drop it and
//! leave `--device cuda` reporting no GPU.

fn main() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    let Ok(lib) = std::env::var("DEP_TCH_LIBTORCH_LIB") else {
        // torch-sys always reports it on Linux and macOS; without it (doc-only builds) there is nothing to link.
        return;
    };
    println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
    let cuda = std::path::Path::new(&lib).join("libtorch_cuda.so");
    println!("cargo:rerun-if-changed={}", cuda.display());
    if cuda.exists() {
        println!("cargo:rustc-link-arg=-Wl,--no-as-needed,-ltorch_cuda,--as-needed");
    }
}
