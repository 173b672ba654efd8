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

/// The sampling noise of one batch of plans: a stream per batch row, so a row's
/// noise is the same whatever else is planned beside it.
pub struct Noise {
    streams: Vec<ChaCha8Rng>,
}

impl Noise {
    /// Row `b` draws from `streams[b]`.
    pub fn new(streams: Vec<ChaCha8Rng>) -> Self {
        Self { streams }
    }

    /// `rows` streams, row `b` keyed by (`seed`, `b`): for tests and timings.
    pub fn seeded(seed: u64, rows: usize) -> Self {
        Self::new((0..rows).map(|b| sim::seeds::plan_stream(seed, b)).collect())
    }

    pub fn rows(&self) -> usize {
        self.streams.len()
    }

    /// Standard normal f32 `[B, shape…]` on the CPU, row `b` from stream `b`.
    pub fn randn(&mut self, shape: &[i64]) -> Tensor {
        let rows: Vec<Tensor> = self.streams.iter_mut().map(|r| randn(r, shape)).collect();
        Tensor::stack(&rows, 0)
    }

    /// [`randn`](Self::randn) shaped like `x` (`[B, …]`).
    pub fn randn_like(&mut self, x: &Tensor) -> Tensor {
        self.randn(&x.size()[1..])
    }
}

/// `n` uniform draws in [0, 1).
pub fn uniform(rng: &mut ChaCha8Rng, n: usize) -> Vec<f64> {
    (0..n).map(|_| rng.r#gen::<f64>()).collect()
}

/// Seeded f64 draws for tests. The test harness runs tests on threads side by side,
/// all drawing from libtorch's one global generator, so `tch::manual_seed` there does
/// not fix what a test sees; a test whose assertion depends on its draw takes it
/// from a stream of its own.
#[cfg(test)]
pub(crate) struct TestDraws(ChaCha8Rng);

#[cfg(test)]
impl TestDraws {
    pub fn new(seed: u64) -> Self {
        use rand::SeedableRng;
        Self(ChaCha8Rng::seed_from_u64(seed))
    }

    /// Standard normal f64 of `shape`.
    pub fn randn(&mut self, shape: &[i64]) -> Tensor {
        let n: i64 = shape.iter().product();
        let v: Vec<f64> = (0..n).map(|_| self.0.sample(StandardNormal)).collect();
        Tensor::from_slice(&v).reshape(shape)
    }

    /// Uniform f64 in [0, 1) of `shape`.
    pub fn rand(&mut self, shape: &[i64]) -> Tensor {
        let n: i64 = shape.iter().product();
        Tensor::from_slice(&uniform(&mut self.0, n as usize)).reshape(shape)
    }
}
