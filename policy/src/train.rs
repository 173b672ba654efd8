//! The training loop every method shares: minibatches of windows (augmented for
//! DP3+Aug), AdamW with the cosine schedule, gradient clipping, the EMA of the
//! weights, a stop on a non-finite loss, and checkpoints that a later run resumes
//! from exactly (each step draws from its own seeded stream).

use crate::augment::{random_transforms, transform_points, transform_poses, workspace_size};
use crate::checkpoint::{self, CheckpointError, CheckpointMeta, CheckpointTensors, FORMAT_VERSION};
use crate::config::{Method, ModelConfig, RunConfig};
use crate::data::{Batch, DataError, Demos, Normalizer, ObsBatch, Windows};
use crate::diffusion::Prediction;
use crate::equibot::fit_target_norm;
use crate::etseed::{EtseedBackbone, EtseedProcess, fit_translation_range};
use crate::model::Network;
use crate::nets::ConditionalUnet1d;
use crate::optim::{AdamW, clip_grad_norm, ema_decay, ema_update, learning_rate};
use crate::policy::DiffusionPolicy;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use sim::arm_row::WIDTH as ARM_DIM;
use sim::seeds::{Purpose, mix, stream};
use std::path::Path;
use tch::{Device, Tensor};

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(transparent)]
    Data(#[from] DataError),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error(
        "training stopped at step {step}: the loss is {loss} (lower the learning rate, or check the data for outliers)"
    )]
    NonFiniteLoss { step: usize, loss: f64 },
    #[error("configuration: {0}")]
    Config(String),
}

/// Steps per logged mean loss.
pub const LOSS_INTERVAL: usize = 50;

pub struct Trainer {
    pub meta: CheckpointMeta,
    pub net: Network,
    pub ema: Option<Network>,
    opt: AdamW,
    demos: Demos,
    windows: Windows,
    pending: (f64, usize),
}

/// The stream of training step `step` of a run seeded with `seed`.
fn step_stream(seed: u64, step: usize) -> ChaCha8Rng {
    stream(mix(seed).wrapping_add(step as u64), Purpose::Training)
}

/// Checks what the configuration promises against the data, and resolves the
/// values derived from it (points read, workspace size, EquiBot's target norm).
fn resolve(mut run: RunConfig, demos: &Demos) -> Result<RunConfig, TrainError> {
    let t = &run.train;
    // Zero steps is allowed: the policy as initialised (what an injected regression in CI looks like).
    if t.batch == 0 || t.checkpoint_every == 0 || t.lr.is_nan() || t.lr <= 0.0 {
        return Err(TrainError::Config(format!(
            "batch ({}), checkpoint_every ({}) and lr ({}) must be positive",
            t.batch, t.checkpoint_every, t.lr
        )));
    }
    let (levels, multiple) = match &run.model {
        ModelConfig::Dp3(m) => (m.unet.down_dims.len(), ConditionalUnet1d::horizon_multiple(&m.unet)),
        ModelConfig::Equibot(m) => (m.unet.down_dims.len(), m.unet.horizon_multiple()),
        ModelConfig::Etseed(_) => (0, 1),
    };
    if !run.horizons.pred().is_multiple_of(multiple) {
        return Err(TrainError::Config(format!(
            "the prediction horizon {} must divide by {multiple} for a UNet of {levels} levels",
            run.horizons.pred(),
        )));
    }
    let wanted_model = match run.method {
        Method::Dp3 | Method::Dp3Aug => matches!(run.model, ModelConfig::Dp3(_)),
        Method::Equibot => matches!(run.model, ModelConfig::Equibot(_)),
        Method::Etseed | Method::EtseedNoSe3 | Method::EtseedNoEqvdiff => match &run.model {
            ModelConfig::Etseed(m) => {
                let point_net = matches!(m.backbone, EtseedBackbone::PointNet(_));
                let euclidean = matches!(m.process, EtseedProcess::Euclidean(_));
                (point_net, euclidean) == (run.method == Method::EtseedNoSe3, run.method == Method::EtseedNoEqvdiff)
            }
            _ => false,
        },
    };
    if !wanted_model {
        return Err(TrainError::Config(format!("method {} cannot train this network configuration", run.method)));
    }
    // The equivariant methods read each arm's row as vectors and a gripper.
    let per_arm = matches!(run.model, ModelConfig::Equibot(_) | ModelConfig::Etseed(_));
    if per_arm && !demos.dim().is_multiple_of(ARM_DIM) {
        return Err(TrainError::Config(format!(
            "{} reads rows of {ARM_DIM} numbers per arm; the data has {}",
            run.method,
            demos.dim()
        )));
    }
    let points = demos.points();
    match &mut run.model {
        ModelConfig::Dp3(m) => {
            if m.unet.down_dims.iter().any(|d| d % m.unet.groups != 0) {
                return Err(TrainError::Config(format!(
                    "UNet widths {:?} must divide by its {} groups",
                    m.unet.down_dims, m.unet.groups
                )));
            }
            m.encoder.points = m.encoder.points.min(points);
        }
        ModelConfig::Equibot(m) => {
            if m.diffusion.inference_steps != m.diffusion.train_steps || m.diffusion.prediction != Prediction::Epsilon {
                return Err(TrainError::Config(
                    "EquiBot samples by DDPM over every training step with epsilon prediction".into(),
                ));
            }
            m.encoder.points = m.encoder.points.min(points);
            m.target_norm = fit_target_norm(&demos.cloud.narrow(1, 0, m.encoder.points as i64), &demos.action);
        }
        ModelConfig::Etseed(m) => {
            if m.diffusion.steps < 2 || !(0.0..=1.0).contains(&m.equivariant_probability) || m.knn == 0 {
                return Err(TrainError::Config(format!(
                    "ET-SEED needs K ≥ 2 (got {}), knn ≥ 1 (got {}) and an equivariant probability in [0, 1] (got {})",
                    m.diffusion.steps, m.knn, m.equivariant_probability
                )));
            }
            m.points = m.points.min(points);
            if let EtseedProcess::Euclidean(e) = &mut m.process {
                let d = e.diffusion;
                if d.inference_steps == 0 || !d.train_steps.is_multiple_of(d.inference_steps) {
                    return Err(TrainError::Config(format!(
                        "the Euclidean process's DDIM steps ({}) must divide its training steps ({})",
                        d.inference_steps, d.train_steps
                    )));
                }
                let (state, action) = Windows::new(&demos.episode_ends, run.horizons).states_and_actions(demos);
                e.translation_range = fit_translation_range(&state, &action);
            }
        }
    }
    if let Some(aug) = &mut run.train.augment {
        aug.workspace_size = workspace_size(&demos.cloud);
    }
    Ok(run)
}

