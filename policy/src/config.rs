//! The resolved configuration of a training run: method, size preset, networks,
//! horizons, diffusion and optimisation. Every struct denies unknown fields, and
//! the whole is written next to each checkpoint, so a run can be read back exactly.

use crate::diffusion::{DiffusionConfig, Prediction};
use crate::etseed::{EtseedBackbone, EtseedConfig, EtseedProcess, EuclideanProcess, PointNetConfig};
use crate::horizons::Horizons;
use crate::nets::{EncoderConfig, UnetConfig, VecEncoderConfig, VecUnetConfig};
use crate::se3_diffusion::Se3DiffusionConfig;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// The methods of this crate, by their CLI names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// DP3: point encoder + conditional UNet, Euclidean diffusion.
    Dp3,
    /// DP3 trained with the paper's SE(3) augmentation.
    Dp3Aug,
    /// EquiBot: SIM(3) canonicalisation, vector-neuron encoder and UNet, DDPM.
    Equibot,
    /// ET-SEED: SE(3) diffusion of the poses, invariant and equivariant SE(3)-Transformers.
    Etseed,
    /// ET-SEED's ablation "w/o SE(3)": plain point networks in place of the SE(3)-Transformers.
    EtseedNoSe3,
    /// ET-SEED's ablation "w/o Eqv-Diff": the SE(3)-Transformers with Euclidean DDIM.
    EtseedNoEqvdiff,
}

impl Method {
    /// The paper's four methods (the default and paper grids, the tables' rows).
    pub const ALL: [Method; 4] = [Method::Dp3, Method::Dp3Aug, Method::Equibot, Method::Etseed];
    /// ET-SEED's ablations (the paper's Table 3), run by naming them.
    pub const ABLATIONS: [Method; 2] = [Method::EtseedNoSe3, Method::EtseedNoEqvdiff];

    pub fn as_str(self) -> &'static str {
        match self {
            Method::Dp3 => "dp3",
            Method::Dp3Aug => "dp3_aug",
            Method::Equibot => "equibot",
            Method::Etseed => "etseed",
            Method::EtseedNoSe3 => "etseed_no_se3",
            Method::EtseedNoEqvdiff => "etseed_no_eqvdiff",
        }
    }

    /// Every method this crate trains: [`Self::ALL`], then [`Self::ABLATIONS`].
    pub fn every() -> impl Iterator<Item = Method> {
        Self::ALL.into_iter().chain(Self::ABLATIONS)
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.pad(self.as_str())
    }
}

impl FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Method::every().find(|m| m.as_str() == s).ok_or_else(|| {
            format!(
                "unknown method '{s}' (known: {})",
                Method::every().map(|m| m.as_str()).collect::<Vec<_>>().join(", ")
            )
        })
    }
}

/// Network and training sizes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Size {
    /// Trains in minutes on a 2-core CPU.
    Small,
    /// The official code's sizes and schedule (for a GPU).
    Paper,
}

impl Size {
    pub const ALL: [Size; 2] = [Size::Small, Size::Paper];

    pub fn as_str(self) -> &'static str {
        match self {
            Size::Small => "small",
            Size::Paper => "paper",
        }
    }
}

impl fmt::Display for Size {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.pad(self.as_str())
    }
}

impl FromStr for Size {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Size::ALL
            .into_iter()
            .find(|m| m.as_str() == s)
            .ok_or_else(|| format!("unknown size '{s}' (expected small or paper)"))
    }
}

/// The DP3 network and its diffusion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Dp3Config {
    pub encoder: EncoderConfig,
    pub unet: UnetConfig,
    pub diffusion: DiffusionConfig,
}

/// The EquiBot network and its diffusion (see [`crate::equibot`]).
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
    /// Resolved from the data: the mean distance of a canonical cloud's points to
    /// their centroid, chosen so that the training actions' canonical positions
    /// reach norm 1 at most (EquiBot's `target_norm`, fitted on the data there too).
    pub target_norm: f64,
}

