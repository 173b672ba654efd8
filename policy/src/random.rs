//! Random tensors drawn from the project's seeded ChaCha streams rather than
//! libtorch's global generator, so a training step or a plan depends on its
//! stream alone (and a resumed run draws what an uninterrupted one would).

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use std::sync::Mutex;
use tch::Tensor;

/// Guards libtorch's global generator, which tch's layers draw their initial
/// weights from.
static TORCH_GENERATOR: Mutex<()> = Mutex::new(());

/// Runs `f` with libtorch's global generator seeded by `seed`, holding a
/// process-wide lock: without it, two threads building networks at once (test
/// harness threads, grid workers) interleave their draws and the same seed
/// initialises differently from run to run.
pub fn with_torch_seed<R>(seed: u64, f: impl FnOnce() -> R) -> R {
    let _guard = TORCH_GENERATOR.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    tch::manual_seed(seed as i64);
    f()
}

pub fn normal(rng: &mut ChaCha8Rng) -> f64 {
    rng.sample(StandardNormal)
}

/// Standard normal f32 tensor of `shape`, on the CPU.
pub fn randn(rng: &mut ChaCha8Rng, shape: &[i64]) -> Tensor {
    let n: i64 = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|_| rng.sample::<f32, _>(StandardNormal)).collect();
    Tensor::from_slice(&v).reshape(shape)
}

/// `n` uniform draws in [0, 1).
pub fn uniform(rng: &mut ChaCha8Rng, n: usize) -> Vec<f64> {
    (0..n).map(|_| rng.r#gen::<f64>()).collect()
}