/// Fits the normaliser on the data the network will see: for DP3+Aug, on four
/// augmented copies of every frame, so augmented samples stay near [−1, 1].
fn fit_normalizer(run: &RunConfig, demos: &Demos, seed: u64) -> Normalizer {
    let cloud = demos.cloud.narrow(1, 0, run.model.points() as i64);
    let Some(aug) = &run.train.augment else {
        return Normalizer::fit(&cloud, &demos.state, &demos.action);
    };
    let mut rng = stream(mix(seed) ^ 0xA06, Purpose::Training);
    let (mut clouds, mut states, mut actions) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..4 {
        let (r, t) = random_transforms(aug, demos.steps(), &mut rng);
        clouds.push(transform_points(&cloud, &r, &t));
        states.push(transform_poses(&demos.state, &r, &t));
        actions.push(transform_poses(&demos.action, &r, &t));
    }
    Normalizer::fit(&Tensor::cat(&clouds, 0), &Tensor::cat(&states, 0), &Tensor::cat(&actions, 0))
}

impl Trainer {
    /// A fresh run of `run` on `demos`, initialised from `seed`.
    pub fn new(
        run: RunConfig,
        demos: Demos,
        seed: u64,
        device: Device,
        provenance: serde_json::Value,
    ) -> Result<Self, TrainError> {
        let run = resolve(run, &demos)?;
        let normalizer = fit_normalizer(&run, &demos, seed);
        let net = Network::build(&run, demos.dim(), &normalizer, device, mix(seed));
        let ema = run.train.ema.as_ref().map(|_| {
            let mut e = Network::build(&run, demos.dim(), &normalizer, device, mix(seed));
            e.vs.copy(&net.vs).expect("same structure");
            e
        });
        let opt = AdamW::new(net.parameters(), &run.train);
        let meta = CheckpointMeta {
            format_version: FORMAT_VERSION,
            dim: demos.dim(),
            run,
            normalizer,
            seed,
            step: 0,
            losses: Vec::new(),
            provenance,
        };
        let windows = Windows::new(&demos.episode_ends, meta.run.horizons);
        Ok(Self { meta, net, ema, opt, demos, windows, pending: (0.0, 0) })
    }

