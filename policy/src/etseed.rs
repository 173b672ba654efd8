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
//! predict: trained that way it did not learn `open_door`, 2% T). Proposition 2 holds
//! exactly either way.
//!
//! Node inputs, for every point: type-0 — its rgb, the 9 numbers of every noisy
//! canonical pose (translation and the two rotation columns, as scalars), k/K, the
//! observed grippers, and the point in each arm's latest end-effector frame
//! (`E⁻¹ x`, invariant); type-1 — per arm and observation frame, the end-effector
//! position relative to the point and the two rotation columns. The official code
//! reads neither of the last two (nor the state at all); every other method here reads
//! the state, and in these forms it keeps the nets exactly invariant and equivariant.
//!
//! - Invariant net: type-0 outputs mean-pooled over the points: a translation and six
//!   numbers (→ Gram–Schmidt) per pose, the relative transform `Ĥ^{k→0}`.
//! - Equivariant net: per pose, a heat map over the points (softmax → weighted
//!   centroid c), a type-0 offset o and two type-1 vectors (→ Gram–Schmidt → R):
//!   `Ĥ^{1→0} = (R, c + R·o)`. Both transform with the cloud, so `H⁰ = Ĥ^{1→0} H¹`
//!   does (Proposition 2).
//! - The gripper, which the paper does not diffuse, is one type-0 output per pose of
//!   each position net, regressed (mean squared error) to the clean action's; the
//!   sampler uses the equivariant net's.
//!
//! Training draws the equivariant net with probability `equivariant_probability`
//! (the official 0.1) at k = 1, otherwise the invariant net at k uniform in 2 ..= K.

use crate::data::{Batch, ObsBatch};
use crate::equibot::ARM_DIM;
use crate::horizons::Horizons;
use crate::lie;
use crate::model::Model;
use crate::nets::se3t::{Features, Fibre, Graph, Se3Transformer, from_harmonic_order, to_harmonic_order};
use crate::se3_diffusion::{Se3Diffusion, Se3DiffusionConfig};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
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
    pub diffusion: Se3DiffusionConfig,
    pub equivariant_probability: f64,
    /// What the model computes, raised when that changes, so that checkpoints and
    /// grid results of an older ET-SEED are refused or recomputed rather than taken
    /// for this one: 1 = the chain on world poses (files without the field),
    /// 2 = the chain relative to the end effector (this module).
    #[serde(default = "first_revision")]
    pub revision: u32,
}

/// The revision of this module's model (see [`EtseedConfig::revision`]).
pub const REVISION: u32 = 2;

fn first_revision() -> u32 {
    1
}

/// One of the two networks: a position and an orientation transformer.
#[derive(Debug)]
struct Backbone {
    position: Se3Transformer,
    orientation: Se3Transformer,
}

#[derive(Debug)]
pub struct Etseed {
    invariant: Backbone,
    equivariant: Backbone,
    diffusion: Se3Diffusion,
    config: EtseedConfig,
    horizons: Horizons,
    arms: usize,
    device: Device,
}

/// The parts of the network input fixed by the observation (see [`Etseed::scene`]).
struct Scene {
    /// `[B, N, 3]`
    xyz: Tensor,
    graph: Graph,
    /// `[B, N, 3]`
    rgb: Tensor,
    /// The observed grippers, `[B, N, To·arms]` (the same on every point).
    grippers: Tensor,
    /// The point in each arm's latest end-effector frame, `[B, N, 3·arms]`.
    local: Tensor,
    /// Type-1 inputs `[B·N, 3·To·arms, 3]`.
    vectors: Tensor,
    /// The latest end-effector pose E of each predicted pose's arm, `[B, P, 4, 4]`:
    /// the frame of the canonical chunk.
    frame: Tensor,
}

fn fibre(degree: usize, channels: usize) -> Fibre {
    vec![channels; degree + 1]
}

