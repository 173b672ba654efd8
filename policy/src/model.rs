//! The seam between the shared machinery (training, checkpoints, inference) and
//! the methods: a [`Model`] turns a batch into a loss and observations into
//! action chunks; a [`Network`] is a model with the `VarStore` that owns its weights.

use crate::config::{ModelConfig, RunConfig};
use crate::data::{Batch, Normalizer, ObsBatch};
use crate::dp3::Dp3;
use crate::equibot::Equibot;
use crate::etseed::Etseed;
use rand_chacha::ChaCha8Rng;
use tch::{Device, Tensor, nn};

/// A method's network. Every method reads and returns world units; what a
/// method normalises, canonicalises or augments inside is its own affair.
pub trait Model {
    /// The scalar training loss of `batch` (on the CPU or the model's device),
    /// drawing the diffusion noise and timesteps from `rng`.
    fn loss(&self, batch: &Batch, rng: &mut ChaCha8Rng) -> Tensor;
    /// A predicted chunk `[B, Tp, D]` (world units, on the model's device) for `obs`.
    fn sample(&self, obs: &ObsBatch, rng: &mut ChaCha8Rng) -> Tensor;
    /// [`sample`](Self::sample) with the chunks it passed through, noisiest first,
    /// the sample last (each `[B, Tp, D]`), for recordings. Methods whose intermediate
    /// samples are not poses return the sample alone.
    fn sample_path(&self, obs: &ObsBatch, rng: &mut ChaCha8Rng) -> Vec<Tensor> {
        vec![self.sample(obs, rng)]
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
    /// The network of `run` for rows of width `dim`, its weights initialised from
    /// `init_seed` (see [`crate::random::with_torch_seed`]).
    pub fn build(run: &RunConfig, dim: usize, normalizer: &Normalizer, device: Device, init_seed: u64) -> Self {
        let vs = nn::VarStore::new(device);
        let model: Box<dyn Model> = crate::random::with_torch_seed(init_seed, || {
            let p = vs.root();
            match &run.model {
                ModelConfig::Dp3(m) => {
                    Box::new(Dp3::new(p, m, run.horizons, dim, normalizer.clone())) as Box<dyn Model>
                }
                // EquiBot's canonicalisation takes the place of the min-max normaliser,
                // whose per-channel scaling no rotation commutes with.
                ModelConfig::Equibot(m) => Box::new(Equibot::new(p, m, run.horizons, dim)),
                ModelConfig::Etseed(m) => Box::new(Etseed::new(p, m, run.horizons, dim)),
            }
        });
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
