//! ET-SEED (the paper's method): SE(3) diffusion of the action poses themselves,
//! denoised by an SE(3)-invariant network for steps K … 2 and an SE(3)-equivariant
//! network for the last step, both pairs of SE(3)-Transformers (a position net and
//! an orientation net) over a kNN graph of the latest cloud.
//!
//! **Where the chain lives.** The invariant steps cannot place poses in the world (an
//! invariant output does not move with the scene), so the chain runs on the chunk
//! *relative to the latest observed end-effector pose* E of its arm, `C = E⁻¹ H⁰`,
//! which the scene's motion leaves unchanged: the forward process noises C toward the
//! identity (E itself), the invariant net predicts `Ĥ^{k→0} ≈ C (H^k)⁻¹` for k ≥ 2,
//! and the equivariant last step maps the canonical H¹ into the world,
//! `Ĥ^{1→0} ≈ H⁰ (H¹)⁻¹`, which moves with the scene as its output does. Every target
//! is then a function of what its net reads, and the sampler, started at the identity
//! like the paper's, visits the states training noised (the paper noises the world
//! pose toward the world origin, whose intermediate states an invariant net cannot
//! predict; `CHANGELOG.md`, ET-SEED revision 2). Proposition 2 holds exactly either way.
//!
//! Node inputs, for every point: type-0 — its rgb, the observed grippers, and the
//! point in each arm's latest end-effector frame (`E⁻¹ x`, invariant); type-1 — per
//! arm and observation frame, the end-effector position relative to the point and
//! the two rotation columns. The equivariant net's points also carry the 9 numbers of
//! every noisy canonical pose (translation and the two rotation columns, as scalars)
//! and k/K. The official code reads neither of the state's forms (nor the state at
//! all); every other method here reads the state, and in these forms it keeps the
//! nets exactly invariant and equivariant.
//!
//! - Invariant net: the position and orientation SE(3)-Transformers
//!   encode the scene alone into type-0 features per point, pooled over the points by
//!   mean and max into an invariant scene feature; an MLP head maps (scene feature,
//!   noisy pose numbers, k/K) to a translation and six numbers (→ Gram–Schmidt) per
//!   pose, the relative transform `Ĥ^{k→0}`. The official code feeds the noisy pose
//!   to the transformer as node scalars instead, which at `small` squeezes the 36
//!   numbers of a chunk through 8 hidden channels under LayerNorm while the target
//!   needs the noisy pose exactly (`CHANGELOG.md`, revision 3). The scene does not change
//!   during a plan, so the transformers run once per plan and each of the K − 1
//!   invariant steps is one pass of the head; training draws `noise_draws`
//!   (k, noise) pairs per window from one encoding.
//! - Equivariant net: per pose, a heat map over the points (softmax → weighted
//!   centroid c), type-0 offsets o_i per point pooled by the same heat map, and two
//!   type-1 vectors (→ Gram–Schmidt → R): `Ĥ^{1→0} = (R, c + R·Σ heat_i o_i)`, each
//!   point voting for `x_i + R o_i`. Both transform with the cloud, so `H⁰ = Ĥ^{1→0} H¹`
//!   does (Proposition 2). Its outputs add a linear map of the node inputs (a skip
//!   per degree), so that E itself — the target up to k = 1's small noise — is one
//!   linear map away: `o_i = −E⁻¹x_i` and E's columns.
//! - The gripper, which the paper does not diffuse, is one type-0 output per pose of
//!   each net, regressed (mean squared error) to the clean action's; the sampler uses
//!   the equivariant net's.
//!
//! Training draws the equivariant net with probability `equivariant_probability`
//! (the official 0.1) at k = 1, otherwise the invariant net at `noise_draws` values of
//! k uniform in 2 ..= K.
//!
//! **The paper's ablations** are configurations of this model (methods
//! `etseed_no_se3` and `etseed_no_eqvdiff`): [`EtseedBackbone::PointNet`] puts a
//! plain point encoder in place of both SE(3)-Transformer pairs, each followed by
//! an MLP head like the invariant net's, with the same inputs' meaning and outputs; [`EtseedProcess::Euclidean`] replaces the SE(3)
//! chain by DP3's DDPM/DDIM on the canonical chunk's numbers.

use crate::data::{Batch, Demos, Fitted, ObsBatch, Windows};
use crate::diffusion::{Diffusion, DiffusionConfig};
use crate::horizons::Horizons;
use crate::lie;
use crate::model::Model;
use crate::nets::se3t::{
    Features, Fibre, Graph, Se3Transformer, SelfInteraction, from_harmonic_order, to_harmonic_order,
};
use crate::nets::{Dp3Encoder, EncoderConfig, Mlp};
use crate::random::{Noise, randn, uniform};
use crate::schedule::{Preset, Size, TrainConfig};
use crate::se3_diffusion::{Se3Diffusion, Se3DiffusionConfig};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use sim::arm_row::WIDTH as ARM_DIM;
use std::cell::OnceCell;
use tch::{Device, Kind, Tensor, nn};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EtseedConfig {
    /// Points of the latest cloud read (the first of the farthest-point-sampled cloud).
    pub points: usize,
    /// Neighbours per point in the graph.
    pub knn: usize,
    /// Hidden channels per degree.
    pub channels: usize,
    /// Attention blocks per SE(3)-Transformer.
    pub layers: usize,
    /// Highest hidden degree of the position nets and of the orientation nets.
    pub position_degree: usize,
    pub orientation_degree: usize,
    /// Width of the radial networks.
    pub radial_hidden: usize,
    /// Type-0 channels per point of each invariant SE(3)-Transformer's output, pooled
    /// by mean and max into the scene feature (absent before revision 3).
    #[serde(default)]
    pub scene_channels: usize,
    /// Hidden widths of the MLP heads (absent before revision 3).
    #[serde(default)]
    pub head: Vec<usize>,
    /// (k, noise) draws per training window for the invariant steps, all from one
    /// encoding of its scene (absent before revision 3).
    #[serde(default)]
    pub noise_draws: usize,
    /// The SE(3) process (unused by [`EtseedProcess::Euclidean`]).
    pub diffusion: Se3DiffusionConfig,
    pub equivariant_probability: f64,
    /// What the model computes, raised when that changes, so that checkpoints and
    /// grid results of an older ET-SEED are refused or recomputed rather than taken
    /// for this one: 1 = the chain on world poses (files without the field),
    /// 2 = the chain relative to the end effector, 3 = the invariant net's head on a
    /// pooled scene encoding and the equivariant net's skip and voted offsets (this module).
    #[serde(default = "first_revision")]
    pub revision: u32,
    /// The denoising networks; not written when the paper's (so the main method's
    /// files and grid configurations are those of builds without the ablations).
    #[serde(default, skip_serializing_if = "is_default")]
    pub backbone: EtseedBackbone,
    /// The diffusion process; not written when the paper's.
    #[serde(default, skip_serializing_if = "is_default")]
    pub process: EtseedProcess,
    /// The frame the chain runs in, and so what the nets read of the arm; not
    /// written when the end effector's (the files of `etseed` read as before).
    #[serde(default, skip_serializing_if = "is_default")]
    pub anchor: Anchor,
}

/// The frame of the canonical chunk `C = F⁻¹H⁰` that the chain denoises, which
/// decides what the networks read.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Anchor {
    /// `etseed`: the arm's latest end-effector pose E, which the nets read (`E⁻¹x`,
    /// E − x, E's columns). Exactly equivariant when cloud and arm move together, not
    /// when the object moves alone.
    #[default]
    EndEffector,
    /// `etseed_cloud`, the paper's reading (the coloured cloud and the grippers only)
    /// with one departure from its chain: F is a pose regressed equivariantly from the cloud (an anchor net trained
    /// toward the chunk's first pose of each arm, its gradient kept from the chain),
    /// and the nets read the cloud in F's frame (`F⁻¹x`, F − x, F's columns). A move
    /// of the object alone moves F, so the plan moves with the object exactly,
    /// wherever the arm is.
    Cloud,
    /// `etseed_world`, the paper's ET-SEED, its Algorithms as written: F = I, the chain on world
    /// poses from the world's identity; the nets read rgb, the grippers and the
    /// points about their centroid. The invariant steps cannot see where the object
    /// is, so the last step must place the whole plan.
    World,
}

/// The revision of this module's model (see [`EtseedConfig::revision`]).
pub const REVISION: u32 = 3;

fn first_revision() -> u32 {
    1
}

fn is_default<T: Default + PartialEq>(v: &T) -> bool {
    *v == T::default()
}

/// The denoising networks (the ablation `etseed_no_se3` swaps them).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum EtseedBackbone {
    /// The paper's: pairs of SE(3)-Transformers, invariant for steps K … 2 and
    /// equivariant for the last.
    #[default]
    Se3Transformer,
    /// "Ours w/o SE(3)": a plain point network in both places, returning the same
    /// quantities. The paper used PointNet++; the stand-in here is DP3's PointNet
    /// encoder (per-point MLP with LayerNorm, max-pool; the crate has no
    /// set-abstraction layers, and DP3's authors report this encoder ahead of
    /// PointNet++ for policies), followed by an MLP. What it reads is its
    /// [`PointNetConfig::inputs`].
    PointNet(PointNetConfig),
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointNetConfig {
    /// Per-point MLP widths of the encoder.
    pub point_dims: Vec<usize>,
    /// The cloud feature's width.
    pub cloud_out: usize,
    /// MLP widths of the latest state.
    pub state_dims: Vec<usize>,
    /// The frame of the cloud and state it reads (files without the field: world).
    #[serde(default)]
    pub inputs: InputFrame,
}

/// What the ablation's point networks read.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InputFrame {
    /// `etseed_no_se3_world`, the paper's row as described: the cloud and the state
    /// in world coordinates, and the last step's transform read as a world one, so
    /// nothing is symmetric; it changes both the networks and their inputs.
    #[default]
    World,
    /// `etseed_no_se3`, one change: the cloud and the state in arm 0's latest
    /// end-effector frame E (the information of ET-SEED's node inputs, in the frame
    /// of its type-0 ones), and the last step's transform placed by E, so the policy
    /// is exactly equivariant as ET-SEED is and only the networks differ.
    EndEffector,
}