impl Etseed {
    /// `dim` = D = 10·arms.
    pub fn new(p: nn::Path, config: &EtseedConfig, horizons: Horizons, dim: usize) -> Self {
        assert!(dim.is_multiple_of(ARM_DIM) && dim > 0, "ET-SEED rows hold {ARM_DIM} numbers per arm, not {dim}");
        assert_eq!(config.revision, REVISION, "an ET-SEED of revision {} is not this model", config.revision);
        let arms = dim / ARM_DIM;
        let poses = horizons.pred() * arms;
        let frames = horizons.obs() * arms;
        let input: Fibre = vec![3 + 9 * poses + 1 + frames + 3 * arms, 3 * frames];
        let c = config.channels;
        let t = |q: nn::Path, degree: usize, out: Fibre| {
            Se3Transformer::new(q, &input, &fibre(degree, c), config.layers, &out, config.radial_hidden)
        };
        let invariant = Backbone {
            position: t(&p / "invariant" / "position", config.position_degree, vec![4 * poses]),
            orientation: t(&p / "invariant" / "orientation", config.orientation_degree, vec![6 * poses]),
        };
        let equivariant = Backbone {
            position: t(&p / "equivariant" / "position", config.position_degree, vec![5 * poses]),
            orientation: t(&p / "equivariant" / "orientation", config.orientation_degree, vec![0, 2 * poses]),
        };
        Self {
            invariant,
            equivariant,
            diffusion: Se3Diffusion::new(config.diffusion),
            config: config.clone(),
            horizons,
            arms,
            device: p.device(),
        }
    }

    fn poses(&self) -> i64 {
        (self.horizons.pred() * self.arms) as i64
    }

    /// Where every plan starts, H^K = I (the latest end-effector poses), `[B, P, 4, 4]`.
    fn start(&self, obs: &ObsBatch) -> Tensor {
        lie::identity(&[obs.batch_size() as i64, self.poses()], (Kind::Float, self.device))
    }

    /// What the networks read of an observation that does not change over the K
    /// denoising steps of a plan: the latest cloud, its graph, and the node inputs
    /// other than the noisy poses and the step.
    fn scene(&self, obs: &ObsBatch) -> Scene {
        let to = obs.cloud.size()[1];
        let cloud = obs.cloud.select(1, to - 1).narrow(1, 0, self.config.points as i64).to_device(self.device);
        let xyz = cloud.narrow(2, 0, 3);
        let s = xyz.size();
        let (b, n) = (s[0], s[1]);
        let degree = self.config.position_degree.max(self.config.orientation_degree);
        let graph = Graph::knn(&xyz, self.config.knn, degree);
        let frames = obs.state.to_device(self.device).reshape([b, -1, ARM_DIM as i64]);
        let f = frames.size()[1];
        let grippers = frames.select(2, 9).unsqueeze(1).expand([b, n, f], false);
        // [B, N, 3F, 3]: per frame, the position relative to the point and the two columns.
        let relative = frames.narrow(2, 0, 3).unsqueeze(1) - xyz.unsqueeze(2);
        let columns = |i: i64| frames.narrow(2, 3 + 3 * i, 3).unsqueeze(1).expand([b, n, f, 3], false);
        let vectors = Tensor::cat(&[relative, columns(0), columns(1)], 2);
        // [B, arms, 4, 4]: the latest frame's pose of each arm.
        let arms = self.arms as i64;
        let latest = frames.narrow(1, f - arms, arms);
        let e = lie::from_rt(&lie::rot6d_to_matrix(&latest.narrow(2, 3, 6)), &latest.narrow(2, 0, 3));
        let (er, et) = lie::to_rt(&e);
        // Rᵀ(x − t) per arm: [B, N, arms, 3].
        let local = (xyz.unsqueeze(2) - et.unsqueeze(1)).unsqueeze(-2).matmul(&er.unsqueeze(1)).squeeze_dim(-2);
        Scene {
            rgb: cloud.narrow(2, 3, 3),
            grippers,
            local: local.reshape([b, n, 3 * arms]),
            vectors: to_harmonic_order(&vectors).reshape([b * n, -1, 3]),
            frame: e.repeat([1, self.horizons.pred() as i64, 1, 1]),
            xyz,
            graph,
        }
    }

    /// Rows `[B, T, D]` → poses `[B, T·arms, 4, 4]` and grippers `[B, T·arms]`.
    pub fn rows_to_poses(&self, rows: &Tensor) -> (Tensor, Tensor) {
        let s = rows.size();
        let r = rows.reshape([s[0], -1, ARM_DIM as i64]);
        let rotation = lie::rot6d_to_matrix(&r.narrow(2, 3, 6));
        (lie::from_rt(&rotation, &r.narrow(2, 0, 3)), r.select(2, 9))
    }

    /// The inverse of [`Self::rows_to_poses`]: `[B, T, D]`.
    pub fn poses_to_rows(&self, poses: &Tensor, grippers: &Tensor) -> Tensor {
        let b = poses.size()[0];
        let (r, t) = lie::to_rt(poses);
        let rows = Tensor::cat(&[t, lie::matrix_to_rot6d(&r), grippers.unsqueeze(-1)], -1);
        rows.reshape([b, self.horizons.pred() as i64, -1])
    }

