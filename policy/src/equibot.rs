//! EquiBot (Yang et al., 2024): a SIM(3)-equivariant diffusion policy.
//!
//! - Canonicalisation: each observed cloud is centred on its centroid and divided
//!   by its scale (the mean distance of its points to the centroid, over the
//!   fitted `target_norm`); the state and the actions use the last observation
//!   frame's centroid and scale for their positions, and keep their directions
//!   (the two rotation columns) as they are. Translation and scale are thereby
//!   removed exactly; what is left is a rotation, which every layer commutes with.
//! - Per arm, a row's position and two rotation columns are three vectors and its
//!   gripper (mapped from [0, 1] to [−1, 1]) one invariant scalar.
//! - The vector-neuron PointNet encodes each frame's canonical cloud; its latent
//!   vectors and the state's vectors condition a vector-neuron UNet, whose scalar
//!   condition is the grippers and the diffusion-step embedding.
//! - DDPM with epsilon prediction over every training step. The official code
//!   clamps x̂₀ element-wise (`clip_sample`), which no rotation commutes with;
//!   here each vector of x̂₀ is clipped to a norm (`clip_norm`) instead, and the
//!   grippers to [−1, 1], so sampling stays equivariant.
//!
//! Unlike the official code (xyz only, gravity direction in the state), the cloud's
//! rgb gates the encoder's first layer (the tasks mark goals by colour, and the
//! other methods read it), and the state holds what every method's state holds.

use crate::data::{Batch, Demos, Fitted, ObsBatch};
use crate::diffusion::{Diffusion, DiffusionConfig, Prediction};
use crate::horizons::Horizons;
use crate::model::Model;
use crate::nets::vn::vector_norm;
use crate::nets::{VecConditionalUnet1d, VecEncoderConfig, VecPointNet, VecUnetConfig};
use crate::random::{Noise, randn, uniform};
use crate::schedule::{Preset, Size, TrainConfig};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor, nn};

use sim::arm_row::{self, WIDTH as ARM_DIM};

/// The EquiBot network and its diffusion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EquibotConfig {
    pub encoder: VecEncoderConfig,
    pub unet: VecUnetConfig,
    /// DDPM over every training step (`inference_steps = train_steps`), epsilon prediction.
    pub diffusion: DiffusionConfig,
    /// The clean sample's vectors are clipped to this norm while sampling (canonical
    /// units: the training actions' positions reach norm 1, directions are unit).
    pub clip_norm: f64,
}

/// EquiBot's official settings at `paper` (1024 points, kNN 8, 32 hidden and
/// latent vector channels over 4 layers, a 256/512/1024 UNet of kernel 3, DDPM
/// with 100 steps and epsilon prediction, AdamW at 3e-5, batch 32, EMA). `small`
/// reads 128 points with 16 vector channels (the encoder's edge layer costs
/// ~3× a DP3 small step at 32) and a 32/64/128 UNet, trained as DP3's `small`;
/// `medium` doubles them (256 points, 32 channels, a 64/128/256 UNet) on that schedule.
/// The clouds' rgb is read as at DP3 (`dp3::preset`): as invariant scalars that
/// gate the first layer's vectors, so equivariance is kept.
pub fn preset(size: Size) -> Preset<EquibotConfig> {
    let horizons = Horizons::new(2, 16, 8).expect("valid");
    let diffusion = DiffusionConfig {
        train_steps: 100,
        inference_steps: 100,
        prediction: Prediction::Epsilon,
        clip_sample: false,
        set_alpha_to_one: true,
    };
    let (points, width, down_dims, train) = match size {
        Size::Paper => (1024, 32, vec![256, 512, 1024], TrainConfig::paper(32, 3e-5, true)),
        Size::Medium => (256, 32, vec![64, 128, 256], TrainConfig::small()),
        Size::Small => (128, 16, vec![32, 64, 128], TrainConfig::small()),
    };
    let model = EquibotConfig {
        encoder: VecEncoderConfig { points, knn: 8, hidden: width, layers: 4, latent: width, use_color: true },
        unet: VecUnetConfig { down_dims, kernel: 3 },
        diffusion,
        clip_norm: 1.5,
    };
    Preset { horizons, model, train }
}

