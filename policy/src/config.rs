//! The method registry: the methods by name ([`Method`]), their networks'
//! configurations ([`ModelConfig`]), a run's whole configuration ([`RunConfig`]),
//! the presets of every method and size, and the construction of a method's
//! network. It sits above the method modules (`dp3`, `equibot`, `etseed`), each of
//! which owns its configuration type, its presets and its `resolve` (the checks
//! against the data and the values fitted on it) and never imports this module:
//! they build on `schedule`, `data` and `model`. Every struct denies unknown
//! fields, and the whole is written next to each checkpoint, so a run can be read
//! back exactly (the values fitted on the data beside it, in `data::Fitted`).

use crate::canonical::InEndEffectorFrame;
use crate::data::{Demos, Fitted, Normalizer};
use crate::dp3::{self, Dp3, Dp3Config, Frame};
use crate::equibot::{self, Equibot, EquibotConfig};
use crate::etseed::{self, Anchor, Etseed, EtseedBackbone, EtseedConfig, EtseedProcess, InputFrame};
use crate::horizons::Horizons;
use crate::model::{Model, Network};
pub use crate::schedule::{AugmentConfig, EmaConfig, Preset, Size, TrainConfig};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;
use tch::{Device, nn};

/// The methods of this crate, by their CLI names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// DP3: point encoder + conditional UNet, Euclidean diffusion.
    Dp3,
    /// DP3 trained with the paper's SE(3) augmentation.
    Dp3Aug,
    /// EquiBot: SIM(3) canonicalisation, vector-neuron encoder and UNet, DDPM.
    Equibot,
    /// ET-SEED as this crate first built it: SE(3) diffusion of the poses, invariant and
    /// equivariant SE(3)-Transformers, the chain anchored at the end effector, which it reads.
    Etseed,
    /// ET-SEED reading the coloured cloud and the grippers only, its chain anchored at a
    /// pose regressed from the cloud (a departure from the paper's world chain).
    EtseedCloud,
    /// The paper's ET-SEED: the same nets reading the cloud and the grippers only, the
    /// chain on world poses (the paper's Algorithms as written).
    EtseedWorld,
    /// ET-SEED's ablation "w/o SE(3)" as one change: plain point networks in place of the
    /// SE(3)-Transformers, reading ET-SEED's inputs in the end-effector frame.
    EtseedNoSe3,
    /// The same point networks reading the world, as the paper's row describes: two changes.
    EtseedNoSe3World,
    /// ET-SEED's ablation "w/o Eqv-Diff": the SE(3)-Transformers with Euclidean DDIM.
    EtseedNoEqvdiff,
    /// A control the paper lacks: DP3 reading and predicting in the end effectors' frame.
    Dp3Canon,
    /// A control for the paper's C4 (ET-SEED beats EquiBot): EquiBot reading ET-SEED's
    /// inputs (at `small` 64 points of one frame, not 128 of two).
    EquibotEtseedInputs,
    /// The example method of ARCHITECTURE.md's guide (`tests/example/`): an MLP
    /// regressing the action chunk, no diffusion.
    #[cfg(feature = "example")]
    ExampleMlp,
}