    /// Node features `[B·N, C, 2l+1]` of noisy canonical poses `hk [B, P, 4, 4]` at step `k`.
    fn node_features(&self, scene: &Scene, hk: &Tensor, k: usize) -> Features {
        let s = scene.xyz.size();
        let (b, n) = (s[0], s[1]);
        let (r, t) = lie::to_rt(hk);
        let pose_numbers =
            Tensor::cat(&[t, lie::matrix_to_rot6d(&r)], -1).reshape([b, 1, -1]).expand([b, n, -1], false);
        let step = scene.rgb.narrow(2, 0, 1).full_like(k as f64 / self.config.diffusion.steps as f64);
        let scalars = Tensor::cat(
            &[
                scene.rgb.shallow_clone(),
                pose_numbers,
                step,
                scene.grippers.shallow_clone(),
                scene.local.shallow_clone(),
            ],
            -1,
        );
        vec![Some(scalars.reshape([b * n, -1, 1])), Some(scene.vectors.shallow_clone())]
    }

    /// Mean over each cloud's points of node features `[B·N, C, m]` → `[B, C, m]`.
    fn pool(x: &Tensor, b: i64) -> Tensor {
        let s = x.size();
        x.reshape([b, -1, s[1], s[2]]).mean_dim(1, false, None::<Kind>)
    }

    /// The invariant net's relative transforms `[B, P, 4, 4]` and grippers `[B, P]`.
    fn invariant_step(&self, graph: &Graph, f: &Features, b: i64) -> (Tensor, Tensor) {
        let p = self.poses();
        let pos = Self::pool(self.invariant.position.forward(graph, f)[0].as_ref().unwrap(), b).reshape([b, p, 4]);
        let ori = Self::pool(self.invariant.orientation.forward(graph, f)[0].as_ref().unwrap(), b).reshape([b, p, 6]);
        let rotation = lie::rot6d_to_matrix(&ori);
        (lie::from_rt(&rotation, &pos.narrow(2, 0, 3)), pos.select(2, 3))
    }

    /// The equivariant net's relative transforms `[B, P, 4, 4]` and grippers `[B, P]`.
    fn equivariant_step(&self, graph: &Graph, f: &Features, xyz: &Tensor) -> (Tensor, Tensor) {
        let s = xyz.size();
        let (b, n, p) = (s[0], s[1], self.poses());
        let out = self.equivariant.position.forward(graph, f)[0].as_ref().unwrap().reshape([b, n, 5 * p]);
        let heat = out.narrow(2, 0, p).softmax(1, None::<Kind>); // [B, N, P]
        let centroid = heat.transpose(1, 2).bmm(xyz); // [B, P, 3]
        let pooled = out.narrow(2, p, 4 * p).mean_dim(1, false, None::<Kind>).reshape([b, p, 4]);
        let vectors = self.equivariant.orientation.forward(graph, f)[1].as_ref().unwrap().shallow_clone();
        let v = from_harmonic_order(&Self::pool(&vectors, b)).reshape([b, p, 2, 3]);
        let rotation = lie::gram_schmidt(&v.select(2, 0), &v.select(2, 1));
        let offset = rotation.matmul(&pooled.narrow(2, 0, 3).unsqueeze(-1)).squeeze_dim(-1);
        (lie::from_rt(&rotation, &(centroid + offset)), pooled.select(2, 3))
    }

    /// The whole sampler from given initial canonical poses `h [B, P, 4, 4]` (the
    /// identity in [`Model::sample`]): world poses `[B, P, 4, 4]` and grippers `[B, P]`.
    pub fn denoise(&self, obs: &ObsBatch, h: Tensor) -> (Tensor, Tensor) {
        self.denoise_along(obs, h, None)
    }

    /// [`Self::denoise`], pushing each intermediate H^K … H¹ placed in the world
    /// (`E·H^k`, `[B, P, 4, 4]`) onto `path` when one is given.
    fn denoise_along(&self, obs: &ObsBatch, h: Tensor, mut path: Option<&mut Vec<Tensor>>) -> (Tensor, Tensor) {
        let scene = self.scene(obs);
        let b = scene.xyz.size()[0];
        let mut h = h.to_device(self.device);
        for k in (1..=self.config.diffusion.steps).rev() {
            if let Some(path) = path.as_deref_mut() {
                path.push(lie::compose(&scene.frame, &h));
            }
            let f = self.node_features(&scene, &h, k);
            if k == 1 {
                let (relative, gripper) = self.equivariant_step(&scene.graph, &f, &scene.xyz);
                return (Se3Diffusion::last_step(&relative, &h), gripper);
            }
            let (relative, _) = self.invariant_step(&scene.graph, &f, b);
            h = self.diffusion.step(&relative, &h, k);
        }
        unreachable!("K ≥ 1 steps end in the equivariant one")
    }
}

