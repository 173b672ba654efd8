//! DP3: the point encoder conditions a 1-D UNet that denoises a normalised chunk
//! of `Tp` actions with Euclidean DDPM (training) and DDIM (sampling). The
//! min-max normaliser is part of the model: it reads and returns world units.

use crate::data::{Batch, Demos, Fitted, Normalizer, ObsBatch};
use crate::diffusion::{Diffusion, DiffusionConfig, Prediction};
use crate::horizons::Horizons;
use crate::model::Model;
use crate::nets::{ConditionalUnet1d, Dp3Encoder, EncoderConfig, UnetConfig};
use crate::random::{Noise, randn, uniform};
use crate::schedule::{AugmentConfig, Preset, Size, TrainConfig};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::{Device, Tensor, nn};

/// The DP3 network and its diffusion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Dp3Config {
    pub encoder: EncoderConfig,
    pub unet: UnetConfig,
    pub diffusion: DiffusionConfig,
    /// Where the network reads and predicts (`dp3` and `dp3_aug` do not write it).
    #[serde(default, skip_serializing_if = "Frame::is_world")]
    pub frame: Frame,
}

/// The frame DP3 reads its inputs and predicts its actions in.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Frame {
    /// The world's, as the official code.
    #[default]
    World,
    /// The end effectors' ([`crate::canonical`]): the control `dp3_canon`.
    EndEffector,
}

impl Frame {
    pub fn is_world(&self) -> bool {
        *self == Frame::World
    }
}

/// DP3's process: DDPM over 100 steps for training, 10 DDIM steps to sample,
/// clean-sample prediction clipped to the normalised range.
pub fn diffusion() -> DiffusionConfig {
    DiffusionConfig {
        train_steps: 100,
        inference_steps: 10,
        prediction: Prediction::Sample,
        clip_sample: true,
        set_alpha_to_one: true,
    }
}

/// DP3's official sizes at `paper` (1024 points, encoder 64/128/256, UNet
/// 512/1024/2048, batch 128, EMA). `small` departs from them to train in minutes on
/// 2 cores: 128 points, encoder 32/64/128, a 32/64/128 UNet, batch 32, 6000 steps at
/// a higher learning rate with gradient clipping; `medium` doubles `small`'s points
/// and widths (256 points, encoder 64/128/256, UNet 64/128/256) on its schedule.
/// All read the clouds' rgb (DP3's `use_pc_color`, off in its defaults): the tasks
/// mark goals by colour (the triangle's target outline) and ET-SEED's network reads
/// rgb, so every method sees the same input. Horizons: observe 2, predict 16, execute 8.
pub fn preset(size: Size) -> Preset<Dp3Config> {
    let horizons = Horizons::new(2, 16, 8).expect("valid");
    let (points, point_dims, down_dims, step_embed, train) = match size {
        Size::Paper => (1024, vec![64, 128, 256], vec![512, 1024, 2048], 128, TrainConfig::paper(128, 1e-4, true)),
        Size::Medium => (256, vec![64, 128, 256], vec![64, 128, 256], 64, TrainConfig::small()),
        Size::Small => (128, vec![32, 64, 128], vec![32, 64, 128], 32, TrainConfig::small()),
    };
    let model = Dp3Config {
        encoder: EncoderConfig { points, point_dims, cloud_out: 64, state_dims: vec![64, 64], use_color: true },
        unet: UnetConfig { down_dims, kernel: 5, groups: 8, step_embed },
        diffusion: diffusion(),
        frame: Frame::World,
    };
    Preset { horizons, model, train }
}

/// `dp3_canon`: DP3's preset reading and predicting in the end effectors' frame
/// ([`crate::canonical`]), a control the paper does not have: exactly equivariant
/// by its frame alone, with DP3's networks and schedule unchanged.
pub fn canonical_preset(size: Size) -> Preset<Dp3Config> {
    let mut p = preset(size);
    p.model.frame = Frame::EndEffector;
    p
}