/// EquiBot's preset at `size` reading `points` points of each of `obs` frames (its
/// prediction and execution horizons kept): the control `equibot_etseed_inputs`, which
/// reads what ET-SEED reads, so that the two compare at matched inputs.
pub fn reading_preset(size: Size, points: usize, obs: usize) -> Result<Preset<EquibotConfig>, String> {
    let mut p = preset(size);
    p.horizons = Horizons::new(obs, p.horizons.pred(), p.horizons.exec()).map_err(|e| e.to_string())?;
    p.model.encoder.points = points;
    Ok(p)
}

/// Checks `config` against the data and the horizons, reads at most the points the
/// data has, and fits `target_norm` ([`fit_target_norm`]) on the points it reads.
pub fn resolve(config: &mut EquibotConfig, demos: &Demos, horizons: Horizons) -> Result<Fitted, String> {
    let (levels, multiple) = (config.unet.down_dims.len(), config.unet.horizon_multiple());
    if !horizons.pred().is_multiple_of(multiple) {
        return Err(format!(
            "the prediction horizon {} must divide by {multiple} for a UNet of {levels} levels",
            horizons.pred()
        ));
    }
    if !demos.dim().is_multiple_of(ARM_DIM) {
        return Err(format!("equibot reads rows of {ARM_DIM} numbers per arm; the data has {}", demos.dim()));
    }
    if config.diffusion.inference_steps != config.diffusion.train_steps
        || config.diffusion.prediction != Prediction::Epsilon
    {
        return Err("EquiBot samples by DDPM over every training step with epsilon prediction".into());
    }
    config.encoder.points = config.encoder.points.min(demos.points());
    let cloud = demos.cloud.narrow(1, 0, config.encoder.points as i64);
    Ok(Fitted { target_norm: Some(fit_target_norm(&cloud, &demos.action)), ..Fitted::default() })
}

#[derive(Debug)]
pub struct Equibot {
    encoder: VecPointNet,
    unet: VecConditionalUnet1d,
    diffusion: Diffusion,
    config: EquibotConfig,
    /// The mean point distance a canonical cloud gets (fitted, see [`fit_target_norm`]).
    target_norm: f64,
    horizons: Horizons,
    arms: usize,
    device: Device,
    /// Every training step's kNN graph `[T, N, k]` (indices within the cloud), found
    /// once before training ([`Model::prepare`]) instead of every step (cdist and
    /// top-k of 64 clouds cost ~8% of a `small` training step).
    neighbours: Option<Tensor>,
}

/// The SIM(3) frame that canonicalises an observation: the last frame's cloud
/// centroid `[B, 3]` and scale `[B]`.
#[derive(Debug)]
pub struct Frame {
    pub centre: Tensor,
    pub scale: Tensor,
}

/// The network's condition: vectors `[B, To·(latent + 3·arms), 3]` and scalars `[B, To·arms]`.
#[derive(Debug)]
pub struct Condition {
    pub vectors: Tensor,
    pub scalars: Tensor,
    pub frame: Frame,
}

/// A chunk in canonical form: vectors `[B, 3·arms, 3, T]` and grippers `[B, arms, T]`.
#[derive(Debug)]
pub struct Chunk {
    pub vectors: Tensor,
    pub scalars: Tensor,
}

