//! The seam between the shared machinery (training, checkpoints, inference) and
//! the methods: a [`Model`] turns a batch into a loss and observations into
//! action chunks; a [`Network`] is a model with the `VarStore` that owns its
//! weights (built from a run's configuration by `config::RunConfig::network`).

use crate::data::{Batch, Demos, ObsBatch};
use crate::random::Noise;
use rand_chacha::ChaCha8Rng;
use tch::{Tensor, nn};

/// A method's network. Every method reads and returns world units; what a
/// method normalises, canonicalises or augments inside is its own affair.
pub trait Model {
    /// The scalar training loss of `batch` (on the CPU or the model's device),
    /// drawing the diffusion noise and timesteps from `rng`.
    fn loss(&self, batch: &Batch, rng: &mut ChaCha8Rng) -> Tensor;
    /// Precomputes what the loss would otherwise compute from the training data alone,
    /// every step again (EquiBot: each step's kNN graph); called once, before training
    /// on `demos`, and read back through [`Batch::frames`].
    fn prepare(&mut self, _demos: &Demos) {}
    /// A predicted chunk `[B, Tp, D]` (world units, on the model's device) for `obs`,
    /// batch row `b`'s sampling noise drawn from `noise`'s stream `b` alone.
    fn sample(&self, obs: &ObsBatch, noise: &mut Noise) -> Tensor;
    /// [`sample`](Self::sample) with the chunks it passed through, noisiest first,
    /// the sample last (each `[B, Tp, D]`), for recordings. Methods whose intermediate
    /// samples are not poses return the sample alone.
    fn sample_path(&self, obs: &ObsBatch, noise: &mut Noise) -> Vec<Tensor> {
        vec![self.sample(obs, noise)]
    }
    /// ET-SEED's SE(3) chain measured on training windows ([`crate::etseed::ChainDiagnosis`]);
    /// `None` for the models without one.
    fn chain_diagnosis(&self, _batch: &Batch, _rng: &mut ChaCha8Rng) -> Option<crate::etseed::ChainDiagnosis> {
        None
    }
}

pub struct Network {
    pub vs: nn::VarStore,
    pub model: Box<dyn Model>,
    /// The VarStore's variables sorted by name, listed once: the optimiser, the EMA
    /// and the checkpoints walk them in this order every step.
    parameters: Vec<(String, Tensor)>,
}

impl Network {
    /// `model`, whose weights live in `vs`.
    pub fn new(vs: nn::VarStore, model: Box<dyn Model>) -> Self {
        let mut parameters: Vec<_> = vs.variables().into_iter().collect();
        parameters.sort_by(|a, b| a.0.cmp(&b.0));
        Self { vs, model, parameters }
    }

    /// Parameters, sorted by name: `(name, tensor)`; the tensors share the VarStore's storage.
    pub fn parameters(&self) -> &[(String, Tensor)] {
        &self.parameters
    }

    pub fn parameter_count(&self) -> i64 {
        self.parameters.iter().map(|(_, t)| t.numel() as i64).sum()
    }
}