impl Method {
    /// The paper's four methods (the default and paper grids, the tables' rows).
    pub const ALL: [Method; 4] = [Method::Dp3, Method::Dp3Aug, Method::Equibot, Method::Etseed];
    /// ET-SEED's ablations (the paper's Table 3), run by naming them.
    pub const ABLATIONS: [Method; 3] = [Method::EtseedNoSe3, Method::EtseedNoSe3World, Method::EtseedNoEqvdiff];
    /// Controls the paper does not have, run by naming them: `dp3_canon` says how much
    /// of a method's NP rate a canonical frame alone buys.
    /// `equibot_etseed_inputs` compares EquiBot with ET-SEED at matched inputs.
    pub const CONTROLS: [Method; 2] = [Method::Dp3Canon, Method::EquibotEtseedInputs];
    /// ET-SEED reading the object's cloud only, as the paper's does: `etseed_world`,
    /// the paper's (the tables' "ET-SEED"), and `etseed_cloud`, its chain anchored at a
    /// pose regressed from the cloud; run by naming them.
    pub const CLOUD_ONLY: [Method; 2] = [Method::EtseedCloud, Method::EtseedWorld];
    /// The guides' example method, in builds with the `example` feature only.
    pub const EXAMPLES: &[Method] = &[
        #[cfg(feature = "example")]
        Method::ExampleMlp,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Method::Dp3 => "dp3",
            Method::Dp3Aug => "dp3_aug",
            Method::Equibot => "equibot",
            Method::Etseed => "etseed",
            Method::EtseedCloud => "etseed_cloud",
            Method::EtseedWorld => "etseed_world",
            Method::EtseedNoSe3 => "etseed_no_se3",
            Method::EtseedNoSe3World => "etseed_no_se3_world",
            Method::EtseedNoEqvdiff => "etseed_no_eqvdiff",
            Method::Dp3Canon => "dp3_canon",
            Method::EquibotEtseedInputs => "equibot_etseed_inputs",
            #[cfg(feature = "example")]
            Method::ExampleMlp => "example_mlp",
        }
    }

    /// How heavy a training step is on a CPU, heaviest 0: the grid starts its trained cells
    /// in this order, so the last to finish are short. (`small`, two side by side at one
    /// thread each on a 2-core EPYC: `equibot` median 9.4 steps/s, `etseed` 10.0, `dp3`
    /// and `dp3_aug` 12.6–14.3; `equibot_etseed_inputs` 3.9 when `equibot` gave 1.4–1.9.)
    pub fn cost_rank(self) -> u8 {
        match self {
            Method::Equibot => 0,
            Method::Etseed
            | Method::EtseedCloud
            | Method::EtseedWorld
            | Method::EtseedNoEqvdiff
            | Method::EquibotEtseedInputs => 1,
            Method::Dp3Aug => 2,
            Method::Dp3 | Method::Dp3Canon | Method::EtseedNoSe3 | Method::EtseedNoSe3World => 3,
            #[cfg(feature = "example")]
            Method::ExampleMlp => 3,
        }
    }

    /// Whether the policy is equivariant under NP's motion (scene and arms moved
    /// together by one SE(3) element), so that its NP rate follows its T rate (not
    /// to the episode: the cameras stay in the world, so NP observes other sides):
    /// the CI check's gap gate. EquiBot by its SIM(3) canonicalisation;
    /// ET-SEED and its two one-change ablations and `dp3_canon` by reading and
    /// predicting in the end effector's frame; `etseed_cloud` and `etseed_world` by
    /// reading the cloud alone (each has an exactness test).
    pub fn equivariant(self) -> bool {
        match self {
            Method::Equibot
            | Method::EquibotEtseedInputs
            | Method::Etseed
            | Method::EtseedCloud
            | Method::EtseedWorld
            | Method::EtseedNoSe3
            | Method::EtseedNoEqvdiff
            | Method::Dp3Canon => true,
            Method::Dp3 | Method::Dp3Aug | Method::EtseedNoSe3World => false,
            #[cfg(feature = "example")]
            Method::ExampleMlp => false,
        }
    }

    /// Every method this crate trains: [`Self::ALL`], [`Self::ABLATIONS`], [`Self::CONTROLS`],
    /// [`Self::CLOUD_ONLY`] (and [`Self::EXAMPLES`]).
    pub fn every() -> impl Iterator<Item = Method> {
        Self::ALL
            .into_iter()
            .chain(Self::ABLATIONS)
            .chain(Self::CONTROLS)
            .chain(Self::CLOUD_ONLY)
            .chain(Self::EXAMPLES.iter().copied())
    }

    /// Every method's name, comma-separated (for help and errors).
    pub fn names() -> String {
        Method::every().map(Method::as_str).collect::<Vec<_>>().join(", ")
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
        Method::every()
            .find(|m| m.as_str() == s)
            .ok_or_else(|| format!("unknown method '{s}' (known: {})", Method::names()))
    }
}

/// A method's network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum ModelConfig {
    Dp3(Dp3Config),
    Equibot(EquibotConfig),
    Etseed(EtseedConfig),
    #[cfg(feature = "example")]
    ExampleMlp(crate::example_mlp::ExampleMlpConfig),
}