impl Equibot {
    /// `dim` = D = 10·arms, the width of a state or action row; `target_norm` fitted on the data.
    pub fn new(p: nn::Path, config: &EquibotConfig, horizons: Horizons, dim: usize, target_norm: f64) -> Self {
        assert!(dim.is_multiple_of(ARM_DIM) && dim > 0, "EquiBot rows hold {ARM_DIM} numbers per arm, not {dim}");
        let arms = dim / ARM_DIM;
        let to = horizons.obs();
        let cond_vectors = to * (config.encoder.latent + 3 * arms);
        // EquiBot sizes the step embedding like the vector condition (kept even for the sinusoid).
        let step_dim = cond_vectors.div_ceil(2) * 2;
        Self {
            encoder: VecPointNet::new(&p / "encoder", &config.encoder),
            unet: VecConditionalUnet1d::new(
                &p / "unet",
                3 * arms,
                arms,
                cond_vectors,
                to * arms,
                step_dim,
                &config.unet,
            ),
            diffusion: Diffusion::new(config.diffusion),
            config: config.clone(),
            target_norm,
            horizons,
            arms,
            device: p.device(),
            neighbours: None,
        }
    }

    /// Centroids `[B, T, 3]` and scales `[B, T]` of clouds `xyz [B, T, N, 3]`.
    fn centroid_and_scale(&self, xyz: &Tensor) -> (Tensor, Tensor) {
        let (centre, radius) = centroid_and_radius(xyz);
        (centre, radius / self.target_norm)
    }

    /// Rows `[B, T, D]` in world units → their canonical chunk in `frame`.
    pub fn to_canonical(&self, rows: &Tensor, frame: &Frame) -> Chunk {
        let s = rows.size();
        let (b, t, a) = (s[0], s[1], self.arms as i64);
        let r = rows.reshape([b, t, a, ARM_DIM as i64]);
        let (p, c) = (arm_row::POSITION.start as i64, arm_row::ROTATION.start as i64);
        let position = (r.narrow(3, p, 3) - frame.centre.reshape([b, 1, 1, 3])) / frame.scale.reshape([b, 1, 1, 1]);
        let vectors = Tensor::stack(&[position, r.narrow(3, c, 3), r.narrow(3, c + 3, 3)], 3)
            .reshape([b, t, 3 * a, 3])
            .permute([0, 2, 3, 1]);
        let scalars = (r.select(3, arm_row::GRIPPER as i64) * 2.0 - 1.0).permute([0, 2, 1]);
        Chunk { vectors, scalars }
    }

    /// The inverse of [`Self::to_canonical`]: rows `[B, T, D]` in world units.
    pub fn from_canonical(&self, chunk: &Chunk, frame: &Frame) -> Tensor {
        let s = chunk.vectors.size();
        let (b, t, a) = (s[0], s[3], self.arms as i64);
        let v = chunk.vectors.permute([0, 3, 1, 2]).reshape([b, t, a, 9]);
        let position = v.narrow(3, 0, 3) * frame.scale.reshape([b, 1, 1, 1]) + frame.centre.reshape([b, 1, 1, 3]);
        let gripper = ((chunk.scalars.permute([0, 2, 1]) + 1.0) / 2.0).unsqueeze(3);
        Tensor::cat(&[position, v.narrow(3, 3, 6), gripper], 3).reshape([b, t, a * ARM_DIM as i64])
    }

    /// The condition of `obs` (on the model's device).
    pub fn condition(&self, obs: &ObsBatch) -> Condition {
        self.condition_on(obs, None)
    }