/// The diffusion process (the ablation `etseed_no_eqvdiff` swaps it).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum EtseedProcess {
    /// The paper's: the SE(3) chain of this module's doc, with the equivariant last step.
    #[default]
    Se3,
    /// "Ours w/o Eqv-Diff": DP3's Euclidean DDPM (training) and DDIM (sampling) on
    /// the numbers of the canonical chunk `C = E⁻¹H⁰` (translation over
    /// the fitted translation range ([`fit_translation_range`]), then the two rotation columns: 9 per pose, in [−1, 1] like
    /// DP3's normalised rows), every step denoised by the invariant network, the
    /// sample mapped to rotations by Gram–Schmidt and placed by E. The paper ran
    /// DDIM on world poses; in E's frame the policy stays exactly equivariant, so
    /// this ablation measures the process alone (SE(3) noising and the
    /// cloud-placed last step against Euclidean noise on pose parameters).
    Euclidean(EuclideanProcess),
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EuclideanProcess {
    pub diffusion: DiffusionConfig,
}

/// What the invariant network's head reads of the scene: an invariant feature `[B, F]`.
#[derive(Debug)]
#[allow(clippy::large_enum_variant)]
enum SceneEncoder {
    /// A position and an orientation SE(3)-Transformer, each to `scene_channels`
    /// type-0 channels per point, pooled by mean and max: `F = 4·scene_channels`.
    Se3 { position: Se3Transformer, orientation: Se3Transformer },
    /// The ablation's DP3 encoder of the cloud and the latest state.
    PointNet(Dp3Encoder),
}

/// The invariant network: steps K … 2 of the SE(3) chain, or every DDIM step.
#[derive(Debug)]
struct InvariantNet {
    encoder: SceneEncoder,
    /// (scene feature, noisy pose numbers `9P`, k/K) → `10P` numbers.
    head: Mlp,
}

/// The SE(3) chain's last step.
#[derive(Debug)]
#[allow(clippy::large_enum_variant)]
enum EquivariantNet {
    /// A position and an orientation SE(3)-Transformer reading the noisy poses on
    /// the points, each with a linear skip from the node inputs to its outputs.
    Se3 { position: Se3Transformer, orientation: Se3Transformer, skips: [SelfInteraction; 2] },
    /// The ablation's plain network: an encoder and a head as the invariant net's,
    /// returning world-frame numbers with no symmetry.
    PointNet { encoder: Dp3Encoder, head: Mlp },
}

/// The cloud anchor's net: a position and an orientation SE(3)-Transformer reading
/// rgb, the grippers and the points about their centroid, whose votes give one pose
/// per arm ([`voted_poses`]).
#[derive(Debug)]
struct AnchorNet {
    position: Se3Transformer,
    orientation: Se3Transformer,
}

/// Poses `[B, P, 4, 4]` voted by the points `xyz [B, N, 3]`: a heat map per pose
/// (`logits [B, N, P]` → softmax over the points → weighted centroid c), type-0
/// offsets `[B, N, P, 3]` pooled by the same heat map, and two type-1 columns
/// `[B, P, 2, 3]` (→ Gram–Schmidt → R): `(R, c + R·Σ heat_i o_i)`. Each part moves with
/// the points, so the poses do.
fn voted_poses(logits: &Tensor, offsets: &Tensor, columns: &Tensor, xyz: &Tensor) -> Tensor {
    let heat = logits.softmax(1, None::<Kind>);
    let centroid = heat.transpose(1, 2).bmm(xyz);
    let offset = (offsets * heat.unsqueeze(-1)).sum_dim_intlist(1, false, None::<Kind>);
    let rotation = lie::gram_schmidt(&columns.select(2, 0), &columns.select(2, 1));
    let offset = rotation.matmul(&offset.unsqueeze(-1)).squeeze_dim(-1);
    lie::from_rt(&rotation, &(centroid + offset))
}

/// A head's outputs `[B', P, m]` from a scene feature `[B, F]` (repeated for the
/// `B'/B` draws of each window, which are consecutive), noisy pose numbers
/// `x [B', P, 9]` and step fractions `step [B']`.
fn run_head(head: &Mlp, feature: &Tensor, x: &Tensor, step: &Tensor) -> Tensor {
    let s = x.size();
    let feature = feature.repeat_interleave_self_int(s[0] / feature.size()[0], 0, None);
    let step = step.to_kind(x.kind()).reshape([s[0], 1]);
    head.forward(&Tensor::cat(&[feature, x.reshape([s[0], -1]), step], 1)).reshape([s[0], s[1], -1])
}

#[derive(Debug)]
pub struct Etseed {
    /// The cloud anchor's net ([`Anchor::Cloud`] only).
    anchor: Option<AnchorNet>,
    invariant: InvariantNet,
    /// `None` for the Euclidean process.
    equivariant: Option<EquivariantNet>,
    diffusion: Se3Diffusion,
    /// The Euclidean process and its translation range.
    euclidean: Option<(Diffusion, f64)>,
    config: EtseedConfig,
    horizons: Horizons,
    arms: usize,
    device: Device,
}

/// The parts of the network input fixed by the observation (see [`Etseed::scene`]).
struct Scene {
    /// `[B, N, 6]`: xyz and rgb of the latest cloud.
    cloud: Tensor,
    /// `[B, N, 3]`
    xyz: Tensor,
    /// The kNN graph (SE(3) networks only).
    graph: Option<Graph>,
    /// The latest state rows `[B, D]` (what the point networks read).
    state: Tensor,
    /// The scene features `[B, F]` of the invariant net and of the point-network
    /// last step, computed on first use: the same for every denoising step of a plan.
    encoded: [OnceCell<Tensor>; 2],
    /// The observed grippers, `[B, N, To·arms]` (the same on every point).
    grippers: Tensor,
    /// The point in each arm's latest end-effector frame, `[B, N, 3·arms]`.
    local: Tensor,
    /// Type-1 inputs `[B·N, 3·To·arms, 3]`.
    vectors: Tensor,
    /// The anchor F of each predicted pose's arm, `[B, P, 4, 4]`: the frame of the
    /// canonical chunk (E, the cloud's regressed pose detached, or I).
    frame: Tensor,
    /// The cloud anchor's regressed poses `[B, arms, 4, 4]` with their gradient, for
    /// its loss ([`Anchor::Cloud`] only).
    regressed: Option<Tensor>,
}

impl Scene {
    fn graph(&self) -> &Graph {
        self.graph.as_ref().expect("the SE(3) networks' scene has a graph")
    }
}

fn fibre(degree: usize, channels: usize) -> Fibre {
    vec![channels; degree + 1]
}

/// The node inputs of a scene read without an anchor, for `frames` = To·arms observed
/// grippers: rgb and the grippers (type 0), the point about the cloud's centroid (type 1).
fn cloud_input(frames: usize) -> Fibre {
    vec![3 + frames, 1]
}

/// Numbers per pose that a step's noisy input carries: translation and two rotation columns.
const POSE_NUMBERS: i64 = 9;

/// Poses `[B, P, 4, 4]` → `[B, P, 9]`: translation, then the two rotation columns.
fn pose_numbers(h: &Tensor) -> Tensor {
    let (r, t) = lie::to_rt(h);
    Tensor::cat(&[t, lie::matrix_to_rot6d(&r)], -1)
}

/// `[B, P, 10]` (translation, six rotation numbers → Gram–Schmidt, gripper) →
/// transforms `[B, P, 4, 4]` and grippers `[B, P]`.
fn numbers_to_transform(n: &Tensor) -> (Tensor, Tensor) {
    (lie::from_rt(&lie::rot6d_to_matrix(&n.narrow(2, 3, 6)), &n.narrow(2, 0, 3)), n.select(2, 9))
}

/// Rows `[B, T, D]` → poses `[B, T·arms, 4, 4]` and grippers `[B, T·arms]`.
fn rows_to_poses(rows: &Tensor) -> (Tensor, Tensor) {
    let r = rows.reshape([rows.size()[0], -1, ARM_DIM as i64]);
    numbers_to_transform(&r)
}

/// The latest end-effector pose of each arm, `[B, arms, 4, 4]`, from states `[B, To, D]`.
fn latest_frames(state: &Tensor) -> Tensor {
    rows_to_poses(&state.select(1, state.size()[1] - 1).unsqueeze(1)).0
}

/// The Euclidean ablation's `translation_range` for the training windows' latest
/// states `[W, To, D]` and chunks `[W, Tp, D]`: the largest |coordinate| of a
/// chunk pose's translation relative to its arm's latest end-effector pose
/// (at least 1 mm, so that a still demonstration does not divide by zero).
pub fn fit_translation_range(state: &Tensor, action: &Tensor) -> f64 {
    let s = action.size();
    let e = latest_frames(state).repeat([1, s[1], 1, 1]);
    let (h0, _) = rows_to_poses(action);
    let (_, t) = lie::to_rt(&lie::compose(&lie::inverse(&e), &h0));
    t.abs().max().double_value(&[]).max(1e-3)
}

