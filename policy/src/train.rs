//! The training loop every method shares: minibatches of windows (augmented for
//! DP3+Aug), AdamW with the cosine schedule, gradient clipping, the EMA of the
//! weights, a stop on a non-finite loss, and checkpoints that a later run resumes
//! from exactly (each step draws from its own seeded stream).

use crate::augment::{random_transforms, transform_points, transform_poses, workspace_size};
use crate::checkpoint::{self, CheckpointError, CheckpointMeta, CheckpointTensors, FORMAT_VERSION};
use crate::config::RunConfig;
use crate::data::{Batch, DataError, Demos, Fitted, Normalizer, ObsBatch, Windows};
use crate::model::Network;
use crate::optim::{AdamW, clip_grad_norm, ema_decay, ema_update, learning_rate};
use crate::policy::DiffusionPolicy;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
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

/// Checks what the configuration promises against the data (the schedule here, the
/// network in its method's `resolve`), and fits what the run fits on the data: the
/// method's values and DP3+Aug's workspace size. Returns the run with the network
/// reading at most the points the data has.
fn resolve(mut run: RunConfig, demos: &Demos) -> Result<(RunConfig, Fitted), TrainError> {
    let t = &run.train;
    // Zero steps is allowed: the policy as initialised (what an injected regression in CI looks like).
    if t.batch == 0 || t.checkpoint_every == 0 || t.lr.is_nan() || t.lr <= 0.0 {
        return Err(TrainError::Config(format!(
            "batch ({}), checkpoint_every ({}) and lr ({}) must be positive",
            t.batch, t.checkpoint_every, t.lr
        )));
    }
    run.check_method().map_err(TrainError::Config)?;
    let mut fitted = run.model.resolve(demos, run.horizons).map_err(TrainError::Config)?;
    if run.train.augment.is_some() {
        fitted.workspace_size = Some(workspace_size(&demos.cloud));
    }
    Ok((run, fitted))
}

/// Fits the normaliser on the data the network will see: for DP3+Aug, on four
/// augmented copies of every frame, so augmented samples stay near [−1, 1]; in the
/// end effectors' frame, on every training window in it.
fn fit_normalizer(run: &RunConfig, fitted: &Fitted, demos: &Demos, seed: u64) -> Normalizer {
    if run.model.end_effector_frame() {
        return crate::canonical::fit_normalizer(demos, run.horizons, run.model.points());
    }
    let cloud = demos.cloud.narrow(1, 0, run.model.points() as i64);
    let (Some(aug), Some(size)) = (&run.train.augment, fitted.workspace_size) else {
        return Normalizer::fit(&cloud, &demos.state, &demos.action);
    };
    let mut rng = stream(mix(seed) ^ 0xA06, Purpose::Training);
    let (mut clouds, mut states, mut actions) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..4 {
        let (r, t) = random_transforms(aug, size, demos.steps(), &mut rng);
        clouds.push(transform_points(&cloud, &r, &t));
        states.push(transform_poses(&demos.state, &r, &t));
        actions.push(transform_poses(&demos.action, &r, &t));
    }
    Normalizer::fit(&Tensor::cat(&clouds, 0), &Tensor::cat(&states, 0), &Tensor::cat(&actions, 0))
}

/// The network of a run, with a configuration error where the fitted values do not fit it.
fn network(meta: &CheckpointMeta, device: Device, init_seed: u64) -> Result<Network, TrainError> {
    if meta.run.train.augment.is_some() && meta.fitted.workspace_size.is_none() {
        return Err(TrainError::Config("the augmentation has no fitted workspace_size".into()));
    }
    meta.run.network(meta.dim, &meta.normalizer, &meta.fitted, device, init_seed).map_err(TrainError::Config)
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
        let (run, fitted) = resolve(run, &demos)?;
        let normalizer = fit_normalizer(&run, &fitted, &demos, seed);
        let meta = CheckpointMeta {
            format_version: FORMAT_VERSION,
            dim: demos.dim(),
            run,
            normalizer,
            fitted,
            seed,
            step: 0,
            losses: Vec::new(),
            provenance,
        };
        let mut net = network(&meta, device, mix(seed))?;
        net.model.prepare(&demos);
        let ema = match &meta.run.train.ema {
            Some(_) => {
                let mut e = network(&meta, device, mix(seed))?;
                e.vs.copy(&net.vs).expect("same structure");
                Some(e)
            }
            None => None,
        };
        let opt = AdamW::new(net.parameters(), &meta.run.train);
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
        // The fitted values are the checkpoint's: those the weights were trained with.
        let (wanted, _) = resolve(run, &demos)?;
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
        let mut net = network(&meta, device, 0)?;
        net.model.prepare(&demos);
        checkpoint::load_into(&dir.join("model.safetensors"), net.parameters())?;
        let ema = match &meta.run.train.ema {
            Some(_) => {
                let e = network(&meta, device, 0)?;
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
                let size = self.meta.fitted.workspace_size.expect("fitted with the augmentation");
                let (r, t) = random_transforms(aug, size, which.len(), rng);
                Batch {
                    obs: ObsBatch {
                        cloud: transform_points(&batch.obs.cloud, &r, &t),
                        state: transform_poses(&batch.obs.state, &r, &t),
                    },
                    action: transform_poses(&batch.action, &r, &t),
                    frames: batch.frames,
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
    pub fn into_policy(self) -> DiffusionPolicy {
        DiffusionPolicy::from_network(self.meta, self.ema.unwrap_or(self.net))
    }
}