impl ModelConfig {
    /// Points of each observed cloud that the network reads.
    pub fn points(&self) -> usize {
        match self {
            ModelConfig::Dp3(m) => m.encoder.points,
            ModelConfig::Equibot(m) => m.encoder.points,
            ModelConfig::Etseed(m) => m.points,
            #[cfg(feature = "example")]
            ModelConfig::ExampleMlp(m) => m.points,
        }
    }

    /// Reads `points` of each cloud instead.
    pub fn set_points(&mut self, points: usize) {
        match self {
            ModelConfig::Dp3(m) => m.encoder.points = points,
            ModelConfig::Equibot(m) => m.encoder.points = points,
            ModelConfig::Etseed(m) => m.points = points,
            #[cfg(feature = "example")]
            ModelConfig::ExampleMlp(m) => m.points = points,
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

    pub fn etseed_mut(&mut self) -> Option<&mut EtseedConfig> {
        match self {
            ModelConfig::Etseed(m) => Some(m),
            _ => None,
        }
    }

    /// Why a network of this configuration, saved by an older build, is not the one
    /// this build computes (so its weights must not be loaded); `None` when it is.
    pub fn outdated(&self) -> Option<String> {
        match self {
            ModelConfig::Etseed(m) if m.revision != etseed::REVISION => Some(format!(
                "an ET-SEED of revision {} (an earlier model: see policy::etseed's EtseedConfig::revision); this build's model is revision {}: train it again",
                m.revision,
                etseed::REVISION
            )),
            _ => None,
        }
    }

    /// Whether the network reads the end effectors' frame ([`crate::canonical`]), so
    /// that its normaliser is fitted in that frame.
    pub fn end_effector_frame(&self) -> bool {
        matches!(self, ModelConfig::Dp3(m) if m.frame == Frame::EndEffector)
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
            // One forward pass: no diffusion.
            #[cfg(feature = "example")]
            ModelConfig::ExampleMlp(_) => 1,
        }
    }

    /// The method's checks of this network against the data and the horizons, and
    /// the values it fits on the data (its module's `resolve`).
    pub fn resolve(&mut self, demos: &Demos, horizons: Horizons) -> Result<Fitted, String> {
        match self {
            ModelConfig::Dp3(m) => dp3::resolve(m, demos, horizons),
            ModelConfig::Equibot(m) => equibot::resolve(m, demos, horizons),
            ModelConfig::Etseed(m) => etseed::resolve(m, demos, horizons),
            #[cfg(feature = "example")]
            ModelConfig::ExampleMlp(m) => crate::example_mlp::resolve(m, demos, horizons),
        }
    }

    /// The model under `p` for rows of width `dim`, from what the run fitted.
    fn build(
        &self,
        p: nn::Path,
        horizons: Horizons,
        dim: usize,
        normalizer: &Normalizer,
        fitted: &Fitted,
    ) -> Result<Box<dyn Model>, String> {
        let missing = |what: &str| format!("the checkpoint holds no fitted {what}");
        Ok(match self {
            ModelConfig::Dp3(m) => {
                let dp3 = Box::new(Dp3::new(p, m, horizons, dim, normalizer.clone()));
                match m.frame {
                    Frame::World => dp3,
                    Frame::EndEffector => Box::new(InEndEffectorFrame::new(dp3)),
                }
            }
            // EquiBot's canonicalisation takes the place of the min-max normaliser,
            // whose per-channel scaling no rotation commutes with.
            ModelConfig::Equibot(m) => {
                let norm = fitted.target_norm.ok_or_else(|| missing("target_norm"))?;
                Box::new(Equibot::new(p, m, horizons, dim, norm))
            }
            ModelConfig::Etseed(m) => {
                if matches!(m.process, EtseedProcess::Euclidean(_)) && fitted.translation_range.is_none() {
                    return Err(missing("translation_range"));
                }
                Box::new(Etseed::new(p, m, horizons, dim, fitted.translation_range))
            }
            #[cfg(feature = "example")]
            ModelConfig::ExampleMlp(m) => {
                Box::new(crate::example_mlp::ExampleMlp::new(p, m, horizons, dim, normalizer.clone()))
            }
        })
    }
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
    /// The preset of `method` at `size`, from the method's own module.
    pub fn preset(method: Method, size: Size) -> Self {
        match method {
            Method::Dp3 => Self::of(method, size, ModelConfig::Dp3, dp3::preset(size)),
            Method::Dp3Aug => Self::of(method, size, ModelConfig::Dp3, dp3::augmented_preset(size)),
            Method::Dp3Canon => Self::of(method, size, ModelConfig::Dp3, dp3::canonical_preset(size)),
            Method::Equibot => Self::of(method, size, ModelConfig::Equibot, equibot::preset(size)),
            Method::EquibotEtseedInputs => {
                let etseed = etseed::preset(size);
                let reads = equibot::reading_preset(size, etseed.model.points, etseed.horizons.obs())
                    .expect("ET-SEED's observation horizon is a valid EquiBot one");
                Self::of(method, size, ModelConfig::Equibot, reads)
            }
            Method::Etseed => Self::of(method, size, ModelConfig::Etseed, etseed::preset(size)),
            Method::EtseedCloud => Self::of(method, size, ModelConfig::Etseed, etseed::cloud_preset(size)),
            Method::EtseedWorld => Self::of(method, size, ModelConfig::Etseed, etseed::world_preset(size)),
            Method::EtseedNoSe3 => Self::of(method, size, ModelConfig::Etseed, etseed::no_se3_preset(size)),
            Method::EtseedNoSe3World => Self::of(method, size, ModelConfig::Etseed, etseed::no_se3_world_preset(size)),
            Method::EtseedNoEqvdiff => Self::of(method, size, ModelConfig::Etseed, etseed::no_eqvdiff_preset(size)),
            #[cfg(feature = "example")]
            Method::ExampleMlp => Self::of(method, size, ModelConfig::ExampleMlp, crate::example_mlp::preset(size)),
        }
    }

    fn of<M>(method: Method, size: Size, model: impl FnOnce(M) -> ModelConfig, p: Preset<M>) -> Self {
        Self { method, size, horizons: p.horizons, model: model(p.model), train: p.train }
    }

    /// Whether `model` is the network `method` trains (an ablation's one swapped part included).
    pub fn check_method(&self) -> Result<(), String> {
        let fits = match self.method {
            Method::Dp3 | Method::Dp3Aug | Method::Dp3Canon => {
                matches!(self.model, ModelConfig::Dp3(_))
                    && self.model.end_effector_frame() == (self.method == Method::Dp3Canon)
            }
            Method::Equibot | Method::EquibotEtseedInputs => matches!(self.model, ModelConfig::Equibot(_)),
            Method::Etseed
            | Method::EtseedCloud
            | Method::EtseedWorld
            | Method::EtseedNoSe3
            | Method::EtseedNoSe3World
            | Method::EtseedNoEqvdiff => match &self.model {
                ModelConfig::Etseed(m) => {
                    let point_net = match &m.backbone {
                        EtseedBackbone::PointNet(pn) => Some(pn.inputs),
                        EtseedBackbone::Se3Transformer => None,
                    };
                    let euclidean = matches!(m.process, EtseedProcess::Euclidean(_));
                    let expected = match self.method {
                        Method::EtseedNoSe3 => Some(InputFrame::EndEffector),
                        Method::EtseedNoSe3World => Some(InputFrame::World),
                        _ => None,
                    };
                    let anchor = match self.method {
                        Method::EtseedCloud => Anchor::Cloud,
                        Method::EtseedWorld => Anchor::World,
                        _ => Anchor::EndEffector,
                    };
                    (point_net, euclidean, m.anchor) == (expected, self.method == Method::EtseedNoEqvdiff, anchor)
                }
                _ => false,
            },
            #[cfg(feature = "example")]
            Method::ExampleMlp => matches!(self.model, ModelConfig::ExampleMlp(_)),
        };
        if fits { Ok(()) } else { Err(format!("method {} cannot train this network configuration", self.method)) }
    }

    /// The network of this run for rows of width `dim`, its weights initialised from
    /// `init_seed` (see [`crate::random::with_torch_seed`]).
    pub fn network(
        &self,
        dim: usize,
        normalizer: &Normalizer,
        fitted: &Fitted,
        device: Device,
        init_seed: u64,
    ) -> Result<Network, String> {
        let vs = nn::VarStore::new(device);
        let model = crate::random::with_torch_seed(init_seed, || {
            self.model.build(vs.root(), self.horizons, dim, normalizer, fitted)
        })?;
        Ok(Network::new(vs, model))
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

    /// `medium` is the size axis of a budget: one change from `small` (the network),
    /// so its schedule and horizons are `small`'s and its network reads more points.
    #[test]
    fn medium_is_small_with_a_larger_network_and_the_same_schedule() {
        for m in Method::every() {
            let [small, medium, paper] = Size::ALL.map(|s| RunConfig::preset(m, s));
            assert_eq!((medium.train.clone(), medium.horizons), (small.train.clone(), small.horizons), "{m}");
            assert_ne!(medium.model, small.model, "{m}: medium's network is small's");
            let points = [&small, &medium, &paper].map(|r| r.model.points());
            assert!(points[0] < points[1] && points[1] <= points[2], "{m}: points {points:?}");
        }
        assert_eq!("medium".parse::<Size>(), Ok(Size::Medium));
        assert_eq!("large".parse::<Size>().unwrap_err(), "unknown size 'large' (expected small, medium or paper)");
    }

    #[test]
    fn dp3_canon_is_dp3_in_another_frame_and_neither_trains_the_others_network() {
        let (dp3, canon) =
            (RunConfig::preset(Method::Dp3, Size::Small), RunConfig::preset(Method::Dp3Canon, Size::Small));
        let (ModelConfig::Dp3(a), ModelConfig::Dp3(b)) = (&dp3.model, &canon.model) else { panic!("DP3 networks") };
        assert_eq!(Dp3Config { frame: Frame::World, ..b.clone() }, *a);
        assert!(canon.model.end_effector_frame() && !dp3.model.end_effector_frame());
        assert!(serde_json::to_value(&dp3.model).unwrap()["dp3"].get("frame").is_none(), "dp3 reads as before");
        for (method, model) in [(Method::Dp3, &canon.model), (Method::Dp3Canon, &dp3.model)] {
            let run = RunConfig { method, ..RunConfig { model: model.clone(), ..dp3.clone() } };
            assert!(run.check_method().unwrap_err().contains(method.as_str()));
        }
        assert!(canon.check_method().is_ok() && dp3.check_method().is_ok());
    }

    #[test]
    fn equibot_etseed_inputs_is_equibot_reading_etseeds_points_and_frames() {
        for size in Size::ALL {
            let (equibot, matched, etseed) = (
                RunConfig::preset(Method::Equibot, size),
                RunConfig::preset(Method::EquibotEtseedInputs, size),
                RunConfig::preset(Method::Etseed, size),
            );
            assert_eq!(
                (matched.model.points(), matched.horizons.obs()),
                (etseed.model.points(), etseed.horizons.obs())
            );
            assert_eq!(
                (matched.horizons.pred(), matched.horizons.exec()),
                (equibot.horizons.pred(), equibot.horizons.exec())
            );
            let (ModelConfig::Equibot(mut m), ModelConfig::Equibot(e)) = (matched.model.clone(), equibot.model.clone())
            else {
                panic!("EquiBot networks")
            };
            m.encoder.points = e.encoder.points;
            assert_eq!(m, e, "{size:?}: only the points read differ");
            assert_eq!(matched.train, equibot.train);
            assert!(matched.check_method().is_ok());
            assert!(RunConfig { method: Method::EquibotEtseedInputs, ..etseed }.check_method().is_err());
        }
        assert_eq!(RunConfig::preset(Method::EquibotEtseedInputs, Size::Small).model.points(), 64);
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
        let EtseedBackbone::PointNet(pn) = &no_se3.backbone else { panic!("point networks") };
        assert_eq!(pn.inputs, InputFrame::EndEffector, "one change: ET-SEED's inputs");
        let world = etseed(Method::EtseedNoSe3World);
        let world_pn = etseed::PointNetConfig { inputs: InputFrame::World, ..pn.clone() };
        assert_eq!(world, EtseedConfig { backbone: EtseedBackbone::PointNet(world_pn), ..no_se3.clone() });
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