/// A method's network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum ModelConfig {
    Dp3(Dp3Config),
    Equibot(EquibotConfig),
    Etseed(EtseedConfig),
}

impl ModelConfig {
    /// Points of each observed cloud that the network reads.
    pub fn points(&self) -> usize {
        match self {
            ModelConfig::Dp3(m) => m.encoder.points,
            ModelConfig::Equibot(m) => m.encoder.points,
            ModelConfig::Etseed(m) => m.points,
        }
    }

    pub fn dp3(&self) -> Option<&Dp3Config> {
        match self {
            ModelConfig::Dp3(m) => Some(m),
            _ => None,
        }
    }

    pub fn dp3_mut(&mut self) -> Option<&mut Dp3Config> {
        match self {
            ModelConfig::Dp3(m) => Some(m),
            _ => None,
        }
    }

    pub fn equibot_mut(&mut self) -> Option<&mut EquibotConfig> {
        match self {
            ModelConfig::Equibot(m) => Some(m),
            _ => None,
        }
    }

    /// Why a network of this configuration, saved by an older build, is not the one
    /// this build computes (so its weights must not be loaded); `None` when it is.
    pub fn outdated(&self) -> Option<String> {
        match self {
            ModelConfig::Etseed(m) if m.revision != crate::etseed::REVISION => Some(format!(
                "an ET-SEED of revision {} (an earlier model: see policy::etseed's EtseedConfig::revision); this build's model is revision {}: train it again",
                m.revision,
                crate::etseed::REVISION
            )),
            _ => None,
        }
    }

    pub fn etseed_mut(&mut self) -> Option<&mut EtseedConfig> {
        match self {
            ModelConfig::Etseed(m) => Some(m),
            _ => None,
        }
    }

    /// DDPM or DDIM steps per plan.
    pub fn denoising_steps(&self) -> usize {
        match self {
            ModelConfig::Dp3(m) => m.diffusion.inference_steps,
            ModelConfig::Equibot(m) => m.diffusion.train_steps,
            ModelConfig::Etseed(m) => match &m.process {
                EtseedProcess::Se3 => m.diffusion.steps,
                EtseedProcess::Euclidean(e) => e.diffusion.inference_steps,
            },
        }
    }
}

/// DP3+Aug's augmentation: each training sample is turned about x, y and z by
/// angles uniform in [0, `max_angle`] (about the world origin, where task frames
/// are centred) and shifted by a Gaussian offset — applied alike to the cloud,
/// the state and the actions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AugmentConfig {
    /// Radians (the paper: 90°).
    pub max_angle: f64,
    /// Offset standard deviation as a fraction of the workspace size (the paper: 10%).
    pub offset_fraction: f64,
    /// Resolved from the data: the largest extent of the training clouds' bounding box (m).
    pub workspace_size: f64,
}

/// Exponential moving average of the weights, as Diffusion Policy's `EMAModel`:
/// decay = min(max_decay, 1 − (1 + step)^−power).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EmaConfig {
    pub power: f64,
    pub max_decay: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    pub steps: usize,
    pub batch: usize,
    pub lr: f64,
    pub betas: (f64, f64),
    pub weight_decay: f64,
    /// Linear warm-up steps before the cosine decay.
    pub warmup: usize,
    /// Gradient clipping by global norm; `None` trains unclipped (the official DP3).
    pub grad_clip: Option<f64>,
    /// `None` evaluates the trained weights themselves.
    pub ema: Option<EmaConfig>,
    pub augment: Option<AugmentConfig>,
    /// A checkpoint every this many steps (and at the end).
    pub checkpoint_every: usize,
}

/// Everything that defines a trained policy besides its data and seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    pub method: Method,
    pub size: Size,
    pub horizons: Horizons,
    pub model: ModelConfig,
    pub train: TrainConfig,
}