impl Model for Etseed {
    fn loss(&self, batch: &Batch, rng: &mut ChaCha8Rng) -> Tensor {
        let b = batch.obs.batch_size();
        let scene = self.scene(&batch.obs);
        let (h0, grippers) = self.rows_to_poses(&batch.action.to_device(self.device));
        let canonical = lie::compose(&lie::inverse(&scene.frame), &h0);
        let last = rng.gen_bool(self.config.equivariant_probability);
        let k = if last { 1 } else { rng.gen_range(2..=self.config.diffusion.steps) };
        let eps = crate::random::randn(rng, &[b as i64, self.poses(), 6]).to_device(self.device);
        let hk = self.diffusion.add_noise(&canonical, &eps, &vec![k; b]);
        let f = self.node_features(&scene, &hk, k);
        let (relative, gripper, clean) = if last {
            let (r, g) = self.equivariant_step(&scene.graph, &f, &scene.xyz);
            (r, g, h0)
        } else {
            let (r, g) = self.invariant_step(&scene.graph, &f, b as i64);
            (r, g, canonical)
        };
        Se3Diffusion::loss(&relative, &Se3Diffusion::target(&clean, &hk))
            + (gripper - grippers).square().mean(Kind::Float)
    }

    fn sample(&self, obs: &ObsBatch, _rng: &mut ChaCha8Rng) -> Tensor {
        let (poses, grippers) = self.denoise(obs, self.start(obs));
        self.poses_to_rows(&poses, &grippers.clamp(0.0, 1.0))
    }

