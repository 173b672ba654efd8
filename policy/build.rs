//! Build script of `policy`: link libtorch (see `libtorch_link.rs`) and compile the
//! fused kernels of `csrc/` against libtorch's headers.

#[path = "../build/libtorch_link.rs"]
mod libtorch_link;

fn main() {
    libtorch_link::emit();
    let sources = [
        "csrc/adamw.cpp",
        "csrc/conv_taps.cpp",
        "csrc/ffi.cpp",
        "csrc/group_norm_mish.cpp",
        "csrc/point_mlp.cpp",
        "csrc/radial.cpp",
        "csrc/tfn.cpp",
        "csrc/vn.cpp",
        "csrc/vn_act.cpp",
    ];
    for source in sources.iter().chain(&["csrc/ffi.h", "csrc/lane_sum.h", "csrc/mish.h"]) {
        println!("cargo:rerun-if-changed={source}");
    }
    let lib = std::env::var("DEP_TCH_LIBTORCH_LIB").expect("torch-sys reports libtorch's directory");
    let include = std::path::Path::new(&lib).join("../include");
    cc::Build::new()
        .cpp(true)
        .files(sources)
        .include(&include)
        .include(include.join("torch/csrc/api/include"))
        .flag("-std=c++17")
        .flag("-D_GLIBCXX_USE_CXX11_ABI=1")
        .flag("-w")
        // So that the kernels' loops vectorise: with errno, `sqrt` is a library call;
        // with trapping floats, GCC does not turn the clamps' branches into selects.
        // Neither changes a value (no reassociation).
        .flag("-fno-math-errno")
        .flag("-fno-trapping-math")
        // Each multiplication and addition rounded apart, as libtorch's operators
        // round them, also in code compiled for a target with fused multiply-add.
        .flag("-ffp-contract=off")
        .opt_level(3)
        .compile("equibench_kernels");
}