/// ET-SEED's official settings at `paper` (1024 points, 8 channels per degree, 4
/// attention blocks, position nets to degree 2 and orientation nets to degree 3,
/// radial width 32, K = 100, γ = 0.05 rad / 0.03 m, the equivariant net trained
/// in 10% of the steps; AdamW at 1e-4, no EMA; predict 4 poses, execute 4), over
/// kNN-16 graphs instead of the official 0.12 m radius; the invariant net's head
/// on 64 pooled channels per transformer, MLP 512/512, 8 noise draws per window.
/// `small` shrinks the graph and the degrees to train in about half an hour on 2
/// cores, and trains the last step's net in a quarter of the steps: at 6000 steps
/// the official 10% gives it 600 updates. `medium` keeps `small`'s schedule (batch 16,
/// the last step's net a quarter of the steps) and takes the network halfway: 128
/// points, the official graph, blocks, radial and head widths, both nets to degree 2.
pub fn preset(size: Size) -> Preset<EtseedConfig> {
    let horizons = Horizons::new(1, 4, 4).expect("valid");
    let diffusion = Se3DiffusionConfig { steps: 100, rotation_scale: 0.05, translation_scale: 0.03 };
    let small = EtseedConfig {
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
        revision: REVISION,
        backbone: EtseedBackbone::Se3Transformer,
        process: EtseedProcess::Se3,
        anchor: Anchor::EndEffector,
    };
    let official = EtseedConfig {
        points: 1024,
        knn: 16,
        layers: 4,
        position_degree: 2,
        orientation_degree: 3,
        radial_hidden: 32,
        scene_channels: 64,
        head: vec![512, 512],
        equivariant_probability: 0.1,
        ..small.clone()
    };
    let small_schedule = TrainConfig { batch: 16, ema: None, ..TrainConfig::small() };
    let (model, train) = match size {
        Size::Paper => (official, TrainConfig::paper(32, 1e-4, false)),
        Size::Medium => (
            EtseedConfig {
                points: 128,
                orientation_degree: 2,
                equivariant_probability: small.equivariant_probability,
                ..official
            },
            small_schedule,
        ),
        Size::Small => (small, small_schedule),
    };
    Preset { horizons, model, train }
}

/// ET-SEED reading the cloud alone with one departure: [`preset`] with the chain
/// anchored at a pose regressed from the cloud ([`Anchor::Cloud`]).
pub fn cloud_preset(size: Size) -> Preset<EtseedConfig> {
    let mut p = preset(size);
    p.model.anchor = Anchor::Cloud;
    p
}

/// The paper's ET-SEED: its Algorithms as written, reading the cloud alone ([`preset`]
/// with the chain on world poses, [`Anchor::World`]).
pub fn world_preset(size: Size) -> Preset<EtseedConfig> {
    let mut p = preset(size);
    p.model.anchor = Anchor::World;
    p
}

/// The ablation "w/o SE(3)" as one change: [`preset`] with a DP3-style PointNet
/// encoder (DP3's widths at each size) in place of both SE(3)-Transformer pairs,
/// reading ET-SEED's inputs in the end-effector frame ([`InputFrame::EndEffector`]);
/// the rest, schedule included, is kept.
pub fn no_se3_preset(size: Size) -> Preset<EtseedConfig> {
    no_se3_preset_reading(size, InputFrame::EndEffector)
}

/// The ablation as the paper's row describes it: [`no_se3_preset`] reading the world
/// ([`InputFrame::World`]).
pub fn no_se3_world_preset(size: Size) -> Preset<EtseedConfig> {
    no_se3_preset_reading(size, InputFrame::World)
}

fn no_se3_preset_reading(size: Size, inputs: InputFrame) -> Preset<EtseedConfig> {
    let mut p = preset(size);
    let point_dims = match size {
        Size::Small => vec![32, 64, 128],
        Size::Medium | Size::Paper => vec![64, 128, 256],
    };
    let pn = PointNetConfig { point_dims, cloud_out: 64, state_dims: vec![64, 64], inputs };
    p.model.backbone = EtseedBackbone::PointNet(pn);
    p
}

/// The ablation "w/o Eqv-Diff": [`preset`] with DP3's Euclidean process (100
/// training steps, 10 DDIM steps, clean-sample prediction, clipping).
pub fn no_eqvdiff_preset(size: Size) -> Preset<EtseedConfig> {
    let mut p = preset(size);
    p.model.process = EtseedProcess::Euclidean(EuclideanProcess { diffusion: crate::dp3::diffusion() });
    p
}

/// Checks `config` against the data, reads at most the points the data has, and for
/// the Euclidean process fits its translation range on the training windows.
pub fn resolve(config: &mut EtseedConfig, demos: &Demos, horizons: Horizons) -> Result<Fitted, String> {
    if !demos.dim().is_multiple_of(ARM_DIM) {
        return Err(format!("ET-SEED reads rows of {ARM_DIM} numbers per arm; the data has {}", demos.dim()));
    }
    if config.diffusion.steps < 2 || !(0.0..=1.0).contains(&config.equivariant_probability) || config.knn == 0 {
        return Err(format!(
            "ET-SEED needs K ≥ 2 (got {}), knn ≥ 1 (got {}) and an equivariant probability in [0, 1] (got {})",
            config.diffusion.steps, config.knn, config.equivariant_probability
        ));
    }
    if config.anchor != Anchor::EndEffector
        && (config.backbone != EtseedBackbone::Se3Transformer || config.process != EtseedProcess::Se3)
    {
        return Err(format!(
            "ET-SEED's {:?} anchor runs on the SE(3)-Transformers and the SE(3) process only",
            config.anchor
        ));
    }
    config.points = config.points.min(demos.points());
    let EtseedProcess::Euclidean(e) = &config.process else { return Ok(Fitted::default()) };
    let d = e.diffusion;
    if d.inference_steps == 0 || !d.train_steps.is_multiple_of(d.inference_steps) {
        return Err(format!(
            "the Euclidean process's DDIM steps ({}) must divide its training steps ({})",
            d.inference_steps, d.train_steps
        ));
    }
    let (state, action) = Windows::new(&demos.episode_ends, horizons).states_and_actions(demos);
    Ok(Fitted { translation_range: Some(fit_translation_range(&state, &action)), ..Fitted::default() })
}

impl Etseed {
    /// `dim` = D = 10·arms; `translation_range` ([`fit_translation_range`]) is read by
    /// the Euclidean process only, which needs it.
    pub fn new(
        p: nn::Path,
        config: &EtseedConfig,
        horizons: Horizons,
        dim: usize,
        translation_range: Option<f64>,
    ) -> Self {
        assert!(dim.is_multiple_of(ARM_DIM) && dim > 0, "ET-SEED rows hold {ARM_DIM} numbers per arm, not {dim}");
        assert_eq!(config.revision, REVISION, "an ET-SEED of revision {} is not this model", config.revision);
        assert!(config.noise_draws >= 1, "ET-SEED needs at least one noise draw per window");
        assert!(
            config.anchor == Anchor::EndEffector || config.backbone == EtseedBackbone::Se3Transformer,
            "the {:?} anchor needs the SE(3)-Transformers (see resolve)",
            config.anchor
        );
        let arms = dim / ARM_DIM;
        let poses = horizons.pred() * arms;
        let frames = horizons.obs() * arms;
        let (c, w) = (config.channels, config.scene_channels);
        // Scalars: rgb, the observed grippers, the point in each arm's anchor; vectors
        // per anchor frame: its position relative to the point and two columns.
        let scene_input: Fibre = match config.anchor {
            Anchor::EndEffector => vec![3 + frames + 3 * arms, 3 * frames],
            Anchor::Cloud => vec![3 + frames + 3 * arms, 3 * arms],
            Anchor::World => cloud_input(frames),
        };
        let noisy_input: Fibre = vec![scene_input[0] + 9 * poses + 1, scene_input[1]];
        let transformer = |q: nn::Path, input: &Fibre, degree: usize, out: &Fibre| {
            Se3Transformer::new(q, input, &fibre(degree, c), config.layers, out, config.radial_hidden)
        };
        let point_encoder = |q: nn::Path, pn: &PointNetConfig| {
            let encoder = EncoderConfig {
                points: config.points,
                point_dims: pn.point_dims.clone(),
                cloud_out: pn.cloud_out,
                state_dims: pn.state_dims.clone(),
                use_color: true,
            };
            let width = encoder.frame_dim();
            (Dp3Encoder::new(q, dim, &encoder), width)
        };
        let widths: Vec<usize> = config.head.iter().copied().chain([10 * poses]).collect();
        let head = |q: nn::Path, feature: usize| Mlp::new(q, feature + 9 * poses + 1, &widths);
        let anchor = (config.anchor == Anchor::Cloud).then(|| {
            let q = &p / "anchor";
            AnchorNet {
                position: transformer(&q / "position", &cloud_input(frames), config.position_degree, &vec![4 * arms]),
                orientation: transformer(
                    &q / "orientation",
                    &cloud_input(frames),
                    config.orientation_degree,
                    &vec![0, 2 * arms],
                ),
            }
        });
        let q = &p / "invariant";
        let invariant = match &config.backbone {
            EtseedBackbone::Se3Transformer => InvariantNet {
                encoder: SceneEncoder::Se3 {
                    position: transformer(&q / "position", &scene_input, config.position_degree, &vec![w]),
                    orientation: transformer(&q / "orientation", &scene_input, config.orientation_degree, &vec![w]),
                },
                head: head(&q / "head", 4 * w),
            },
            EtseedBackbone::PointNet(pn) => {
                let (encoder, width) = point_encoder(&q / "encoder", pn);
                InvariantNet { encoder: SceneEncoder::PointNet(encoder), head: head(&q / "mlp", width) }
            }
        };
        let q = &p / "equivariant";
        let equivariant = match (&config.process, &config.backbone) {
            (EtseedProcess::Euclidean(_), _) => None,
            (EtseedProcess::Se3, EtseedBackbone::Se3Transformer) => {
                let out: [Fibre; 2] = [vec![5 * poses], vec![0, 2 * poses]];
                Some(EquivariantNet::Se3 {
                    position: transformer(&q / "position", &noisy_input, config.position_degree, &out[0]),
                    orientation: transformer(&q / "orientation", &noisy_input, config.orientation_degree, &out[1]),
                    skips: [
                        SelfInteraction::new(&q / "position_skip", &noisy_input, &out[0]),
                        SelfInteraction::new(&q / "orientation_skip", &noisy_input, &out[1]),
                    ],
                })
            }
            (EtseedProcess::Se3, EtseedBackbone::PointNet(pn)) => {
                let (encoder, width) = point_encoder(&q / "encoder", pn);
                Some(EquivariantNet::PointNet { encoder, head: head(&q / "mlp", width) })
            }
        };
        let euclidean = match &config.process {
            EtseedProcess::Se3 => None,
            EtseedProcess::Euclidean(e) => Some((
                Diffusion::new(e.diffusion),
                translation_range.expect("the Euclidean process reads its fitted translation range"),
            )),
        };
        Self {
            anchor,
            invariant,
            equivariant,
            diffusion: Se3Diffusion::new(config.diffusion),
            euclidean,
            config: config.clone(),
            horizons,
            arms,
            device: p.device(),
        }
    }

