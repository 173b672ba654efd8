//! DP3: the point encoder conditions a 1-D UNet that denoises a normalised chunk
//! of `Tp` actions with Euclidean DDPM (training) and DDIM (sampling). The
//! min-max normaliser is part of the model: it reads and returns world units.

use crate::config::Dp3Config;
use crate::data::{Batch, Normalizer, ObsBatch};
use crate::diffusion::Diffusion;
use crate::horizons::Horizons;
use crate::model::Model;
use crate::nets::{ConditionalUnet1d, Dp3Encoder};
use crate::random::{randn, uniform};
use rand_chacha::ChaCha8Rng;
use tch::{Device, Tensor, nn};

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

    fn condition(&self, obs: &ObsBatch) -> Tensor {
        let n = self.normalizer.normalize_obs(&obs.to_device(self.device));
        self.encoder.forward(&n.cloud, &n.state)
    }
}

impl Model for Dp3 {
    fn loss(&self, batch: &Batch, rng: &mut ChaCha8Rng) -> Tensor {
        let b = batch.obs.batch_size();
        let cond = self.condition(&batch.obs);
        let x0 = self.normalizer.action.normalize(&batch.action.to_device(self.device));
        let noise = randn(rng, &x0.size()).to_device(self.device);
        let t = self.diffusion.timesteps_from_uniform(&uniform(rng, b)).to_device(self.device);
        let noisy = self.diffusion.add_noise(&x0, &noise, &t);
        let out = self.unet.forward(&noisy, &t, &cond);
        (out - self.diffusion.target(&x0, &noise)).square().mean(None)
    }

    fn sample(&self, obs: &ObsBatch, rng: &mut ChaCha8Rng) -> Tensor {
        let b = obs.batch_size() as i64;
        let cond = self.condition(obs);
        let mut x = randn(rng, &[b, self.horizons.pred() as i64, self.dim as i64]).to_device(self.device);
        for t in self.diffusion.ddim_timesteps() {
            let steps = Tensor::full([b], t as i64, (tch::Kind::Int64, self.device));
            let out = self.unet.forward(&x, &steps, &cond);
            x = self.diffusion.ddim_step(&out, t, &x);
        }
        self.normalizer.action.unnormalize(&x)
    }
}
