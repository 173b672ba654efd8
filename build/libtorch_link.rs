//! Linking libtorch into a final binary or test; shared by the build scripts of
//! every package that depends on torch-sys (the root `bench`, `policy`, `tests`).
//!
//! torch-sys's rpath stops at its own crate, so each final binary needs its own;
//! with it, `bench` runs without LD_LIBRARY_PATH. With the CUDA set installed,
//! `libtorch_cuda.so` is forced in: no Rust symbol refers to it, and `--as-needed`
//! would otherwise drop it and leave `--device cuda` reporting no GPU.

pub fn emit() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    let mut cuda = false;
    // torch-sys reports the directory on Linux and macOS (links = "tch").
    if let Ok(lib) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
        // The directory, not the CUDA library itself: a watched file that does not exist
        // (the CPU set) reruns this script, and recompiles its package, on every build.
        // Installing the CUDA set writes into the directory.
        println!("cargo:rerun-if-changed={lib}");
        let cuda_lib = std::path::Path::new(&lib).join("libtorch_cuda.so");
        cuda = cuda_lib.exists();
        if cuda {
            println!("cargo:rustc-link-arg=-Wl,--no-as-needed,-ltorch_cuda,--as-needed");
        }
    }
    println!("cargo:rustc-env=EQUIBENCH_LIBTORCH_CUDA={}", u8::from(cuda));
}