    fn poses(&self) -> i64 {
        (self.horizons.pred() * self.arms) as i64
    }

    /// Where every plan of the SE(3) chain starts, H^K = I (the latest end-effector
    /// poses), `[B, P, 4, 4]`.
    fn start(&self, obs: &ObsBatch) -> Tensor {
        lie::identity(&[obs.batch_size() as i64, self.poses()], (obs.cloud.kind(), self.device))
    }

    /// What the networks read of an observation that does not change over the
    /// denoising steps of a plan: the latest cloud, its graph, and the node inputs
    /// other than the noisy poses and the step.
    fn scene(&self, obs: &ObsBatch) -> Scene {
        let to = obs.cloud.size()[1];
        let cloud = obs.cloud.select(1, to - 1).narrow(1, 0, self.config.points as i64).to_device(self.device);
        let xyz = cloud.narrow(2, 0, 3);
        let s = xyz.size();
        let (b, n) = (s[0], s[1]);
        let degree = self.config.position_degree.max(self.config.orientation_degree);
        let graph = matches!(self.invariant.encoder, SceneEncoder::Se3 { .. })
            .then(|| Graph::knn(&xyz, self.config.knn, degree));
        let state = obs.state.to_device(self.device);
        let frames = state.reshape([b, -1, ARM_DIM as i64]);
        let f = frames.size()[1];
        let grippers = frames.select(2, 9).unsqueeze(1).expand([b, n, f], false);
        let arms = self.arms as i64;
        let pred = self.horizons.pred() as i64;
        // The anchor poses [B, arms, 4, 4], the regressed ones with their gradient, and
        // the type-1 inputs [B, N, 3F', 3]: per anchor frame, its position relative to
        // the point and its two columns (F' = F observed frames for E, one per arm for
        // the cloud's pose).
        let anchored = |poses: &Tensor| {
            let (r, t) = lie::to_rt(poses);
            let k = poses.size()[1];
            let relative = t.unsqueeze(1) - xyz.unsqueeze(2);
            let columns = |i: i64| r.select(-1, i).unsqueeze(1).expand([b, n, k, 3], false);
            Tensor::cat(&[relative, columns(0), columns(1)], 2)
        };
        let (anchor, regressed, vectors) = match self.config.anchor {
            Anchor::EndEffector => {
                // E's columns as the state rows hold them.
                let relative = frames.narrow(2, 0, 3).unsqueeze(1) - xyz.unsqueeze(2);
                let columns = |i: i64| frames.narrow(2, 3 + 3 * i, 3).unsqueeze(1).expand([b, n, f, 3], false);
                (Some(latest_frames(&state)), None, Tensor::cat(&[relative, columns(0), columns(1)], 2))
            }
            Anchor::Cloud => {
                let base = Self::cloud_features(&cloud, &grippers);
                let regressed = self.regress_anchor(graph.as_ref().expect("SE(3) networks"), &base, &xyz);
                (Some(regressed.detach()), Some(regressed.shallow_clone()), anchored(&regressed.detach()))
            }
            Anchor::World => (None, None, xyz.unsqueeze(2) - xyz.mean_dim(1, true, None::<Kind>).unsqueeze(2)),
        };
        let (local, frame) = match &anchor {
            Some(e) => {
                let (er, et) = lie::to_rt(e);
                // Rᵀ(x − t) per arm: [B, N, arms, 3].
                let local = (xyz.unsqueeze(2) - et.unsqueeze(1)).unsqueeze(-2).matmul(&er.unsqueeze(1)).squeeze_dim(-2);
                (local.reshape([b, n, 3 * arms]), e.repeat([1, pred, 1, 1]))
            }
            None => (xyz.narrow(2, 0, 0), lie::identity(&[b, pred * arms], (xyz.kind(), self.device))),
        };
        Scene {
            state: state.select(1, state.size()[1] - 1),
            grippers,
            local,
            vectors: to_harmonic_order(&vectors).reshape([b * n, -1, 3]),
            frame,
            regressed,
            xyz,
            cloud,
            graph,
            encoded: Default::default(),
        }
    }

    /// The node inputs of the cloud alone ([`cloud_input`]): rgb and the grippers
    /// `[B·N, 3 + F, 1]`, the point about the centroid `[B·N, 1, 3]`.
    fn cloud_features(cloud: &Tensor, grippers: &Tensor) -> Features {
        let s = cloud.size();
        let xyz = cloud.narrow(2, 0, 3);
        let centred = &xyz - xyz.mean_dim(1, true, None::<Kind>);
        let scalars = Tensor::cat(&[cloud.narrow(2, 3, 3), grippers.shallow_clone()], -1);
        vec![
            Some(scalars.reshape([s[0] * s[1], -1, 1])),
            Some(to_harmonic_order(&centred).reshape([s[0] * s[1], 1, 3])),
        ]
    }

    /// The cloud anchor: one pose per arm `[B, arms, 4, 4]` voted by the points.
    fn regress_anchor(&self, graph: &Graph, features: &Features, xyz: &Tensor) -> Tensor {
        let net = self.anchor.as_ref().expect("the cloud anchor's net");
        let s = xyz.size();
        let (b, n, a) = (s[0], s[1], self.arms as i64);
        let out = net.position.forward(graph, features)[0].as_ref().unwrap().reshape([b, n, 4 * a]);
        let vectors = net.orientation.forward(graph, features)[1].as_ref().unwrap().shallow_clone();
        let columns = from_harmonic_order(&Self::pool(&vectors, b)).reshape([b, a, 2, 3]);
        voted_poses(&out.narrow(2, 0, a), &out.narrow(2, a, 3 * a).reshape([b, n, a, 3]), &columns, xyz)
    }

    /// The inverse of [`rows_to_poses`]: `[B, T, D]`.
    pub fn poses_to_rows(&self, poses: &Tensor, grippers: &Tensor) -> Tensor {
        let b = poses.size()[0];
        let rows = Tensor::cat(&[pose_numbers(poses), grippers.unsqueeze(-1)], -1);
        rows.reshape([b, self.horizons.pred() as i64, -1])
    }

    /// Node features `[B·N, C, 2l+1]` of the scene, with the noisy pose numbers
    /// `x [B, P, 9]` at step fractions `step [B]` (k/K) when given.
    fn node_features(&self, scene: &Scene, noisy: Option<(&Tensor, &Tensor)>) -> Features {
        let s = scene.xyz.size();
        let (b, n) = (s[0], s[1]);
        let mut scalars =
            vec![scene.cloud.narrow(2, 3, 3), scene.grippers.shallow_clone(), scene.local.shallow_clone()];
        if let Some((x, step)) = noisy {
            scalars.push(x.reshape([b, 1, -1]).expand([b, n, -1], false));
            scalars.push(step.to_kind(scene.xyz.kind()).reshape([b, 1, 1]).expand([b, n, 1], false));
        }
        vec![Some(Tensor::cat(&scalars, -1).reshape([b * n, -1, 1])), Some(scene.vectors.shallow_clone())]
    }

    /// Mean over each cloud's points of node features `[B·N, C, m]` → `[B, C, m]`.
    fn pool(x: &Tensor, b: i64) -> Tensor {
        let s = x.size();
        x.reshape([b, -1, s[1], s[2]]).mean_dim(1, false, None::<Kind>)
    }