    /// The intermediate poses are shown with the sample's grippers.
    fn sample_path(&self, obs: &ObsBatch, _rng: &mut ChaCha8Rng) -> Vec<Tensor> {
        let mut path = Vec::new();
        let (poses, grippers) = self.denoise_along(obs, self.start(obs), Some(&mut path));
        let grippers = grippers.clamp(0.0, 1.0);
        path.push(poses);
        path.iter().map(|p| self.poses_to_rows(p, &grippers)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Unit, Vector3};

    fn config() -> EtseedConfig {
        EtseedConfig {
            points: 24,
            knn: 6,
            channels: 4,
            layers: 1,
            position_degree: 1,
            orientation_degree: 2,
            radial_hidden: 8,
            diffusion: Se3DiffusionConfig { steps: 4, rotation_scale: 0.05, translation_scale: 0.03 },
            equivariant_probability: 0.1,
            revision: REVISION,
        }
    }

    /// A random rigid motion as (R `[3, 3]`, t `[3]`) f64 tensors.
    fn motion(seed: u64) -> (Tensor, Tensor) {
        let axis = Unit::new_normalize(Vector3::new(0.2 + seed as f64, -1.0, 0.5 * seed as f64 - 0.3));
        let m = Rotation3::from_axis_angle(&axis, 0.3 + 0.29 * seed as f64);
        let r = Tensor::from_slice(m.matrix().transpose().as_slice()).reshape([3, 3]); // row-major R
        (r, Tensor::from_slice(&[0.3 * seed as f64, -0.5, 1.0]))
    }

    fn observation(b: i64) -> ObsBatch {
        let xyz = Tensor::randn([b, 2, 24, 3], (Kind::Double, Device::Cpu)) * 0.2;
        let rgb = Tensor::rand([b, 2, 24, 3], (Kind::Double, Device::Cpu));
        let (poses, grip) = (
            lie::exp(&(Tensor::randn([b, 2, 6], (Kind::Double, Device::Cpu)) * 0.4)),
            Tensor::rand([b, 2, 1], (Kind::Double, Device::Cpu)),
        );
        let (r, t) = lie::to_rt(&poses);
        let state = Tensor::cat(&[t, lie::matrix_to_rot6d(&r), grip], -1);
        ObsBatch { cloud: Tensor::cat(&[xyz, rgb], -1), state }
    }

    fn moved(obs: &ObsBatch, r: &Tensor, t: &Tensor) -> ObsBatch {
        let b = obs.cloud.size()[0];
        let (r, t) = (r.expand([b, 3, 3], false), t.expand([b, 3], false));
        ObsBatch {
            cloud: crate::augment::transform_points(&obs.cloud, &r, &t),
            state: crate::augment::transform_poses(&obs.state, &r, &t),
        }
    }

    #[test]
    fn the_sampler_returns_the_moved_poses_for_a_moved_scene() {
        // Proposition 2, in f64: from the same initial poses, a cloud and state moved
        // by g give g·A⁰, and every intermediate A^k is unchanged.
        let mut vs = nn::VarStore::new(Device::Cpu);
        let m = Etseed::new(vs.root(), &config(), Horizons::new(2, 4, 2).unwrap(), 10);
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
    }

    #[test]
    fn the_training_loss_is_unchanged_when_scene_and_demonstration_move_together() {
        // Both targets are well-posed: the invariant steps' is a function of the
        // canonical chunk, the equivariant step's moves with the scene as its output.
        for equivariant_probability in [0.0, 1.0] {
            let mut vs = nn::VarStore::new(Device::Cpu);
            let cfg = EtseedConfig { equivariant_probability, ..config() };
            let m = Etseed::new(vs.root(), &cfg, Horizons::new(2, 4, 2).unwrap(), 10);
            vs.double();
            let obs = observation(2);
            let poses = lie::exp(&(Tensor::randn([2, 4, 6], (Kind::Double, Device::Cpu)) * 0.4));
            let action = m.poses_to_rows(&poses, &Tensor::rand([2, 4], (Kind::Double, Device::Cpu)));
            let loss = |obs: ObsBatch, action: Tensor| {
                let mut rng = <ChaCha8Rng as rand::SeedableRng>::seed_from_u64(5);
                m.loss(&Batch { obs, action }, &mut rng).double_value(&[])
            };
            let l0 = loss(obs.to_device(Device::Cpu), action.shallow_clone());
            for seed in 0..3 {
                let (r, t) = motion(seed);
                let moved_action =
                    crate::augment::transform_poses(&action, &r.expand([2, 3, 3], false), &t.expand([2, 3], false));
                let l1 = loss(moved(&obs, &r, &t), moved_action);
                assert!((l1 - l0).abs() < 1e-9, "p_eqv {equivariant_probability}: {l0} vs {l1}");
            }
        }
    }

    #[test]
    fn rows_round_trip_through_poses_and_training_gives_a_finite_loss() {
        let vs = nn::VarStore::new(Device::Cpu);
        let m = Etseed::new(vs.root(), &config(), Horizons::new(2, 4, 2).unwrap(), 10);
        let obs = observation(3);
        let obs = ObsBatch { cloud: obs.cloud.to_kind(Kind::Float), state: obs.state.to_kind(Kind::Float) };
        let poses = lie::exp(&(Tensor::randn([3, 4, 6], (Kind::Float, Device::Cpu)) * 0.4));
        let grip = Tensor::rand([3, 4], (Kind::Float, Device::Cpu));
        let rows = m.poses_to_rows(&poses, &grip);
        let (p2, g2) = m.rows_to_poses(&rows);
        assert!(
            (p2 - &poses).abs().max().double_value(&[]) < 1e-5 && (g2 - &grip).abs().max().double_value(&[]) < 1e-6
        );
        let mut rng = <ChaCha8Rng as rand::SeedableRng>::seed_from_u64(1);
        for _ in 0..4 {
            let loss = m.loss(&Batch { obs: obs.to_device(Device::Cpu), action: rows.shallow_clone() }, &mut rng);
            assert!(loss.double_value(&[]).is_finite());
            loss.backward();
        }
        let out = m.sample(&obs, &mut rng);
        assert_eq!(out.size(), [3, 4, 10]);
        // The recorded path: H^K … H¹ in the world, then the same sample.
        let path = m.sample_path(&obs, &mut rng);
        assert_eq!(path.len(), config().diffusion.steps + 1);
        assert!(path.iter().all(|p| p.size() == [3, 4, 10]));
        assert_eq!(path.last().unwrap(), &out);
        // H^K is the identity of the canonical chunk: the latest end-effector pose.
        let latest = obs.state.select(1, 1).narrow(1, 0, 9);
        let first = path[0].narrow(2, 0, 9);
        assert!((first - latest.unsqueeze(1)).abs().max().double_value(&[]) < 1e-5);
    }
}