    /// The condition of `obs`, whose clouds' kNN graphs are `neighbours [B·To, N, k]`
    /// when known (found on the world clouds: the canonical ones have the same).
    fn condition_on(&self, obs: &ObsBatch, neighbours: Option<Tensor>) -> Condition {
        let obs = obs.to_device(self.device);
        let cloud = obs.cloud.narrow(2, 0, self.config.encoder.points as i64);
        let s = cloud.size();
        let (b, to, n) = (s[0], s[1], s[2]);
        let (xyz, rgb) = (cloud.narrow(3, 0, 3), cloud.narrow(3, 3, 3));
        let (centres, scales) = self.centroid_and_scale(&xyz);
        let canonical = (xyz - centres.unsqueeze(2)) / scales.reshape([b, to, 1, 1]);
        let (canonical, rgb) = (canonical.reshape([b * to, n, 3]), rgb.reshape([b * to, n, 3]));
        let neighbours = match neighbours {
            Some(known) => known.to_device(self.device),
            None => self.encoder.neighbours(&canonical),
        };
        let latent = self.encoder.forward_with_neighbours(&canonical, &rgb, &neighbours);
        let latent = latent.reshape([b, -1, 3]);
        let frame = Frame { centre: centres.select(1, to - 1), scale: scales.select(1, to - 1) };
        let state = self.to_canonical(&obs.state, &frame);
        let state_vectors = state.vectors.permute([0, 3, 1, 2]).reshape([b, -1, 3]);
        Condition {
            vectors: Tensor::cat(&[latent, state_vectors], 1),
            scalars: state.scalars.permute([0, 2, 1]).reshape([b, -1]),
            frame,
        }
    }

    /// The predicted noise of the canonical chunk `x` at timesteps `t [B]`.
    pub fn predict_noise(&self, x: &Chunk, t: &Tensor, cond: &Condition) -> Chunk {
        let (vectors, scalars) = self.unet.forward(&x.vectors, &x.scalars, t, &cond.vectors, &cond.scalars);
        Chunk { vectors, scalars }
    }

    /// Each vector of `x0 [B, V, 3, T]` scaled down to at most `clip_norm`.
    fn clip_vectors(&self, x0: Tensor) -> Tensor {
        let factor = (vector_norm(&x0, 2).reciprocal() * self.config.clip_norm).clamp_max(1.0);
        x0 * factor
    }

    fn noise_like(&self, rng: &mut ChaCha8Rng, x: &Tensor) -> Tensor {
        randn(rng, &x.size()).to_device(self.device)
    }
}

impl Model for Equibot {
    fn loss(&self, batch: &Batch, rng: &mut ChaCha8Rng) -> Tensor {
        let b = batch.obs.batch_size();
        let neighbours = match (&self.neighbours, &batch.frames) {
            (Some(table), Some(frames)) => Some(table.index_select(0, &frames.reshape([-1]))),
            _ => None,
        };
        let cond = self.condition_on(&batch.obs, neighbours);
        let x0 = self.to_canonical(&batch.action.to_device(self.device), &cond.frame);
        let noise = Chunk { vectors: self.noise_like(rng, &x0.vectors), scalars: self.noise_like(rng, &x0.scalars) };
        let t = self.diffusion.timesteps_from_uniform(&uniform(rng, b)).to_device(self.device);
        let noisy = Chunk {
            vectors: self.diffusion.add_noise(&x0.vectors, &noise.vectors, &t),
            scalars: self.diffusion.add_noise(&x0.scalars, &noise.scalars, &t),
        };
        let out = self.predict_noise(&noisy, &t, &cond);
        let squared = (out.vectors - noise.vectors).square().sum(Kind::Float)
            + (out.scalars - noise.scalars).square().sum(Kind::Float);
        squared / (x0.vectors.numel() + x0.scalars.numel()) as f64
    }

    /// Finds the kNN graph of every step's cloud of `demos`, 256 clouds at a time.
    fn prepare(&mut self, demos: &Demos) {
        let points = self.config.encoder.points as i64;
        let xyz = demos.cloud.narrow(1, 0, points).narrow(2, 0, 3);
        let chunks: Vec<Tensor> = xyz
            .split(256, 0)
            .iter()
            .map(|c| self.encoder.neighbours(&c.to_device(self.device)).to_device(Device::Cpu))
            .collect();
        self.neighbours = Some(Tensor::cat(&chunks, 0));
    }

