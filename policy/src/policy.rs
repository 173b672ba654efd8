//! What rollouts call: a [`Policy`] maps a batch of observation histories — one
//! per running episode — to the actions each episode executes next, so one
//! network call serves many rollouts at once.

use crate::checkpoint::{self, CheckpointError, CheckpointMeta};
use crate::data::ObsBatch;
use crate::horizons::Horizons;
use crate::model::Network;
use rand_chacha::ChaCha8Rng;
use std::path::Path;
use tch::{Device, Tensor};

pub trait Policy {
    fn horizons(&self) -> Horizons;
    /// `obs`: `cloud [B, To, N, 6]`, `state [B, To, D]` (world units, oldest frame
    /// first) → the actions to execute, `[B, Ta, D]` on the CPU: per arm target
    /// position, 6-D rotation (map it back with Gram–Schmidt) and gripper.
    fn act(&mut self, obs: &ObsBatch) -> Tensor;
    /// [`act`](Self::act) with what recordings show of the plan behind it.
    fn plan(&mut self, obs: &ObsBatch) -> Plan {
        let actions = self.act(obs);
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
/// run kept them) and the stream its sampling noise comes from.
pub struct DiffusionPolicy {
    pub meta: CheckpointMeta,
    net: Network,
    rng: ChaCha8Rng,
}

impl DiffusionPolicy {
    /// Loads the last checkpoint of `run_dir` onto `device`; `rng` seeds the sampling noise.
    pub fn load(run_dir: &Path, device: Device, rng: ChaCha8Rng) -> Result<Self, CheckpointError> {
        let dir = checkpoint::find(run_dir).ok_or_else(|| CheckpointError::Missing { path: run_dir.to_owned() })?;
        let meta = checkpoint::read_meta(&dir)?;
        let net = meta
            .run
            .network(meta.dim, &meta.normalizer, &meta.fitted, device, 0)
            .map_err(|what| CheckpointError::Invalid { path: dir.join("checkpoint.json"), what })?;
        let weights = if meta.run.train.ema.is_some() { "ema.safetensors" } else { "model.safetensors" };
        checkpoint::load_into(&dir.join(weights), net.parameters())?;
        Ok(Self { meta, net, rng })
    }

    /// A policy from a network in memory (a trainer's, for tests and perf).
    pub fn from_network(meta: CheckpointMeta, net: Network, rng: ChaCha8Rng) -> Self {
        Self { meta, net, rng }
    }

    /// The full predicted chunk `[B, Tp, D]` on the CPU.
    pub fn predict(&mut self, obs: &ObsBatch) -> Tensor {
        tch::no_grad(|| self.net.model.sample(obs, &mut self.rng)).to_device(Device::Cpu)
    }
}

impl Policy for DiffusionPolicy {
    fn horizons(&self) -> Horizons {
        self.meta.run.horizons
    }

    fn act(&mut self, obs: &ObsBatch) -> Tensor {
        let h = self.horizons();
        self.predict(obs).narrow(1, h.first_exec() as i64, h.exec() as i64)
    }

    fn plan(&mut self, obs: &ObsBatch) -> Plan {
        let h = self.horizons();
        let mut path: Vec<Tensor> = tch::no_grad(|| self.net.model.sample_path(obs, &mut self.rng))
            .iter()
            .map(|t| t.to_device(Device::Cpu))
            .collect();
        let chunk = path.pop().expect("a path ends in its sample");
        Plan { actions: chunk.narrow(1, h.first_exec() as i64, h.exec() as i64), chunk, path }
    }
}