impl RunConfig {
    /// The preset of `method` at `size`. `workspace_size` is resolved from the data by the trainer.
    ///
    /// Both sizes read the clouds' rgb (DP3's `use_pc_color`, off in its defaults):
    /// the tasks mark goals by colour (the triangle's target outline) and ET-SEED's
    /// network reads rgb, so every method sees the same input. `small` departs from
    /// the official sizes to train in minutes on 2 cores: 128 points, a 32/64/128
    /// UNet, batch 32, 6000 steps at a higher learning rate with gradient clipping.
    pub fn preset(method: Method, size: Size) -> Self {
        match method {
            Method::Dp3 | Method::Dp3Aug => Self::dp3(method, size),
            Method::Equibot => Self::equibot(size),
            Method::Etseed | Method::EtseedNoSe3 | Method::EtseedNoEqvdiff => Self::etseed(method, size),
        }
    }

    /// ET-SEED's official settings at `paper` (1024 points, 8 channels per degree, 4
    /// attention blocks, position nets to degree 2 and orientation nets to degree 3,
    /// radial width 32, K = 100, γ = 0.05 rad / 0.03 m, the equivariant net trained
    /// in 10% of the steps; AdamW at 1e-4, no EMA; predict 4 poses, execute 4), over
    /// kNN-16 graphs instead of the official 0.12 m radius; the invariant net's head
    /// (revision 3, `policy::etseed`) on 64 pooled channels per transformer, MLP
    /// 512/512, 8 noise draws per window. `small` shrinks the graph and the degrees
    /// to train in about half an hour on 2 cores, and trains the last step's net in a
    /// quarter of the steps: at 6000 steps the official 10% gives it 600 updates.
    ///
    /// The ablations change one part each and keep the rest, schedule included:
    /// `etseed_no_se3` a DP3-style PointNet encoder (DP3's widths at each size) before
    /// the same heads, `etseed_no_eqvdiff` DP3's Euclidean process (100 training steps, 10 DDIM
    /// steps, clean-sample prediction, clipping).
    fn etseed(method: Method, size: Size) -> Self {
        let horizons = Horizons::new(1, 4, 4).expect("valid");
        let diffusion = Se3DiffusionConfig { steps: 100, rotation_scale: 0.05, translation_scale: 0.03 };
        let (mut model, train) = match size {
            Size::Paper => (
                EtseedConfig {
                    points: 1024,
                    knn: 16,
                    channels: 8,
                    layers: 4,
                    position_degree: 2,
                    orientation_degree: 3,
                    radial_hidden: 32,
                    scene_channels: 64,
                    head: vec![512, 512],
                    noise_draws: 8,
                    diffusion,
                    equivariant_probability: 0.1,
                    revision: crate::etseed::REVISION,
                    backbone: EtseedBackbone::Se3Transformer,
                    process: EtseedProcess::Se3,
                },
                Self::paper_training(32, 1e-4, false),
            ),
            Size::Small => (
                EtseedConfig {
                    points: 64,
                    knn: 8,
                    channels: 8,
                    layers: 2,
                    position_degree: 1,
                    orientation_degree: 1,
                    radial_hidden: 16,
                    scene_channels: 32,
                    head: vec![256, 256],
                    noise_draws: 8,
                    diffusion,
                    equivariant_probability: 0.25,
                    revision: crate::etseed::REVISION,
                    backbone: EtseedBackbone::Se3Transformer,
                    process: EtseedProcess::Se3,
                },
                TrainConfig { batch: 16, ema: None, ..Self::small_training() },
            ),
        };
        match method {
            Method::EtseedNoSe3 => {
                let point_dims = match size {
                    Size::Small => vec![32, 64, 128],
                    Size::Paper => vec![64, 128, 256],
                };
                model.backbone =
                    EtseedBackbone::PointNet(PointNetConfig { point_dims, cloud_out: 64, state_dims: vec![64, 64] });
            }
            Method::EtseedNoEqvdiff => {
                let diffusion = Self::dp3_diffusion();
                model.process = EtseedProcess::Euclidean(EuclideanProcess { diffusion, translation_range: 0.0 });
            }
            _ => {}
        }
        Self { method, size, horizons, model: ModelConfig::Etseed(model), train }
    }