    fn sample(&self, obs: &ObsBatch, noise: &mut Noise) -> Tensor {
        let b = obs.batch_size() as i64;
        let (tp, a) = (self.horizons.pred() as i64, self.arms as i64);
        let cond = self.condition(obs);
        let mut x = Chunk {
            vectors: noise.randn(&[3 * a, 3, tp]).to_device(self.device),
            scalars: noise.randn(&[a, tp]).to_device(self.device),
        };
        for t in (0..self.diffusion.config.train_steps).rev() {
            let steps = Tensor::full([b], t as i64, (Kind::Int64, self.device));
            let eps = self.predict_noise(&x, &steps, &cond);
            let (zv, zs) = (
                noise.randn_like(&x.vectors).to_device(self.device),
                noise.randn_like(&x.scalars).to_device(self.device),
            );
            x = Chunk {
                vectors: self.diffusion.ddpm_step_clipped(&eps.vectors, t, &x.vectors, &zv, |x0| self.clip_vectors(x0)),
                scalars: self.diffusion.ddpm_step_clipped(&eps.scalars, t, &x.scalars, &zs, |x0| x0.clamp(-1.0, 1.0)),
            };
        }
        self.from_canonical(&x, &cond.frame)
    }
}

/// EquiBot's `target_norm` for `cloud [T, N, 6]` and `action [T, D]`: the mean
/// point distance a canonical cloud gets so that no training action's canonical
/// position (relative to its own frame's centroid) exceeds norm 1.
pub fn fit_target_norm(cloud: &Tensor, action: &Tensor) -> f64 {
    let (centre, radius) = centroid_and_radius(&cloud.narrow(2, 0, 3).to_kind(Kind::Double));
    let t = action.size()[0];
    let positions =
        action.to_kind(Kind::Double).reshape([t, -1, ARM_DIM as i64]).narrow(2, arm_row::POSITION.start as i64, 3);
    let distance = vector_norm(&(positions - centre.unsqueeze(1)), -1).squeeze_dim(-1);
    let ratio = distance / radius.unsqueeze(1);
    1.0 / ratio.max().double_value(&[]).max(1e-6)
}