    /// The invariant net's scene feature `[B, F]`, computed once per scene.
    fn scene_feature<'s>(&self, scene: &'s Scene) -> &'s Tensor {
        scene.encoded[0].get_or_init(|| match &self.invariant.encoder {
            SceneEncoder::Se3 { position, orientation } => {
                let f = self.node_features(scene, None);
                let b = scene.xyz.size()[0];
                let w = self.config.scene_channels as i64;
                let pooled = |t: &Se3Transformer| {
                    let out = t.forward(scene.graph(), &f)[0].as_ref().unwrap().reshape([b, -1, w]);
                    Tensor::cat(&[out.mean_dim(1, false, None::<Kind>), out.max_dim(1, false).0], 1)
                };
                Tensor::cat(&[pooled(position), pooled(orientation)], 1)
            }
            SceneEncoder::PointNet(encoder) => self.encode_points(encoder, scene),
        })
    }

    /// A point encoder's feature `[B, F]` of the latest cloud and state, in the frame
    /// its configuration names.
    fn encode_points(&self, encoder: &Dp3Encoder, scene: &Scene) -> Tensor {
        let seen = ObsBatch { cloud: scene.cloud.unsqueeze(1), state: scene.state.unsqueeze(1) };
        let seen = match self.point_inputs() {
            InputFrame::World => seen,
            InputFrame::EndEffector => crate::canonical::in_end_effector_frame(&seen),
        };
        encoder.forward(&seen.cloud, &seen.state)
    }

    /// What the point networks read (world for the SE(3) backbone, which has none).
    fn point_inputs(&self) -> InputFrame {
        match &self.config.backbone {
            EtseedBackbone::PointNet(pn) => pn.inputs,
            EtseedBackbone::Se3Transformer => InputFrame::World,
        }
    }

    /// The invariant network's numbers `[B', P, 10]` (translation, six rotation
    /// numbers, gripper) for noisy pose numbers `x [B', P, 9]` at `step [B']`, B' a
    /// multiple of the scene's batch (consecutive draws per window).
    fn invariant_numbers(&self, scene: &Scene, x: &Tensor, step: &Tensor) -> Tensor {
        run_head(&self.invariant.head, self.scene_feature(scene), x, step)
    }

    /// The SE(3) chain's last step: transforms `[B, P, 4, 4]` and grippers `[B, P]`.
    fn equivariant_step(&self, scene: &Scene, x: &Tensor, step: &Tensor) -> (Tensor, Tensor) {
        match self.equivariant.as_ref().expect("the SE(3) process has a last-step network") {
            EquivariantNet::Se3 { position, orientation, skips } => {
                let f = self.node_features(scene, Some((x, step)));
                let s = scene.xyz.size();
                let (b, n, p) = (s[0], s[1], self.poses());
                let with_skip = |t: &Se3Transformer, skip: &SelfInteraction, l: usize| {
                    t.forward(scene.graph(), &f)[l].as_ref().unwrap() + skip.forward(&f)[l].as_ref().unwrap()
                };
                let out = with_skip(position, &skips[0], 0).reshape([b, n, 5 * p]);
                let offsets = out.narrow(2, p, 3 * p).reshape([b, n, p, 3]);
                let gripper = out.narrow(2, 4 * p, p).mean_dim(1, false, None::<Kind>);
                let vectors = with_skip(orientation, &skips[1], 1);
                let columns = from_harmonic_order(&Self::pool(&vectors, b)).reshape([b, p, 2, 3]);
                (voted_poses(&out.narrow(2, 0, p), &offsets, &columns, &scene.xyz), gripper)
            }
            EquivariantNet::PointNet { encoder, head } => {
                let feature = scene.encoded[1].get_or_init(|| self.encode_points(encoder, scene));
                let (relative, gripper) = numbers_to_transform(&run_head(head, feature, x, step));
                match self.point_inputs() {
                    InputFrame::World => (relative, gripper),
                    // Ĥ^{1→0} = E·X: the head's X is read in E's frame, as its inputs are.
                    InputFrame::EndEffector => (lie::compose(&scene.frame, &relative), gripper),
                }
            }
        }
    }

    /// `k / K` for each of `ks`, `[len]`, in the scene's kind.
    fn step_fractions(&self, scene: &Scene, ks: &[usize], steps: usize) -> Tensor {
        let f: Vec<f64> = ks.iter().map(|&k| k as f64 / steps as f64).collect();
        Tensor::from_slice(&f).to_kind(scene.xyz.kind()).to_device(self.device)
    }

    /// `k / K` for every window of the scene, `[B]`.
    fn step_fraction(&self, scene: &Scene, k: usize, steps: usize) -> Tensor {
        Tensor::full([scene.xyz.size()[0]], k as f64 / steps as f64, (scene.xyz.kind(), self.device))
    }

    /// The whole SE(3) sampler from given initial canonical poses `h [B, P, 4, 4]`
    /// (the identity in [`Model::sample`]): world poses `[B, P, 4, 4]` and grippers `[B, P]`.
    pub fn denoise(&self, obs: &ObsBatch, h: Tensor) -> (Tensor, Tensor) {
        self.denoise_along(obs, h, None, true)
    }

    /// [`Self::denoise`] as K independent forward passes would compute it: the scene
    /// (graph, spherical harmonics, kernel bases, radial weights) rebuilt at every
    /// step. The same result; `bench perf` times a plan against it.
    pub fn denoise_without_reuse(&self, obs: &ObsBatch, h: Tensor) -> (Tensor, Tensor) {
        self.denoise_along(obs, h, None, false)
    }

    /// [`Self::denoise`] ([`Se3Diffusion::sample`] with the nets), pushing each
    /// intermediate H^K … H¹ placed in the world (`F·H^k`, `[B, P, 4, 4]`) onto `path`
    /// when one is given; `reuse`: one scene for all steps.
    fn denoise_along(
        &self,
        obs: &ObsBatch,
        h: Tensor,
        mut path: Option<&mut Vec<Tensor>>,
        reuse: bool,
    ) -> (Tensor, Tensor) {
        let shared = self.scene(obs);
        let steps = self.config.diffusion.steps;
        self.diffusion.sample(h.to_device(self.device), |k, h| {
            let fresh = (!reuse && k < steps).then(|| self.scene(obs));
            let scene = fresh.as_ref().unwrap_or(&shared);
            if let Some(path) = path.as_deref_mut() {
                path.push(lie::compose(&scene.frame, h));
            }
            self.predict(scene, k, h)
        })
    }

    /// What the nets give Algorithm 2 at step `k` for canonical poses `h [B, P, 4, 4]`
    /// ([`Se3Diffusion::sample`]'s `predict`): Ĥ^{k→0} from the invariant net for k ≥ 2,
    /// the equivariant step's world Ĥ^{1→0} and grippers at k = 1.
    fn predict(&self, scene: &Scene, k: usize, h: &Tensor) -> (Tensor, Option<Tensor>) {
        let (x, step) = (pose_numbers(h), self.step_fraction(scene, k, self.config.diffusion.steps));
        if k == 1 {
            let (relative, gripper) = self.equivariant_step(scene, &x, &step);
            return (relative, Some(gripper));
        }
        (numbers_to_transform(&self.invariant_numbers(scene, &x, &step)).0, None)
    }

    /// The canonical chunk `[B, P, 4, 4]` as the Euclidean process's numbers `[B, P, 9]`.
    fn to_euclidean(canonical: &Tensor, range: f64) -> Tensor {
        let x = pose_numbers(canonical);
        Tensor::cat(&[x.narrow(2, 0, 3) / range, x.narrow(2, 3, 6)], 2)
    }

    /// The Euclidean sampler (DDIM from `x [B, P, 9]` of noise): world poses and grippers.
    fn denoise_euclidean(&self, obs: &ObsBatch, mut x: Tensor) -> (Tensor, Tensor) {
        let (ddim, range) = self.euclidean.as_ref().expect("the Euclidean process");
        let scene = self.scene(obs);
        let mut gripper = None;
        for t in ddim.ddim_timesteps() {
            let out = self.invariant_numbers(&scene, &x, &self.step_fraction(&scene, t, ddim.config.train_steps));
            x = ddim.ddim_step(&out.narrow(2, 0, POSE_NUMBERS), t, &x);
            gripper = Some(out.select(2, 9));
        }
        let rotation = lie::rot6d_to_matrix(&x.narrow(2, 3, 6));
        let canonical = lie::from_rt(&rotation, &(x.narrow(2, 0, 3) * *range));
        (lie::compose(&scene.frame, &canonical), gripper.expect("at least one DDIM step"))
    }

    /// The chain's loss and the gripper term (`grippers [B, P]`): one draw at the
    /// equivariant last step, or `noise_draws` invariant steps per window.
    fn se3_loss(
        &self,
        scene: &Scene,
        canonical: &Tensor,
        h0: &Tensor,
        grippers: &Tensor,
        rng: &mut ChaCha8Rng,
    ) -> Tensor {
        let b = h0.size()[0];
        let steps = self.config.diffusion.steps;
        if rng.gen_bool(self.config.equivariant_probability) {
            let eps = randn(rng, &[b, self.poses(), 6]).to_device(self.device);
            let h1 = self.diffusion.add_noise(canonical, &eps, &vec![1; b as usize]);
            let (relative, gripper) =
                self.equivariant_step(scene, &pose_numbers(&h1), &self.step_fraction(scene, 1, steps));
            let pose = Se3Diffusion::loss(&relative, &Se3Diffusion::target(h0, &h1));
            return pose + (gripper - grippers).square().mean(Kind::Float);
        }
        let draws = self.config.noise_draws as i64;
        let ks: Vec<usize> = (0..b * draws).map(|_| rng.gen_range(2..=steps)).collect();
        let eps = randn(rng, &[b * draws, self.poses(), 6]).to_device(self.device);
        let clean = canonical.repeat_interleave_self_int(draws, 0, None);
        let hk = self.diffusion.add_noise(&clean, &eps, &ks);
        let numbers = self.invariant_numbers(scene, &pose_numbers(&hk), &self.step_fractions(scene, &ks, steps));
        let (relative, gripper) = numbers_to_transform(&numbers);
        let pose = Se3Diffusion::loss(&relative, &Se3Diffusion::target(&clean, &hk));
        pose + (gripper - grippers.repeat_interleave_self_int(draws, 0, None)).square().mean(Kind::Float)
    }

    /// DP3's DDPM loss on the canonical chunk's numbers, `noise_draws` per window,
    /// and the gripper term.
    fn euclidean_loss(&self, scene: &Scene, canonical: &Tensor, grippers: &Tensor, rng: &mut ChaCha8Rng) -> Tensor {
        let (ddim, range) = self.euclidean.as_ref().expect("the Euclidean process");
        let draws = self.config.noise_draws as i64;
        let x0 = Self::to_euclidean(canonical, *range).repeat_interleave_self_int(draws, 0, None);
        let n = x0.size()[0];
        let noise = randn(rng, &x0.size()).to_kind(x0.kind()).to_device(self.device);
        let t = ddim.timesteps_from_uniform(&uniform(rng, n as usize)).to_device(self.device);
        let noisy = ddim.add_noise(&x0, &noise, &t);
        let step = t.to_kind(x0.kind()) / ddim.config.train_steps as f64;
        let out = self.invariant_numbers(scene, &noisy, &step);
        let pose = (out.narrow(2, 0, POSE_NUMBERS) - ddim.target(&x0, &noise)).square().mean(Kind::Float);
        pose + (out.select(2, 9) - grippers.repeat_interleave_self_int(draws, 0, None)).square().mean(Kind::Float)
    }
}

/// Translation (m) and rotation (rad) errors of poses, each the mean over the poses.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct PoseError {
    pub translation: f64,
    pub rotation: f64,
}

impl PoseError {
    /// Of `a` against `b`, both `[..., 4, 4]`: the two terms of [`Se3Diffusion::loss`].
    fn of(a: &Tensor, b: &Tensor) -> Self {
        let (angle, shift) = Se3Diffusion::errors(a, b);
        let mean = |t: Tensor| t.mean(Kind::Double).double_value(&[]);
        Self { translation: mean(shift), rotation: mean(angle) }
    }

    /// The mean of `parts` weighted by their window counts.
    fn weighted(parts: &[(Self, usize)]) -> Self {
        let n: usize = parts.iter().map(|p| p.1).sum();
        let f = |g: fn(&Self) -> f64| parts.iter().map(|(e, w)| g(e) * *w as f64).sum::<f64>() / n.max(1) as f64;
        Self { translation: f(|e| e.translation), rotation: f(|e| e.rotation) }
    }
}