/// DP3+Aug: DP3's preset trained with the paper's augmentation (each axis turned
/// by up to 90°, offsets of 10% of the workspace).
pub fn augmented_preset(size: Size) -> Preset<Dp3Config> {
    let mut p = preset(size);
    p.train.augment = Some(AugmentConfig { max_angle: std::f64::consts::FRAC_PI_2, offset_fraction: 0.1 });
    p
}

/// Checks `config` against the data and the horizons, and reads at most the points the data has.
pub fn resolve(config: &mut Dp3Config, demos: &Demos, horizons: Horizons) -> Result<Fitted, String> {
    let (levels, multiple) = (config.unet.down_dims.len(), ConditionalUnet1d::horizon_multiple(&config.unet));
    if !horizons.pred().is_multiple_of(multiple) {
        return Err(format!(
            "the prediction horizon {} must divide by {multiple} for a UNet of {levels} levels",
            horizons.pred()
        ));
    }
    if config.unet.down_dims.iter().any(|d| d % config.unet.groups != 0) {
        return Err(format!(
            "UNet widths {:?} must divide by its {} groups",
            config.unet.down_dims, config.unet.groups
        ));
    }
    config.encoder.points = config.encoder.points.min(demos.points());
    Ok(Fitted::default())
}

#[derive(Debug)]
pub struct Dp3 {
    encoder: Dp3Encoder,
    unet: ConditionalUnet1d,
    diffusion: Diffusion,
    normalizer: Normalizer,
    horizons: Horizons,
    dim: usize,
    device: Device,
}

impl Dp3 {
    /// `dim` = D, the width of a state or action row.
    pub fn new(p: nn::Path, config: &Dp3Config, horizons: Horizons, dim: usize, normalizer: Normalizer) -> Self {
        let device = p.device();
        let encoder = Dp3Encoder::new(&p / "encoder", dim, &config.encoder);
        let cond = horizons.obs() * config.encoder.frame_dim();
        Self {
            encoder,
            unet: ConditionalUnet1d::new(&p / "unet", dim, cond, &config.unet),
            diffusion: Diffusion::new(config.diffusion),
            normalizer,
            horizons,
            dim,
            device,
        }
    }

    /// The condition of `obs`: only the points the encoder reads are normalised.
    fn condition(&self, obs: &ObsBatch) -> Tensor {
        let read = ObsBatch { cloud: self.encoder.points_read(&obs.cloud), state: obs.state.shallow_clone() };
        let n = self.normalizer.normalize_obs(&read.to_device(self.device));
        self.encoder.forward(&n.cloud, &n.state)
    }
}

impl Model for Dp3 {
    fn loss(&self, batch: &Batch, rng: &mut ChaCha8Rng) -> Tensor {
        let b = batch.obs.batch_size();
        let cond = self.condition(&batch.obs);
        let x0 = self.normalizer.action.normalize(&batch.action.to_device(self.device));
        let noise = randn(rng, &x0.size()).to_kind(x0.kind()).to_device(self.device);
        let t = self.diffusion.timesteps_from_uniform(&uniform(rng, b)).to_device(self.device);
        let noisy = self.diffusion.add_noise(&x0, &noise, &t);
        let out = self.unet.forward(&noisy, &t, &cond);
        (out - self.diffusion.target(&x0, &noise)).square().mean(None)
    }

    fn sample(&self, obs: &ObsBatch, noise: &mut Noise) -> Tensor {
        let b = obs.batch_size() as i64;
        let cond = self.condition(obs);
        let mut x =
            noise.randn(&[self.horizons.pred() as i64, self.dim as i64]).to_kind(cond.kind()).to_device(self.device);
        for t in self.diffusion.ddim_timesteps() {
            let steps = Tensor::full([b], t as i64, (tch::Kind::Int64, self.device));
            let out = self.unet.forward(&x, &steps, &cond);
            x = self.diffusion.ddim_step(&out, t, &x);
        }
        self.normalizer.action.unnormalize(&x)
    }
}
