//! What rollouts call: a [`Policy`] maps a batch of observation histories — one
//! per running episode — to the actions each episode executes next, so one
//! network call serves many rollouts at once.

use crate::checkpoint::{self, CheckpointError, CheckpointMeta};
use crate::data::ObsBatch;
use crate::horizons::{Horizons, HorizonsError};
use crate::model::Network;
use crate::random::Noise;
use std::path::Path;
use tch::{Device, Tensor};

pub trait Policy {
    fn horizons(&self) -> Horizons;
    /// `obs`: `cloud [B, To, N, 6]`, `state [B, To, D]` (world units, oldest frame
    /// first) → the actions to execute, `[B, Ta, D]` on the CPU: per arm target
    /// position, 6-D rotation (map it back with Gram–Schmidt) and gripper. Row `b`
    /// draws its sampling noise from `noise`'s stream `b` (one stream per row).
    fn act(&mut self, obs: &ObsBatch, noise: &mut Noise) -> Tensor;
    /// [`act`](Self::act) with what recordings show of the plan behind it.
    fn plan(&mut self, obs: &ObsBatch, noise: &mut Noise) -> Plan {
        let actions = self.act(obs, noise);
        Plan { chunk: actions.shallow_clone(), actions, path: Vec::new() }
    }
}

/// One plan for a batch of episodes, on the CPU.
pub struct Plan {
    /// What the episodes execute, `[B, Ta, D]` (as [`Policy::act`]).
    pub actions: Tensor,
    /// The whole predicted chunk `[B, Tp, D]`.
    pub chunk: Tensor,
    /// The chunks the sampler passed through, noisiest first, each `[B, Tp, D]`
    /// (ET-SEED's denoising poses; empty for the other methods).
    pub path: Vec<Tensor>,
}

/// A trained diffusion policy: a network with its weights (the EMA ones when the
/// run kept them). Its sampling noise comes with each call, a stream per episode.
pub struct DiffusionPolicy {
    pub meta: CheckpointMeta,
    net: Network,
}

impl DiffusionPolicy {
    /// Loads the last checkpoint of `run_dir` onto `device`.
    pub fn load(run_dir: &Path, device: Device) -> Result<Self, CheckpointError> {
        let dir = checkpoint::find(run_dir).ok_or_else(|| CheckpointError::Missing { path: run_dir.to_owned() })?;
        let meta = checkpoint::read_meta(&dir)?;
        let net = meta
            .run
            .network(meta.dim, &meta.normalizer, &meta.fitted, device, 0)
            .map_err(|what| CheckpointError::Invalid { path: dir.join("checkpoint.json"), what })?;
        let weights = if meta.run.train.ema.is_some() { "ema.safetensors" } else { "model.safetensors" };
        checkpoint::load_into(&dir.join(weights), net.parameters())?;
        Ok(Self { meta, net })
    }

    /// This policy executing `exec` actions of each predicted chunk before it plans
    /// again, instead of its run's: an evaluation choice (a shorter open loop), the
    /// network and what it predicts unchanged. Fails where `exec` would run past the
    /// prediction.
    pub fn with_exec(mut self, exec: usize) -> Result<Self, HorizonsError> {
        let h = self.meta.run.horizons;
        self.meta.run.horizons = Horizons::new(h.obs(), h.pred(), exec)?;
        Ok(self)
    }

    /// A policy from a network in memory (a trainer's, for tests and perf).
    pub fn from_network(meta: CheckpointMeta, net: Network) -> Self {
        Self { meta, net }
    }

    /// The network's [`Model::chain_diagnosis`] of `batch`, without gradients.
    pub fn chain_diagnosis(
        &self,
        batch: &crate::data::Batch,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Option<crate::etseed::ChainDiagnosis> {
        tch::no_grad(|| self.net.model.chain_diagnosis(batch, rng))
    }

    /// The full predicted chunk `[B, Tp, D]` on the CPU.
    pub fn predict(&mut self, obs: &ObsBatch, noise: &mut Noise) -> Tensor {
        check_rows(obs, noise);
        tch::no_grad(|| self.net.model.sample(obs, noise)).to_device(Device::Cpu)
    }
}

/// A stream per batch row, or some rows would share (or lack) noise.
fn check_rows(obs: &ObsBatch, noise: &Noise) {
    assert_eq!(noise.rows(), obs.batch_size(), "one noise stream per planned episode");
}

impl Policy for DiffusionPolicy {
    fn horizons(&self) -> Horizons {
        self.meta.run.horizons
    }

    fn act(&mut self, obs: &ObsBatch, noise: &mut Noise) -> Tensor {
        let h = self.horizons();
        self.predict(obs, noise).narrow(1, h.first_exec() as i64, h.exec() as i64)
    }

    fn plan(&mut self, obs: &ObsBatch, noise: &mut Noise) -> Plan {
        let h = self.horizons();
        check_rows(obs, noise);
        let mut path: Vec<Tensor> =
            tch::no_grad(|| self.net.model.sample_path(obs, noise)).iter().map(|t| t.to_device(Device::Cpu)).collect();
        let chunk = path.pop().expect("a path ends in its sample");
        Plan { actions: chunk.narrow(1, h.first_exec() as i64, h.exec() as i64), chunk, path }
    }
}