    /// DP3's process: DDPM over 100 steps for training, 10 DDIM steps to sample,
    /// clean-sample prediction clipped to the normalised range.
    fn dp3_diffusion() -> DiffusionConfig {
        DiffusionConfig {
            train_steps: 100,
            inference_steps: 10,
            prediction: Prediction::Sample,
            clip_sample: true,
            set_alpha_to_one: true,
        }
    }

    fn dp3(method: Method, size: Size) -> Self {
        let horizons = Horizons::new(2, 16, 8).expect("valid");
        let diffusion = Self::dp3_diffusion();
        let (model, train) = match size {
            Size::Paper => (
                Dp3Config {
                    encoder: EncoderConfig {
                        points: 1024,
                        point_dims: vec![64, 128, 256],
                        cloud_out: 64,
                        state_dims: vec![64, 64],
                        use_color: true,
                    },
                    unet: UnetConfig { down_dims: vec![512, 1024, 2048], kernel: 5, groups: 8, step_embed: 128 },
                    diffusion,
                },
                Self::paper_training(128, 1e-4, true),
            ),
            Size::Small => (
                Dp3Config {
                    encoder: EncoderConfig {
                        points: 128,
                        point_dims: vec![32, 64, 128],
                        cloud_out: 64,
                        state_dims: vec![64, 64],
                        use_color: true,
                    },
                    unet: UnetConfig { down_dims: vec![32, 64, 128], kernel: 5, groups: 8, step_embed: 32 },
                    diffusion,
                },
                Self::small_training(),
            ),
        };
        let mut run = Self { method, size, horizons, model: ModelConfig::Dp3(model), train };
        if method == Method::Dp3Aug {
            run.train.augment = Some(AugmentConfig {
                max_angle: std::f64::consts::FRAC_PI_2,
                offset_fraction: 0.1,
                workspace_size: 0.0,
            });
        }
        run
    }

    /// The official codes' schedule: 30 000 steps of AdamW (betas 0.95/0.999, weight
    /// decay 1e-6) with 500 warm-up steps, unclipped, with or without Diffusion
    /// Policy's EMA (power 0.75, up to 0.9999).
    fn paper_training(batch: usize, lr: f64, ema: bool) -> TrainConfig {
        TrainConfig {
            steps: 30_000,
            batch,
            lr,
            betas: (0.95, 0.999),
            weight_decay: 1e-6,
            warmup: 500,
            grad_clip: None,
            ema: ema.then_some(EmaConfig { power: 0.75, max_decay: 0.9999 }),
            augment: None,
            checkpoint_every: 2_000,
        }
    }

    /// What `small` trains every method with: 6000 steps of batch 32 at a learning
    /// rate raised for the short run, clipped gradients, a shorter EMA.
    fn small_training() -> TrainConfig {
        TrainConfig {
            steps: 6_000,
            batch: 32,
            lr: 3e-4,
            betas: (0.95, 0.999),
            weight_decay: 1e-6,
            warmup: 200,
            grad_clip: Some(1.0),
            ema: Some(EmaConfig { power: 0.75, max_decay: 0.999 }),
            augment: None,
            checkpoint_every: 500,
        }
    }