/// The SE(3) chain measured on one batch of training windows, teacher-forced: where
/// it loses the demonstrated poses (the paper's Algorithms give no other view of it).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ChainDiagnosis {
    pub windows: usize,
    /// The invariant net's loss (mean angle + mean translation error, as trained) at
    /// one k drawn uniformly in each bucket `[lo, hi]` per window.
    pub loss_by_k: Vec<(usize, usize, f64)>,
    /// The last step's loss at k = 1.
    pub last_step_loss: f64,
    /// H⁰ after the last step from H¹ drawn by the forward process, against the demo's.
    pub last_step_from_forward: PoseError,
    /// H⁰ after the last step from the sampler's own H¹ (the chain run from the
    /// identity), against the demo's: the plan the policy executes.
    pub last_step_from_sampler: PoseError,
    /// The sampler's H¹ against the forward process's noise-free one, `F·Exp(√ᾱ₁ Log C)`.
    pub sampler_h1_off_path: PoseError,
    /// The cloud anchor against each arm's first demonstrated pose ([`Anchor::Cloud`]).
    pub anchor: Option<PoseError>,
}

impl ChainDiagnosis {
    /// The window-weighted mean of several batches' diagnoses.
    pub fn merge(parts: &[ChainDiagnosis]) -> Option<ChainDiagnosis> {
        let first = parts.first()?;
        let n: usize = parts.iter().map(|p| p.windows).sum();
        let mean =
            |f: &dyn Fn(&ChainDiagnosis) -> f64| parts.iter().map(|p| f(p) * p.windows as f64).sum::<f64>() / n as f64;
        let errors = |f: &dyn Fn(&ChainDiagnosis) -> PoseError| {
            PoseError::weighted(&parts.iter().map(|p| (f(p), p.windows)).collect::<Vec<_>>())
        };
        Some(ChainDiagnosis {
            windows: n,
            loss_by_k: (0..first.loss_by_k.len())
                .map(|i| (first.loss_by_k[i].0, first.loss_by_k[i].1, mean(&|p| p.loss_by_k[i].2)))
                .collect(),
            last_step_loss: mean(&|p| p.last_step_loss),
            last_step_from_forward: errors(&|p| p.last_step_from_forward),
            last_step_from_sampler: errors(&|p| p.last_step_from_sampler),
            sampler_h1_off_path: errors(&|p| p.sampler_h1_off_path),
            anchor: first.anchor.map(|_| errors(&|p| p.anchor.expect("every part of one model"))),
        })
    }
}

/// The k-buckets of [`ChainDiagnosis::loss_by_k`]: 2 … K cut at a tenth, a quarter,
/// a half and three quarters of K (K = 100: 2–10, 11–25, 26–50, 51–75, 76–100).
fn k_buckets(steps: usize) -> Vec<(usize, usize)> {
    let mut edges = vec![1];
    for f in [0.1, 0.25, 0.5, 0.75, 1.0] {
        let e = ((f * steps as f64) as usize).min(steps);
        if e > *edges.last().expect("one edge") {
            edges.push(e);
        }
    }
    edges.windows(2).map(|w| (w[0] + 1, w[1])).collect()
}

impl Etseed {
    fn diagnose(&self, batch: &Batch, rng: &mut ChaCha8Rng) -> ChainDiagnosis {
        let scene = self.scene(&batch.obs);
        let (h0, _) = rows_to_poses(&batch.action.to_device(self.device));
        let canonical = lie::compose(&lie::inverse(&scene.frame), &h0);
        let b = h0.size()[0];
        let steps = self.config.diffusion.steps;
        let loss_by_k = k_buckets(steps)
            .into_iter()
            .map(|(lo, hi)| {
                let ks: Vec<usize> = (0..b).map(|_| rng.gen_range(lo..=hi)).collect();
                let eps = randn(rng, &[b, self.poses(), 6]).to_device(self.device);
                let hk = self.diffusion.add_noise(&canonical, &eps, &ks);
                let numbers =
                    self.invariant_numbers(&scene, &pose_numbers(&hk), &self.step_fractions(&scene, &ks, steps));
                let (relative, _) = numbers_to_transform(&numbers);
                (lo, hi, Se3Diffusion::loss(&relative, &Se3Diffusion::target(&canonical, &hk)).double_value(&[]))
            })
            .collect();
        let last = |h1: &Tensor| {
            let (relative, _) = self.equivariant_step(&scene, &pose_numbers(h1), &self.step_fraction(&scene, 1, steps));
            (Se3Diffusion::last_step(&relative, h1), relative)
        };
        let eps = randn(rng, &[b, self.poses(), 6]).to_device(self.device);
        let forward_h1 = self.diffusion.add_noise(&canonical, &eps, &vec![1; b as usize]);
        let (from_forward, relative) = last(&forward_h1);
        let last_step_loss = Se3Diffusion::loss(&relative, &Se3Diffusion::target(&h0, &forward_h1)).double_value(&[]);
        let mut sampler_h1 = None;
        let (from_sampler, _) = self.diffusion.sample(self.start(&batch.obs), |k, h| {
            if k == 1 {
                sampler_h1 = Some(h.shallow_clone());
            }
            self.predict(&scene, k, h)
        });
        let noise_free = lie::exp(&(lie::log(&canonical) * self.diffusion.alpha_bar(1).sqrt()));
        let world = |h: &Tensor| lie::compose(&scene.frame, h);
        ChainDiagnosis {
            windows: b as usize,
            loss_by_k,
            last_step_loss,
            last_step_from_forward: PoseError::of(&from_forward, &h0),
            last_step_from_sampler: PoseError::of(&from_sampler, &h0),
            sampler_h1_off_path: PoseError::of(&world(&sampler_h1.expect("K ≥ 1")), &world(&noise_free)),
            anchor: scene.regressed.as_ref().map(|f| PoseError::of(f, &h0.narrow(1, 0, self.arms as i64))),
        }
    }
}

impl Model for Etseed {
    fn loss(&self, batch: &Batch, rng: &mut ChaCha8Rng) -> Tensor {
        let scene = self.scene(&batch.obs);
        let (h0, grippers) = rows_to_poses(&batch.action.to_device(self.device));
        let canonical = lie::compose(&lie::inverse(&scene.frame), &h0);
        let chain = match self.euclidean {
            None => self.se3_loss(&scene, &canonical, &h0, &grippers, rng),
            Some(_) => self.euclidean_loss(&scene, &canonical, &grippers, rng),
        };
        match &scene.regressed {
            // The cloud anchor regresses each arm's first pose of the chunk.
            Some(f) => chain + Se3Diffusion::loss(f, &h0.narrow(1, 0, self.arms as i64)),
            None => chain,
        }
    }

    fn sample(&self, obs: &ObsBatch, noise: &mut Noise) -> Tensor {
        let (poses, grippers) = match self.euclidean {
            None => self.denoise(obs, self.start(obs)),
            Some(_) => {
                let noise = noise.randn(&[self.poses(), POSE_NUMBERS]);
                self.denoise_euclidean(obs, noise.to_kind(obs.cloud.kind()).to_device(self.device))
            }
        };
        self.poses_to_rows(&poses, &grippers.clamp(0.0, 1.0))
    }

    fn chain_diagnosis(&self, batch: &Batch, rng: &mut ChaCha8Rng) -> Option<ChainDiagnosis> {
        (self.euclidean.is_none()).then(|| self.diagnose(batch, rng))
    }

