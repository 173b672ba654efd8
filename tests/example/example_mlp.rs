//! `example_mlp`, the example method of ARCHITECTURE.md's "Adding a method" (compiled in
//! only with the `example` feature; `tests/example_guides.rs` runs it end to end): a
//! behaviour-cloning regressor without diffusion. A per-point MLP max-pooled over the
//! points and the normalised state of each observed frame feed an MLP head that
//! predicts the whole normalised action chunk at once; the loss is its mean squared
//! error. It ignores the sampling noise: one forward pass is its plan.

use crate::data::{Batch, Demos, Fitted, Normalizer, ObsBatch};
use crate::horizons::Horizons;
use crate::model::Model;
use crate::nets::Mlp;
use crate::random::Noise;
use crate::schedule::{Preset, Size, TrainConfig};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::{Device, Tensor, nn};

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExampleMlpConfig {
    /// Points read from each cloud (its first: a farthest-point prefix).
    pub points: usize,
    /// Per-point MLP widths over xyz and rgb; the last is the cloud feature's width.
    pub point_dims: Vec<usize>,
    /// Hidden widths of the head.
    pub head_dims: Vec<usize>,
}

/// Horizons: observe 2, predict 16, execute 8, as DP3. `small`: 128 points, widths
/// 32/64, a 256/256 head, `small`'s schedule; `medium`: 256 points, 64/128, 512/512 on
/// that schedule; `paper`: 1024 points, 64/128/256, 512/512.
pub fn preset(size: Size) -> Preset<ExampleMlpConfig> {
    let horizons = Horizons::new(2, 16, 8).expect("valid");
    let (model, train) = match size {
        Size::Small => (
            ExampleMlpConfig { points: 128, point_dims: vec![32, 64], head_dims: vec![256, 256] },
            TrainConfig::small(),
        ),
        Size::Medium => (
            ExampleMlpConfig { points: 256, point_dims: vec![64, 128], head_dims: vec![512, 512] },
            TrainConfig::small(),
        ),
        Size::Paper => (
            ExampleMlpConfig { points: 1024, point_dims: vec![64, 128, 256], head_dims: vec![512, 512] },
            TrainConfig::paper(128, 1e-4, false),
        ),
    };
    Preset { horizons, model, train }
}

/// Checks `config` and reads at most the points the data has.
pub fn resolve(config: &mut ExampleMlpConfig, demos: &Demos, _: Horizons) -> Result<Fitted, String> {
    if config.point_dims.is_empty() {
        return Err("example_mlp: point_dims must name at least one width".into());
    }
    config.points = config.points.min(demos.points());
    Ok(Fitted::default())
}

#[derive(Debug)]
pub struct ExampleMlp {
    points: i64,
    point_mlp: Mlp,
    head: Mlp,
    normalizer: Normalizer,
    horizons: Horizons,
    dim: usize,
    device: Device,
}

impl ExampleMlp {
    /// `dim` = D, the width of a state or action row.
    pub fn new(p: nn::Path, config: &ExampleMlpConfig, horizons: Horizons, dim: usize, normalizer: Normalizer) -> Self {
        let cloud_dim = *config.point_dims.last().expect("resolved: at least one width");
        let input = horizons.obs() * (cloud_dim + dim);
        let head_dims: Vec<usize> = config.head_dims.iter().copied().chain([horizons.pred() * dim]).collect();
        Self {
            points: config.points as i64,
            device: p.device(),
            point_mlp: Mlp::new(&p / "point", 6, &config.point_dims),
            head: Mlp::new(&p / "head", input, &head_dims),
            normalizer,
            horizons,
            dim,
        }
    }

    /// `obs` (world units) → the normalised chunk `[B, Tp, D]`.
    fn predict(&self, obs: &ObsBatch) -> Tensor {
        let obs = obs.to_device(self.device);
        let n = self.points.min(obs.cloud.size()[2]);
        let obs = ObsBatch { cloud: obs.cloud.narrow(2, 0, n), state: obs.state };
        let obs = self.normalizer.normalize_obs(&obs);
        let b = obs.state.size()[0];
        let cloud = self.point_mlp.forward(&obs.cloud).relu().max_dim(2, false).0; // [B, To, C]
        let features = Tensor::cat(&[cloud, obs.state], 2).reshape([b, -1]);
        self.head.forward(&features).reshape([b, self.horizons.pred() as i64, self.dim as i64])
    }
}

impl Model for ExampleMlp {
    fn loss(&self, batch: &Batch, _: &mut ChaCha8Rng) -> Tensor {
        let target = self.normalizer.action.normalize(&batch.action.to_device(self.device));
        (self.predict(&batch.obs) - target).square().mean(None)
    }

    fn sample(&self, obs: &ObsBatch, _: &mut Noise) -> Tensor {
        self.normalizer.action.unnormalize(&self.predict(obs))
    }
}