    /// EquiBot's official settings at `paper` (1024 points, kNN 8, 32 hidden and
    /// latent vector channels over 4 layers, a 256/512/1024 UNet of kernel 3, DDPM
    /// with 100 steps and epsilon prediction, AdamW at 3e-5, batch 32, EMA). `small`
    /// reads 128 points with 16 vector channels (the encoder's edge layer costs
    /// ~3× a DP3 small step at 32) and a 32/64/128 UNet, trained as DP3's `small`.
    /// The clouds' rgb is read as at DP3 (see [`Self::preset`]): as invariant
    /// scalars that gate the first layer's vectors, so equivariance is kept.
    fn equibot(size: Size) -> Self {
        let horizons = Horizons::new(2, 16, 8).expect("valid");
        let diffusion = DiffusionConfig {
            train_steps: 100,
            inference_steps: 100,
            prediction: Prediction::Epsilon,
            clip_sample: false,
            set_alpha_to_one: true,
        };
        let (points, width, down_dims, train) = match size {
            Size::Paper => (1024, 32, vec![256, 512, 1024], Self::paper_training(32, 3e-5, true)),
            Size::Small => (128, 16, vec![32, 64, 128], Self::small_training()),
        };
        let model = EquibotConfig {
            encoder: VecEncoderConfig { points, knn: 8, hidden: width, layers: 4, latent: width, use_color: true },
            unet: VecUnetConfig { down_dims, kernel: 3 },
            diffusion,
            clip_norm: 1.5,
            target_norm: 0.0,
        };
        Self { method: Method::Equibot, size, horizons, model: ModelConfig::Equibot(model), train }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_revision_2_etseed_configuration_reads_and_is_reported_outdated() {
        // Revision 2 wrote neither the head nor the noise draws: its files must still
        // parse, so that a checkpoint of it is refused by its revision, not by a field.
        let mut v = serde_json::to_value(RunConfig::preset(Method::Etseed, Size::Small)).unwrap();
        let model = v["model"]["etseed"].as_object_mut().unwrap();
        for field in ["scene_channels", "head", "noise_draws"] {
            assert!(model.remove(field).is_some(), "{field}");
        }
        model.insert("revision".into(), 2.into());
        let old: RunConfig = serde_json::from_value(v).unwrap();
        let why = old.model.outdated().expect("revision 2 is not this model");
        assert!(why.contains("revision 2") && why.contains("train it again"), "{why}");
        assert_eq!(RunConfig::preset(Method::Etseed, Size::Small).model.outdated(), None);
    }

    #[test]
    fn presets_round_trip_through_json_and_unknown_fields_are_errors() {
        for m in Method::every() {
            for s in Size::ALL {
                let run = RunConfig::preset(m, s);
                let text = serde_json::to_string(&run).unwrap();
                assert_eq!(serde_json::from_str::<RunConfig>(&text).unwrap(), run);
                assert_eq!(run.train.augment.is_some(), m == Method::Dp3Aug);
            }
        }
        let mut v = serde_json::to_value(RunConfig::preset(Method::Dp3, Size::Small)).unwrap();
        v["train"]["learning_rate"] = 1.0.into();
        let err = serde_json::from_value::<RunConfig>(v).unwrap_err().to_string();
        assert!(err.contains("learning_rate"), "{err}");
        assert_eq!("dp3_aug".parse::<Method>(), Ok(Method::Dp3Aug));
        assert!("dp4".parse::<Method>().unwrap_err().contains("known: dp3, dp3_aug, equibot, etseed, etseed_no_se3"));
    }

    #[test]
    fn each_ablation_changes_one_part_of_etseed_and_the_main_method_writes_neither() {
        let etseed = |m| match RunConfig::preset(m, Size::Small).model {
            ModelConfig::Etseed(c) => c,
            other => panic!("{m} is not an ET-SEED: {other:?}"),
        };
        let main = etseed(Method::Etseed);
        let no_se3 = etseed(Method::EtseedNoSe3);
        let no_eqvdiff = etseed(Method::EtseedNoEqvdiff);
        assert!(matches!(no_se3.backbone, EtseedBackbone::PointNet(_)));
        assert_eq!(EtseedConfig { backbone: EtseedBackbone::Se3Transformer, ..no_se3 }, main);
        assert!(matches!(no_eqvdiff.process, EtseedProcess::Euclidean(_)));
        assert_eq!(EtseedConfig { process: EtseedProcess::Se3, ..no_eqvdiff }, main);
        // Checkpoints and grid results of the main method read as before the ablations.
        let v = serde_json::to_value(&main).unwrap();
        assert!(v.get("backbone").is_none() && v.get("process").is_none(), "{v}");
        assert_eq!("etseed_no_eqvdiff".parse::<Method>(), Ok(Method::EtseedNoEqvdiff));
        assert_eq!(RunConfig::preset(Method::EtseedNoSe3, Size::Small).method, Method::EtseedNoSe3);
    }
}
