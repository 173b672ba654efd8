//! Choosing where tensors live, and reporting what libtorch can reach.

use std::fmt;
use std::str::FromStr;

/// The `--device` of every command that runs tensors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DeviceChoice {
    #[default]
    Cpu,
    /// The first CUDA device; needs the CUDA set of `scripts/setup --cuda` and a GPU.
    Cuda,
}

impl FromStr for DeviceChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "cpu" => Ok(Self::Cpu),
            "cuda" => Ok(Self::Cuda),
            other => Err(format!("unknown device '{other}' (expected cpu or cuda)")),
        }
    }
}

impl fmt::Display for DeviceChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Cpu => "cpu",
            Self::Cuda => "cuda",
        })
    }
}

#[derive(Debug, thiserror::Error)]
pub enum DeviceError {
    #[error(
        "--device cuda: libtorch sees no CUDA device (built with the CUDA set: {cuda_build}); \
         on a GPU machine run `scripts/setup --cuda`, then rebuild"
    )]
    NoCuda { cuda_build: bool },
}

/// Whether the linked libtorch carries CUDA kernels (the set of `scripts/setup --cuda`).
pub fn cuda_build() -> bool {
    env!("EQUIBENCH_LIBTORCH_CUDA") == "1"
}

impl DeviceChoice {
    /// The tch device, or an error naming the fix when CUDA is asked for and absent.
    pub fn resolve(self) -> Result<tch::Device, DeviceError> {
        match self {
            Self::Cpu => Ok(tch::Device::Cpu),
            Self::Cuda if tch::Cuda::is_available() => Ok(tch::Device::Cuda(0)),
            Self::Cuda => Err(DeviceError::NoCuda { cuda_build: cuda_build() }),
        }
    }
}

/// libtorch's intra-op threads. On this project's 2-core reference machine two
/// threads are erratic (OpenMP spin-waiting) and one is steady, hence the default of 1.
pub fn set_threads(n: usize) {
    tch::set_num_threads(n.max(1) as i32);
}

/// What `bench env` reports about the linked libtorch.
pub fn libtorch_summary() -> String {
    format!(
        "libtorch {} at {} (CUDA kernels: {}; CUDA devices visible: {})",
        libtorch_guard::VERSION,
        libtorch_guard::DIR,
        if cuda_build() { "yes" } else { "no" },
        tch::Cuda::device_count()
    )
}