    /// Continues the run checkpointed in `run_dir`. `run` is what the caller asks
    /// for: it must equal the checkpoint's, except for the number of steps (a
    /// run may be extended).
    pub fn resume(run_dir: &Path, run: RunConfig, demos: Demos, device: Device) -> Result<Self, TrainError> {
        let dir = checkpoint::find(run_dir).ok_or_else(|| CheckpointError::Missing { path: run_dir.to_owned() })?;
        let mut meta = checkpoint::read_meta(&dir)?;
        let json = dir.join("checkpoint.json");
        let mut wanted = resolve(run, &demos)?;
        if let (Some(w), Some(m)) = (&mut wanted.train.augment, &meta.run.train.augment) {
            // Resolved from the same data, but compared without float noise.
            if (w.workspace_size - m.workspace_size).abs() < 1e-9 {
                w.workspace_size = m.workspace_size;
            }
        }
        let mut stored = meta.run.clone();
        stored.train.steps = wanted.train.steps;
        if stored != wanted {
            return Err(CheckpointError::Invalid {
                path: json,
                what: format!(
                    "was trained with another configuration:\n  checkpoint: {}\n  requested:  {}\n(train into another folder, or remove this one)",
                    serde_json::to_string(&stored).expect("serialisable"),
                    serde_json::to_string(&wanted).expect("serialisable")
                ),
            }
            .into());
        }
        if meta.dim != demos.dim() {
            return Err(CheckpointError::Invalid {
                path: json,
                what: format!("rows of width {}, the data has {}", meta.dim, demos.dim()),
            }
            .into());
        }
        meta.run.train.steps = wanted.train.steps;
        let net = Network::build(&meta.run, meta.dim, &meta.normalizer, device, 0);
        checkpoint::load_into(&dir.join("model.safetensors"), net.parameters())?;
        let ema = match &meta.run.train.ema {
            Some(_) => {
                let e = Network::build(&meta.run, meta.dim, &meta.normalizer, device, 0);
                checkpoint::load_into(&dir.join("ema.safetensors"), e.parameters())?;
                Some(e)
            }
            None => None,
        };
        let mut opt = AdamW::new(net.parameters(), &meta.run.train);
        checkpoint::load_into(&dir.join("optimizer.safetensors"), &opt.named_moments(net.parameters()))?;
        opt.step = meta.step;
        let windows = Windows::new(&demos.episode_ends, meta.run.horizons);
        Ok(Self { meta, net, ema, opt, demos, windows, pending: (0.0, 0) })
    }

    pub fn step_count(&self) -> usize {
        self.meta.step
    }

    pub fn done(&self) -> bool {
        self.meta.step >= self.meta.run.train.steps
    }

    /// The training batch of the current step (augmented for DP3+Aug), from its own stream.
    fn batch(&self, rng: &mut ChaCha8Rng) -> Batch {
        let n = self.windows.len();
        let which: Vec<i64> = (0..self.meta.run.train.batch).map(|_| rng.gen_range(0..n) as i64).collect();
        let batch = self.windows.batch(&self.demos, &which);
        match &self.meta.run.train.augment {
            None => batch,
            Some(aug) => {
                let (r, t) = random_transforms(aug, which.len(), rng);
                Batch {
                    obs: ObsBatch {
                        cloud: transform_points(&batch.obs.cloud, &r, &t),
                        state: transform_poses(&batch.obs.state, &r, &t),
                    },
                    action: transform_poses(&batch.action, &r, &t),
                }
            }
        }
    }

    /// One optimisation step; returns its loss.
    pub fn step(&mut self) -> Result<f64, TrainError> {
        let step = self.meta.step;
        let mut rng = step_stream(self.meta.seed, step);
        let batch = self.batch(&mut rng);
        let loss = self.net.model.loss(&batch, &mut rng);
        let value = loss.double_value(&[]);
        if !value.is_finite() {
            return Err(TrainError::NonFiniteLoss { step, loss: value });
        }
        let params = self.net.parameters();
        for (_, p) in params {
            let mut g = p.grad();
            if g.defined() {
                let _ = g.zero_();
            }
        }
        loss.backward();
        let train = &self.meta.run.train;
        if let Some(max) = train.grad_clip {
            clip_grad_norm(params, max);
        }
        self.opt.update(params, learning_rate(train, step));
        if let (Some(ema), Some(cfg)) = (&self.ema, &train.ema) {
            ema_update(ema.parameters(), params, ema_decay(cfg, step));
        }
        self.meta.step += 1;
        self.pending.0 += value;
        self.pending.1 += 1;
        if self.pending.1 == LOSS_INTERVAL || self.done() {
            self.meta.losses.push((self.meta.step, self.pending.0 / self.pending.1 as f64));
            self.pending = (0.0, 0);
        }
        Ok(value)
    }

    /// Whether the step just done should be checkpointed.
    pub fn checkpoint_due(&self) -> bool {
        self.meta.step.is_multiple_of(self.meta.run.train.checkpoint_every) || self.done()
    }

    pub fn save(&self, run_dir: &Path) -> Result<(), TrainError> {
        let params = self.net.parameters();
        let tensors = CheckpointTensors {
            model: params,
            ema: self.ema.as_ref().map(|e| e.parameters()),
            optimizer: self.opt.named_moments(params),
        };
        Ok(checkpoint::save(run_dir, &self.meta, &tensors)?)
    }

    /// The trained policy: the EMA weights when the run keeps them, as evaluation uses.
    pub fn into_policy(self, rng: ChaCha8Rng) -> DiffusionPolicy {
        DiffusionPolicy::from_network(self.meta, self.ema.unwrap_or(self.net), rng)
    }
}