/// The centroid `[..., 3]` of clouds `xyz [..., N, 3]` and their mean distance to it
/// `[...]` (floored at 1 µm), the two numbers EquiBot canonicalises by.
fn centroid_and_radius(xyz: &Tensor) -> (Tensor, Tensor) {
    let centre = xyz.mean_dim(-2, false, None::<Kind>);
    let radius = vector_norm(&(xyz - centre.unsqueeze(-2)), -1).mean_dim([-2, -1].as_slice(), false, None::<Kind>);
    (centre, radius.clamp_min(1e-6))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nets::vn::tests::{rotate, rotation};
    use rand::SeedableRng;
    use std::path::Path;

    fn model(vs: &nn::VarStore) -> Equibot {
        let mut cfg = preset(Size::Small).model;
        cfg.encoder.points = 48;
        cfg.encoder.hidden = 8;
        cfg.encoder.latent = 6;
        cfg.unet.down_dims = vec![8, 16];
        Equibot::new(vs.root(), &cfg, Horizons::new(2, 8, 4).unwrap(), 20, 0.7)
    }

    /// A random SIM(3) element: scale in [0.5, 2], rotation, translation.
    fn element(seed: i64) -> (f64, Tensor, Tensor) {
        let r = rotation(seed);
        let mut draws = crate::random::TestDraws::new(seed as u64 + 1000);
        let s = 0.5 + 1.5 * draws.rand(&[1]).double_value(&[0]);
        (s, r, draws.randn(&[3]).to_kind(Kind::Float))
    }

    /// Random observations: clouds `[B, 2, 60, 6]`, states of two arms with proper rotation columns.
    fn observation(b: i64) -> ObsBatch {
        let f = |d: &[i64]| Tensor::randn(d, (Kind::Float, Device::Cpu));
        let cloud = Tensor::cat(&[f(&[b, 2, 60, 3]) * 0.3, Tensor::rand([b, 2, 60, 3], (Kind::Float, Device::Cpu))], 3);
        ObsBatch { cloud, state: rows(b, 2) }
    }

    /// `[B, T, 20]` rows of two arms, each a position, two orthonormal columns and a gripper in [0, 1].
    fn rows(b: i64, t: i64) -> Tensor {
        let f = |d: &[i64]| Tensor::randn(d, (Kind::Float, Device::Cpu));
        let r =
            crate::lie::gram_schmidt(&f(&[b, t, 2, 3]).to_kind(Kind::Double), &f(&[b, t, 2, 3]).to_kind(Kind::Double))
                .to_kind(Kind::Float);
        let cols = crate::lie::matrix_to_rot6d(&r);
        let grip = Tensor::rand([b, t, 2, 1], (Kind::Float, Device::Cpu));
        Tensor::cat(&[f(&[b, t, 2, 3]) * 0.3, cols, grip], 3).reshape([b, t, 20])
    }

    /// `g = (s, R, t)` on rows `[B, T, 10·arms]` and clouds `[B, T, N, 6]`.
    fn act_rows(g: &(f64, Tensor, Tensor), x: &Tensor) -> Tensor {
        let (s, r, t) = g;
        let size = x.size();
        let a = x.reshape([-1, ARM_DIM as i64]);
        let p = a.narrow(1, 0, 3).matmul(&r.tr()) * *s + t;
        let c1 = a.narrow(1, 3, 3).matmul(&r.tr());
        let c2 = a.narrow(1, 6, 3).matmul(&r.tr());
        Tensor::cat(&[p, c1, c2, a.narrow(1, 9, 1)], 1).reshape(size)
    }

    fn act_cloud(g: &(f64, Tensor, Tensor), c: &Tensor) -> Tensor {
        let (s, r, t) = g;
        Tensor::cat(&[c.narrow(3, 0, 3).matmul(&r.tr()) * *s + t, c.narrow(3, 3, 3)], 3)
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> f64 {
        (a - b).abs().max().double_value(&[])
    }

    /// The loss on a training batch reads each step's kNN graph found before training
    /// (on the world clouds), and equals the loss that finds it on the canonical clouds.
    #[test]
    fn the_prepared_neighbours_are_the_canonical_clouds_own() {
        let vs = nn::VarStore::new(Device::Cpu);
        let mut m = model(&vs);
        let (steps, points) = (12usize, 60usize);
        let f = |n: usize| Vec::<f32>::try_from(Tensor::randn([n as i64], (Kind::Float, Device::Cpu)) * 0.3).unwrap();
        let state = Vec::<f32>::try_from(rows(1, steps as i64).reshape([-1])).unwrap();
        let demos =
            Demos::new(Path::new("synthetic"), f(steps * points * 6), points, state.clone(), state, 20, vec![5, 12])
                .unwrap();
        m.prepare(&demos);
        assert_eq!(m.neighbours.as_ref().unwrap().size(), [12, 48, 8]);
        let windows = crate::data::Windows::new(&demos.episode_ends, m.horizons);
        let last = windows.len() as i64 - 1;
        let batch = windows.batch(&demos, &[0, 1, last / 2, last]);
        assert!(batch.frames.is_some());
        let loss = |m: &Equibot, prepared: bool| {
            let frames = if prepared { batch.frames.as_ref().map(Tensor::shallow_clone) } else { None };
            let b = crate::data::Batch { frames, ..batch.to_device(Device::Cpu) };
            m.loss(&b, &mut rand_chacha::ChaCha8Rng::seed_from_u64(4)).double_value(&[])
        };
        let (prepared, found) = (loss(&m, true), loss(&m, false));
        assert!((prepared - found).abs() <= 1e-6 * found.abs(), "{prepared} against {found}");
        // The condition itself, and another step's graph (each cloud read with its
        // neighbour's), which changes both: the checks can fail.
        let frames = batch.frames.as_ref().unwrap();
        let table = |m: &Equibot| m.neighbours.as_ref().unwrap().index_select(0, &frames.reshape([-1]));
        let condition = |m: &Equibot, known: bool| m.condition_on(&batch.obs, known.then(|| table(m))).vectors;
        assert!(max_diff(&condition(&m, true), &condition(&m, false)) < 1e-6);
        m.neighbours = Some(m.neighbours.as_ref().unwrap().roll([1], [0]));
        assert!(max_diff(&condition(&m, true), &condition(&m, false)) > 1e-4);
        let (wrong, found) = (loss(&m, true), loss(&m, false));
        assert!(wrong != found, "{wrong} against {found}");
    }

    #[test]
    fn canonical_form_round_trips() {
        let vs = nn::VarStore::new(Device::Cpu);
        let m = model(&vs);
        let obs = observation(3);
        let cond = m.condition(&obs);
        let x = rows(3, 8);
        assert!(max_diff(&m.from_canonical(&m.to_canonical(&x, &cond.frame), &cond.frame), &x) < 1e-5);
    }

    #[test]
    fn encoder_and_noise_prediction_are_sim3_equivariant() {
        let vs = nn::VarStore::new(Device::Cpu);
        let m = model(&vs);
        let t = Tensor::from_slice(&[5i64, 60, 99]);
        for seed in 0..20 {
            let g = element(300 + seed);
            let (s, r, shift) = &g;
            let obs = observation(3);
            let moved = ObsBatch { cloud: act_cloud(&g, &obs.cloud), state: act_rows(&g, &obs.state) };
            let (c, cg) = (m.condition(&obs), m.condition(&moved));
            // The frame moves with g; the condition's vectors turn with R, its scalars stay.
            let want_centre = c.frame.centre.matmul(&r.tr()) * *s + shift;
            assert!(max_diff(&cg.frame.centre, &want_centre) < 1e-4);
            assert!(max_diff(&cg.frame.scale, &(&c.frame.scale * *s)) < 1e-4);
            let e = max_diff(&rotate(&c.vectors.unsqueeze(-1), r), &cg.vectors.unsqueeze(-1));
            assert!(e < 1e-4, "encoder and state vectors: {e}");
            assert!(max_diff(&c.scalars, &cg.scalars) < 1e-5);
            // The noise predicted for a rotated canonical sample is the rotated noise.
            let x = Chunk {
                vectors: Tensor::randn([3, 6, 3, 8], (Kind::Float, Device::Cpu)),
                scalars: Tensor::randn([3, 2, 8], (Kind::Float, Device::Cpu)),
            };
            let xr = Chunk { vectors: rotate(&x.vectors, r), scalars: x.scalars.shallow_clone() };
            let (e0, e1) = (m.predict_noise(&x, &t, &c), m.predict_noise(&xr, &t, &cg));
            let e = max_diff(&rotate(&e0.vectors, r), &e1.vectors);
            assert!(e < 1e-4, "noise vectors: {e}");
            assert!(max_diff(&e0.scalars, &e1.scalars) < 1e-4);
        }
    }

    #[test]
    fn sampling_follows_a_translated_and_scaled_scene_exactly() {
        let vs = nn::VarStore::new(Device::Cpu);
        let m = model(&vs);
        let obs = observation(2);
        let g = (1.7, Tensor::eye(3, (Kind::Float, Device::Cpu)), Tensor::from_slice(&[0.4f32, -1.0, 2.0]));
        let moved = ObsBatch { cloud: act_cloud(&g, &obs.cloud), state: act_rows(&g, &obs.state) };
        let noise = || Noise::seeded(5, 2);
        let (a, b) = tch::no_grad(|| (m.sample(&obs, &mut noise()), m.sample(&moved, &mut noise())));
        assert_eq!(a.size(), [2, 8, 20]);
        assert!(max_diff(&act_rows(&g, &a), &b) < 1e-4);
        // Clipped: no canonical vector of the result is longer than clip_norm.
        let frame = m.condition(&obs).frame;
        let norms = m.to_canonical(&a, &frame).vectors.norm_scalaropt_dim(2.0, [2], false);
        assert!(norms.max().double_value(&[]) <= m.config.clip_norm + 1e-5);
    }

    #[test]
    fn the_target_norm_bounds_canonical_action_positions() {
        let cloud = Tensor::cat(
            &[
                Tensor::randn([5, 40, 3], (Kind::Float, Device::Cpu)),
                Tensor::zeros([5, 40, 3], (Kind::Float, Device::Cpu)),
            ],
            2,
        );
        let action = rows(1, 5).reshape([5, 20]);
        let n = fit_target_norm(&cloud, &action);
        let xyz = cloud.narrow(2, 0, 3).to_kind(Kind::Double);
        let c = xyz.mean_dim(1, false, None::<Kind>);
        let radius = (&xyz - c.unsqueeze(1)).norm_scalaropt_dim(2.0, [-1], false).mean_dim(-1, false, None::<Kind>);
        let p = action.to_kind(Kind::Double).reshape([5, 2, ARM_DIM as i64]).narrow(2, 0, 3);
        let canonical = (p - c.unsqueeze(1)).norm_scalaropt_dim(2.0, [-1], false) / (radius / n).unsqueeze(1);
        assert!((canonical.max().double_value(&[]) - 1.0).abs() < 1e-9);
    }

    /// The encoder and the noise head compute the function (values and every weight's
    /// gradient) that the code of 5bced1e computed, on its weights and inputs (the
    /// fixture it wrote: `policy/tests/data/`), to 1e-5 relative in f32: the layers
    /// have since been rewritten (channels last, convolutions as matrix products),
    /// the committed EquiBot cells were trained on the earlier code.
    #[test]
    fn the_networks_compute_the_function_they_computed_at_5bced1e() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/equibot_nets_5bced1e.safetensors");
        let fixture: std::collections::HashMap<String, Tensor> =
            Tensor::read_safetensors(path).expect("the fixture reads").into_iter().collect();
        let get = |name: &str| fixture.get(name).unwrap_or_else(|| panic!("{path} has no {name}"));
        let vs = nn::VarStore::new(Device::Cpu);
        let cfg = VecEncoderConfig { points: 32, knn: 8, hidden: 4, layers: 4, latent: 4, use_color: true };
        let encoder = VecPointNet::new(vs.root() / "encoder", &cfg);
        let unet_cfg = VecUnetConfig { down_dims: vec![4, 8, 12], kernel: 3 };
        let unet = VecConditionalUnet1d::new(vs.root() / "unet", 3, 1, 5, 2, 10, &unet_cfg);
        let variables = vs.variables();
        assert_eq!(2 * variables.len() + 10, fixture.len(), "the fixture's tensors are this network's");
        tch::no_grad(|| {
            for (name, var) in &variables {
                var.shallow_clone().copy_(get(&format!("var.{name}")));
            }
        });
        let z = encoder.forward(get("in.xyz"), get("in.rgb"));
        let (v, s) = unet.forward(get("in.x"), get("in.s"), get("in.t"), get("in.cv"), get("in.cs"));
        let loss = z.square().sum(Kind::Float) + v.square().sum(Kind::Float) + s.square().sum(Kind::Float);
        loss.backward();
        let close = |name: &str, value: &Tensor| {
            let reference = get(name);
            let error = (value - reference).abs().max().double_value(&[]);
            let scale = reference.abs().max().double_value(&[]).max(1.0);
            assert!(error <= 1e-5 * scale, "{name}: {error:e} off (scale {scale})");
        };
        close("out.latent", &z);
        close("out.vectors", &v);
        close("out.scalars", &s);
        for (name, var) in &variables {
            close(&format!("grad.{name}"), &var.grad());
        }
    }
}
