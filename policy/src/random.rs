//! Random tensors drawn from the project's seeded ChaCha streams rather than
//! libtorch's global generator, so a training step or a plan depends on its
//! stream alone (and a resumed run draws what an uninterrupted one would).

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use tch::Tensor;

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