    /// The intermediate poses are shown with the sample's grippers (the Euclidean
    /// ablation's intermediate samples are not poses: the sample alone).
    fn sample_path(&self, obs: &ObsBatch, noise: &mut Noise) -> Vec<Tensor> {
        if self.euclidean.is_some() {
            return vec![self.sample(obs, noise)];
        }
        let mut path = Vec::new();
        let (poses, grippers) = self.denoise_along(obs, self.start(obs), Some(&mut path), true);
        let grippers = grippers.clamp(0.0, 1.0);
        path.push(poses);
        path.iter().map(|p| self.poses_to_rows(p, &grippers)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{motion, moved, moved_rows};

    fn config() -> EtseedConfig {
        EtseedConfig {
            points: 24,
            knn: 6,
            channels: 4,
            layers: 1,
            position_degree: 1,
            orientation_degree: 2,
            radial_hidden: 8,
            scene_channels: 4,
            head: vec![16],
            noise_draws: 2,
            diffusion: Se3DiffusionConfig { steps: 4, rotation_scale: 0.05, translation_scale: 0.03 },
            equivariant_probability: 0.1,
            revision: REVISION,
            backbone: EtseedBackbone::default(),
            process: EtseedProcess::default(),
            anchor: Anchor::default(),
        }
    }

    /// One arm, 24 points.
    fn observation(b: i64) -> ObsBatch {
        crate::testing::observation(b, 24, 1)
    }

    #[test]
    fn the_sampler_returns_the_moved_poses_for_a_moved_scene() {
        // Proposition 2, in f64: from the same initial poses, a cloud and state moved
        // by g give g·A⁰, and every intermediate A^k is unchanged.
        let mut vs = nn::VarStore::new(Device::Cpu);
        let m = Etseed::new(vs.root(), &config(), Horizons::new(2, 4, 2).unwrap(), 10, None);
        vs.double();
        let obs = observation(2);
        let start = lie::exp(&(Tensor::randn([2, 4, 6], (Kind::Double, Device::Cpu)) * 0.3));
        let (a0, g0) = tch::no_grad(|| m.denoise(&obs, start.shallow_clone()));
        for seed in 0..3 {
            let (r, t) = motion(seed);
            let (a1, g1) = tch::no_grad(|| m.denoise(&moved(&obs, &r, &t), start.shallow_clone()));
            let g = lie::from_rt(&r, &t);
            let err = (lie::compose(&g, &a0) - a1).abs().max().double_value(&[]);
            assert!(err < 1e-9, "poses: {err}");
            assert!((&g0 - g1).abs().max().double_value(&[]) < 1e-9, "grippers");
        }
        // A plan that reuses its scene is the plan of K independent passes.
        let (a2, _) = tch::no_grad(|| m.denoise_without_reuse(&obs, start.shallow_clone()));
        assert!((a2 - &a0).abs().max().double_value(&[]) < 1e-12, "reuse changed the plan");
    }

    /// The training loss of `m` on a random batch, checked unchanged (1e-9, f64) when
    /// scene and demonstration move together by each of 3 motions; returns it.
    fn assert_the_loss_is_invariant(m: &Etseed, label: &str) -> f64 {
        let obs = observation(2);
        let poses = lie::exp(&(Tensor::randn([2, 4, 6], (Kind::Double, Device::Cpu)) * 0.4));
        let action = m.poses_to_rows(&poses, &Tensor::rand([2, 4], (Kind::Double, Device::Cpu)));
        let loss = |obs: ObsBatch, action: Tensor| {
            let mut rng = <ChaCha8Rng as rand::SeedableRng>::seed_from_u64(5);
            m.loss(&Batch { obs, action, frames: None }, &mut rng).double_value(&[])
        };
        let l0 = loss(obs.to_device(Device::Cpu), action.shallow_clone());
        for seed in 0..3 {
            let (r, t) = motion(seed);
            let l1 = loss(moved(&obs, &r, &t), moved_rows(&action, &r, &t));
            assert!((l1 - l0).abs() < 1e-9, "{label}: {l0} vs {l1}");
        }
        l0
    }

    #[test]
    fn the_training_loss_is_unchanged_when_scene_and_demonstration_move_together() {
        // Both targets are well-posed: the invariant steps' is a function of the
        // canonical chunk, the equivariant step's moves with the scene as its output.
        for equivariant_probability in [0.0, 1.0] {
            let mut vs = nn::VarStore::new(Device::Cpu);
            let cfg = EtseedConfig { equivariant_probability, ..config() };
            let m = Etseed::new(vs.root(), &cfg, Horizons::new(2, 4, 2).unwrap(), 10, None);
            vs.double();
            assert_the_loss_is_invariant(&m, &format!("p_eqv {equivariant_probability}"));
        }
    }

    fn euclidean() -> EtseedConfig {
        let diffusion = DiffusionConfig {
            train_steps: 4,
            inference_steps: 2,
            prediction: crate::diffusion::Prediction::Sample,
            clip_sample: true,
            set_alpha_to_one: true,
        };
        EtseedConfig { process: EtseedProcess::Euclidean(EuclideanProcess { diffusion }), ..config() }
    }

    fn point_net(inputs: InputFrame) -> EtseedConfig {
        let pn = PointNetConfig { point_dims: vec![8, 8], cloud_out: 8, state_dims: vec![8], inputs };
        EtseedConfig { backbone: EtseedBackbone::PointNet(pn), ..config() }
    }

    /// Chunk rows `[B, 4, 10]` sampled from `obs` and from `obs` moved by each of 3 motions,
    /// from the same noise, with the rows of g·(the first) for each.
    fn samples_of_moved_scenes(m: &Etseed, obs: &ObsBatch) -> Vec<(Tensor, Tensor)> {
        let sample = |o: &ObsBatch| tch::no_grad(|| m.sample(o, &mut Noise::seeded(9, o.batch_size())));
        let a0 = sample(obs);
        (0..3)
            .map(|seed| {
                let (r, t) = motion(seed);
                (sample(&moved(obs, &r, &t)), moved_rows(&a0, &r, &t))
            })
            .collect()
    }

    #[test]
    fn the_euclidean_ablation_samples_the_moved_chunk_for_a_moved_scene_and_trains_invariantly() {
        // In E's frame the Euclidean process keeps the policy exactly equivariant,
        // so the ablation isolates the process (f64).
        let mut vs = nn::VarStore::new(Device::Cpu);
        let m = Etseed::new(vs.root(), &euclidean(), Horizons::new(2, 4, 2).unwrap(), 10, Some(0.4));
        vs.double();
        assert!(m.equivariant.is_none(), "the Euclidean process has no last-step network");
        assert_exactly_equivariant(&m, "Euclidean");
    }

    /// Samples of moved scenes are the moved samples, and the loss is unchanged (f64, 1e-9).
    fn assert_exactly_equivariant(m: &Etseed, label: &str) {
        for (got, expected) in samples_of_moved_scenes(m, &observation(2)) {
            let err = (got - expected).abs().max().double_value(&[]);
            assert!(err < 1e-9, "{label} rows: {err}");
        }
        let l0 = assert_the_loss_is_invariant(m, label);
        assert!(l0.is_finite() && l0 > 0.0);
    }

    #[test]
    fn the_one_change_point_net_ablation_follows_a_moved_scene_exactly() {
        // Reading ET-SEED's inputs in E's frame, with the last step placed by E, the
        // point networks keep the policy exactly equivariant (f64): only the networks differ.
        let mut vs = nn::VarStore::new(Device::Cpu);
        let m = Etseed::new(vs.root(), &point_net(InputFrame::EndEffector), Horizons::new(2, 4, 2).unwrap(), 10, None);
        vs.double();
        assert_exactly_equivariant(&m, "point networks in E's frame");
    }

    #[test]
    fn the_world_point_net_ablation_trains_but_does_not_follow_a_moved_scene() {
        let obs = observation(2);
        let poses = lie::exp(&(Tensor::randn([2, 4, 6], (Kind::Double, Device::Cpu)) * 0.4));
        let rows = |m: &Etseed| m.poses_to_rows(&poses, &Tensor::rand([2, 4], (Kind::Double, Device::Cpu)));
        // Both networks (steps K … 2 and the last) take gradients.
        for equivariant_probability in [0.0, 1.0] {
            let mut vs = nn::VarStore::new(Device::Cpu);
            let cfg = EtseedConfig { equivariant_probability, ..point_net(InputFrame::World) };
            let m = Etseed::new(vs.root(), &cfg, Horizons::new(2, 4, 2).unwrap(), 10, None);
            vs.double();
            let mut rng = <ChaCha8Rng as rand::SeedableRng>::seed_from_u64(1);
            let loss = m.loss(&Batch { obs: obs.to_device(Device::Cpu), action: rows(&m), frames: None }, &mut rng);
            assert!(loss.double_value(&[]).is_finite());
            loss.backward();
            let net = if equivariant_probability == 0.0 { "invariant" } else { "equivariant" };
            let with_grad = vs.variables().into_iter().filter(|(name, v)| name.starts_with(net) && v.grad().defined());
            assert!(with_grad.count() > 0, "the {net} point network takes gradients");
        }
        let mut vs = nn::VarStore::new(Device::Cpu);
        let m = Etseed::new(vs.root(), &point_net(InputFrame::World), Horizons::new(2, 4, 2).unwrap(), 10, None);
        vs.double();
        // Not a symmetry of this network: the same noise gives another chunk than g·A.
        for (got, expected) in samples_of_moved_scenes(&m, &obs) {
            assert_eq!(got.size(), [2, 4, 10]);
            let err = (got - expected).abs().max().double_value(&[]);
            assert!(err > 1e-3, "a plain point network followed the motion to {err}");
        }
    }

    fn anchored(anchor: Anchor) -> EtseedConfig {
        EtseedConfig { anchor, ..config() }
    }

    /// `obs` with its cloud alone moved by (r, t): the arm's state as it was.
    fn cloud_moved(obs: &ObsBatch, r: &Tensor, t: &Tensor) -> ObsBatch {
        let b = obs.cloud.size()[0];
        let cloud = crate::augment::transform_points(&obs.cloud, &r.expand([b, 3, 3], false), &t.expand([b, 3], false));
        ObsBatch { cloud, state: obs.state.shallow_clone() }
    }

    /// The largest error (f64) of the plans `[B, 4, 10]` sampled for a cloud moved alone
    /// by each of 3 motions against the first plan moved by it.
    fn error_when_the_object_moves_alone(m: &Etseed) -> f64 {
        let obs = observation(2);
        let sample = |o: &ObsBatch| tch::no_grad(|| m.sample(o, &mut Noise::seeded(9, o.batch_size())));
        let a0 = sample(&obs);
        (0..3)
            .map(|seed| {
                let (r, t) = motion(seed);
                let err = (sample(&cloud_moved(&obs, &r, &t)) - moved_rows(&a0, &r, &t)).abs().max();
                err.double_value(&[])
            })
            .fold(0.0, f64::max)
    }

    #[test]
    fn reading_the_cloud_alone_the_plan_moves_with_the_object_wherever_the_arm_is() {
        // f64: the object's cloud moved by g with the arm's state fixed moves the plan by
        // g to 1e-9, for the cloud anchor (a pose regressed from the cloud) and the
        // world chain. The mutation it fails on is the end-effector anchor, which
        // reads the arm's pose (`etseed`): its plans do not follow the object alone.
        for anchor in [Anchor::Cloud, Anchor::World, Anchor::EndEffector] {
            let mut vs = nn::VarStore::new(Device::Cpu);
            let m = Etseed::new(vs.root(), &anchored(anchor), Horizons::new(2, 4, 2).unwrap(), 10, None);
            vs.double();
            let err = error_when_the_object_moves_alone(&m);
            match anchor {
                Anchor::EndEffector => assert!(err > 1e-3, "the end-effector anchor followed the object to {err}"),
                _ => assert!(err < 1e-9, "{anchor:?}: {err}"),
            }
        }
        // The cloud anchor's training loss is unchanged when scene and demo move
        // together, at both nets. The world chain's is not, at either: its targets
        // H⁰(H^k)⁻¹ are world transforms (only its sampler, started at the world's
        // identity, is equivariant: the paper's chain as written).
        for equivariant_probability in [0.0, 1.0] {
            let mut vs = nn::VarStore::new(Device::Cpu);
            let cfg = EtseedConfig { equivariant_probability, ..anchored(Anchor::Cloud) };
            let m = Etseed::new(vs.root(), &cfg, Horizons::new(2, 4, 2).unwrap(), 10, None);
            vs.double();
            assert_the_loss_is_invariant(&m, &format!("the cloud anchor, p_eqv {equivariant_probability}"));
        }
    }

    #[test]
    fn the_cloud_anchor_reads_no_arm_pose_and_its_net_takes_gradients() {
        // The plan of the cloud anchor does not change when only the arm's poses do
        // (the grippers kept); its anchor net and both chain nets train.
        let mut vs = nn::VarStore::new(Device::Cpu);
        let m = Etseed::new(vs.root(), &anchored(Anchor::Cloud), Horizons::new(2, 4, 2).unwrap(), 10, None);
        vs.double();
        let obs = observation(2);
        let other = observation(2);
        let grip = |o: &ObsBatch| o.state.reshape([2, 2, 1, 10]).narrow(3, 9, 1);
        let poses = other.state.reshape([2, 2, 1, 10]).narrow(3, 0, 9);
        let state = Tensor::cat(&[poses, grip(&obs)], 3).reshape([2, 2, 10]);
        let arm_moved = ObsBatch { cloud: obs.cloud.shallow_clone(), state };
        let sample = |o: &ObsBatch| tch::no_grad(|| m.sample(o, &mut Noise::seeded(3, 2)));
        assert!((sample(&obs) - sample(&arm_moved)).abs().max().double_value(&[]) < 1e-12);
        for equivariant_probability in [0.0, 1.0] {
            let mut vs = nn::VarStore::new(Device::Cpu);
            let cfg = EtseedConfig { equivariant_probability, ..anchored(Anchor::Cloud) };
            let m = Etseed::new(vs.root(), &cfg, Horizons::new(2, 4, 2).unwrap(), 10, None);
            vs.double();
            let poses = lie::exp(&(Tensor::randn([2, 4, 6], (Kind::Double, Device::Cpu)) * 0.4));
            let action = m.poses_to_rows(&poses, &Tensor::rand([2, 4], (Kind::Double, Device::Cpu)));
            let mut rng = <ChaCha8Rng as rand::SeedableRng>::seed_from_u64(2);
            m.loss(&Batch { obs: obs.to_device(Device::Cpu), action, frames: None }, &mut rng).backward();
            let net = if equivariant_probability == 0.0 { "invariant" } else { "equivariant" };
            for part in ["anchor", net] {
                let trained = vs.variables().into_iter().any(|(n, v)| n.starts_with(part) && v.grad().defined());
                assert!(trained, "p_eqv {equivariant_probability}: the {part} net takes gradients");
            }
        }
    }

    #[test]
    fn with_the_true_transforms_for_nets_the_sampler_returns_the_demonstrated_poses() {
        // The oracle sampler, f64: the nets replaced by the true Ĥ^{k→0} = C (H^k)⁻¹ of
        // the canonical chunk C = F⁻¹H⁰ (k ≥ 2) and H⁰ (H¹)⁻¹ (the last step), from the
        // identity, returns H⁰; and its H¹ is the forward process's noise-free one,
        // Exp(√ᾱ₁ Log C). Mutations it fails on: the official code's λ₁ (√ᾱ_k for √α_k)
        // leaves H¹ short of that, and a last step composed on the right (H¹ Ĥ) misses H⁰.
        let mut vs = nn::VarStore::new(Device::Cpu);
        let cfg = EtseedConfig {
            diffusion: Se3DiffusionConfig { steps: 100, rotation_scale: 0.05, translation_scale: 0.03 },
            ..anchored(Anchor::Cloud)
        };
        let m = Etseed::new(vs.root(), &cfg, Horizons::new(2, 4, 2).unwrap(), 10, None);
        vs.double();
        let obs = observation(2);
        let scene = tch::no_grad(|| m.scene(&obs));
        let h0 = lie::exp(&(Tensor::randn([2, 4, 6], (Kind::Double, Device::Cpu)) * 0.5));
        let canonical = lie::compose(&lie::inverse(&scene.frame), &h0);
        let mut h1 = None;
        let (got, _) = m.diffusion.sample(m.start(&obs), |k, h| {
            if k == 1 {
                h1 = Some(h.shallow_clone());
                return (Se3Diffusion::target(&h0, h), Some(Tensor::zeros([2, 4], (Kind::Double, Device::Cpu))));
            }
            (Se3Diffusion::target(&canonical, h), None)
        });
        assert!((got - &h0).abs().max().double_value(&[]) < 1e-9, "the oracle's plan is H⁰");
        let forward = lie::exp(&(lie::log(&canonical) * m.diffusion.alpha_bar(1).sqrt()));
        let err = (h1.unwrap() - forward).abs().max().double_value(&[]);
        assert!(err < 1e-6, "H¹ is off the forward process's path by {err}");
    }

    #[test]
    fn the_chain_diagnosis_covers_every_k_and_merges_by_windows() {
        assert_eq!(k_buckets(100), [(2, 10), (11, 25), (26, 50), (51, 75), (76, 100)]);
        assert_eq!(k_buckets(4), [(2, 2), (3, 3), (4, 4)]);
        let mut vs = nn::VarStore::new(Device::Cpu);
        let m = Etseed::new(vs.root(), &anchored(Anchor::Cloud), Horizons::new(2, 4, 2).unwrap(), 10, None);
        vs.double();
        let poses = lie::exp(&(Tensor::randn([3, 4, 6], (Kind::Double, Device::Cpu)) * 0.4));
        let action = m.poses_to_rows(&poses, &Tensor::rand([3, 4], (Kind::Double, Device::Cpu)));
        let batch = Batch { obs: observation(3), action, frames: None };
        let mut rng = <ChaCha8Rng as rand::SeedableRng>::seed_from_u64(4);
        let d = tch::no_grad(|| m.chain_diagnosis(&batch, &mut rng)).unwrap();
        assert_eq!((d.windows, d.loss_by_k.len()), (3, 3));
        assert!(d.anchor.is_some() && d.last_step_loss.is_finite() && d.last_step_from_sampler.translation > 0.0);
        let mut other = d.clone();
        (other.windows, other.last_step_loss) = (1, d.last_step_loss + 4.0);
        let merged = ChainDiagnosis::merge(&[d.clone(), other]).unwrap();
        assert_eq!(merged.windows, 4);
        assert!((merged.last_step_loss - (d.last_step_loss + 1.0)).abs() < 1e-12);
    }

    #[test]
    fn the_translation_range_is_the_largest_chunk_offset_from_the_end_effector() {
        // Two windows: E = (R, p); chunk poses E·(I, d) for known offsets d.
        let e = lie::exp(&Tensor::from_slice(&[0.1, -0.2, 0.3, 0.5, 0.2, 0.9]).reshape([1, 1, 6]));
        let offsets = Tensor::from_slice(&[0.01, 0.0, 0.0, 0.0, -0.07, 0.02, 0.03, 0.03, 0.0, 0.0, 0.0, 0.05])
            .reshape([1, 4, 3])
            .to_kind(Kind::Double);
        let local = lie::from_rt(
            &lie::identity(&[1, 4], (Kind::Double, Device::Cpu)).narrow(2, 0, 3).narrow(3, 0, 3),
            &offsets,
        );
        let chunk = lie::compose(&e.expand([1, 4, 4, 4], false), &local);
        let (r, t) = lie::to_rt(&e);
        let state =
            Tensor::cat(&[t, lie::matrix_to_rot6d(&r), Tensor::zeros([1, 1, 1], (Kind::Double, Device::Cpu))], -1);
        let (cr, ct) = lie::to_rt(&chunk);
        let grip = Tensor::zeros([1, 4, 1], (Kind::Double, Device::Cpu));
        let action = Tensor::cat(&[ct, lie::matrix_to_rot6d(&cr), grip], -1);
        let range = fit_translation_range(&state.repeat([2, 1, 1]), &action.repeat([2, 1, 1]));
        assert!((range - 0.07).abs() < 1e-9, "{range}");
    }

    #[test]
    fn rows_round_trip_through_poses_and_training_gives_a_finite_loss() {
        let vs = nn::VarStore::new(Device::Cpu);
        let m = Etseed::new(vs.root(), &config(), Horizons::new(2, 4, 2).unwrap(), 10, None);
        let obs = observation(3);
        let obs = ObsBatch { cloud: obs.cloud.to_kind(Kind::Float), state: obs.state.to_kind(Kind::Float) };
        let poses = lie::exp(&(Tensor::randn([3, 4, 6], (Kind::Float, Device::Cpu)) * 0.4));
        let grip = Tensor::rand([3, 4], (Kind::Float, Device::Cpu));
        let rows = m.poses_to_rows(&poses, &grip);
        let (p2, g2) = rows_to_poses(&rows);
        assert!(
            (p2 - &poses).abs().max().double_value(&[]) < 1e-5 && (g2 - &grip).abs().max().double_value(&[]) < 1e-6
        );
        let mut rng = <ChaCha8Rng as rand::SeedableRng>::seed_from_u64(1);
        for _ in 0..4 {
            let loss = m
                .loss(&Batch { obs: obs.to_device(Device::Cpu), action: rows.shallow_clone(), frames: None }, &mut rng);
            assert!(loss.double_value(&[]).is_finite());
            loss.backward();
        }
        let out = m.sample(&obs, &mut Noise::seeded(1, 3));
        assert_eq!(out.size(), [3, 4, 10]);
        // The recorded path: H^K … H¹ in the world, then the same sample.
        let path = m.sample_path(&obs, &mut Noise::seeded(1, 3));
        assert_eq!(path.len(), config().diffusion.steps + 1);
        assert!(path.iter().all(|p| p.size() == [3, 4, 10]));
        assert_eq!(path.last().unwrap(), &out);
        // H^K is the identity of the canonical chunk: the latest end-effector pose.
        let latest = obs.state.select(1, 1).narrow(1, 0, 9);
        let first = path[0].narrow(2, 0, 9);
        assert!((first - latest.unsqueeze(1)).abs().max().double_value(&[]) < 1e-5);
    }
}
