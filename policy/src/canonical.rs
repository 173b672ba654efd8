//! A method's network run in the end-effector frame: the control `dp3_canon` (DP3
//! in this frame), which says how much of a method's generalisation to new poses a
//! canonical frame alone buys.
//!
//! The frame of arm a is its latest observed end-effector pose `E_a` (the last state
//! row of the history, the frame ET-SEED's chain and node inputs use). The wrapped
//! model reads the cloud and the whole state in arm 0's frame (`E_0⁻¹ x`), so the
//! arms' poses relative to each other and to the scene are kept, and predicts each
//! arm's action rows in that arm's own frame (`E_a⁻¹ H`), where a chunk starts near
//! the identity; the sample is mapped back to the world by `E_a`. Under any motion
//! `g` of the scene and the arms together, `E_a → g E_a`: what the wrapped model reads
//! does not change, and its actions move by `g`, exactly, whatever the model.

use crate::augment::{transform_points, transform_poses};
use crate::data::{Batch, Demos, Normalizer, ObsBatch, Windows};
use crate::horizons::Horizons;
use crate::lie;
use crate::model::Model;
use crate::random::Noise;
use rand_chacha::ChaCha8Rng;
use sim::arm_row::WIDTH as ARM_DIM;
use tch::Tensor;

/// Each arm's latest observed end-effector pose, for a batch.
struct Frames {
    /// Per arm: rotation `[B, 3, 3]` and position `[B, 3]`.
    arms: Vec<(Tensor, Tensor)>,
}

impl Frames {
    /// From `state [B, To, 10·arms]`: each arm's pose in the last frame.
    fn of(state: &Tensor) -> Self {
        let s = state.size();
        let latest = state.select(1, s[1] - 1);
        let arms = (0..s[2] / ARM_DIM as i64)
            .map(|a| {
                let row = latest.narrow(1, a * ARM_DIM as i64, ARM_DIM as i64);
                (lie::rot6d_to_matrix(&row.narrow(1, 3, 6)), row.narrow(1, 0, 3))
            })
            .collect();
        Self { arms }
    }

    /// `(E_a⁻¹'s R, t)`: x ↦ Rᵀ(x − p).
    fn inverse(&self, a: usize) -> (Tensor, Tensor) {
        let (r, p) = &self.arms[a];
        let rt = r.transpose(1, 2);
        let t = -rt.bmm(&p.unsqueeze(2)).squeeze_dim(2);
        (rt, t)
    }

    fn to_device(&self, device: tch::Device) -> Self {
        Self { arms: self.arms.iter().map(|(r, p)| (r.to_device(device), p.to_device(device))).collect() }
    }

    /// The cloud and state of `obs` in arm 0's frame.
    fn observation(&self, obs: &ObsBatch) -> ObsBatch {
        let (r, t) = self.inverse(0);
        ObsBatch { cloud: transform_points(&obs.cloud, &r, &t), state: transform_poses(&obs.state, &r, &t) }
    }

    /// Rows `[B, T, 10·arms]`, arm a's mapped by `map(a)`.
    fn per_arm(&self, rows: &Tensor, map: impl Fn(usize) -> (Tensor, Tensor)) -> Tensor {
        let arms: Vec<Tensor> = (0..self.arms.len())
            .map(|a| {
                let (r, t) = map(a);
                transform_poses(&rows.narrow(2, (a * ARM_DIM) as i64, ARM_DIM as i64), &r, &t)
            })
            .collect();
        Tensor::cat(&arms, 2)
    }

    /// World action rows `[B, T, D]` → each arm's in its own frame.
    fn to_arms(&self, actions: &Tensor) -> Tensor {
        self.per_arm(actions, |a| self.inverse(a))
    }

    /// Each arm's rows in its own frame → the world.
    fn to_world(&self, actions: &Tensor) -> Tensor {
        self.per_arm(actions, |a| (self.arms[a].0.shallow_clone(), self.arms[a].1.shallow_clone()))
    }
}

/// `obs`'s cloud and state in arm 0's latest end-effector frame (what a model in this
/// frame reads; ET-SEED's one-change ablation reads it too).
pub fn in_end_effector_frame(obs: &ObsBatch) -> ObsBatch {
    Frames::of(&obs.state).observation(obs)
}

/// `batch` as the wrapped model reads it: the observation in arm 0's frame, each
/// arm's actions in its own.
pub fn to_end_effector(batch: &Batch) -> Batch {
    let frames = Frames::of(&batch.obs.state);
    Batch {
        obs: frames.observation(&batch.obs),
        action: frames.to_arms(&batch.action),
        frames: batch.frames.as_ref().map(Tensor::shallow_clone),
    }
}

/// The normaliser of what a model in the end-effector frame reads: fitted on every
/// training window (its first `points` points) in that frame, since an action
/// chunk's range relative to the frame grows with its distance from the observation.
pub fn fit_normalizer(demos: &Demos, horizons: Horizons, points: usize) -> Normalizer {
    let windows = Windows::new(&demos.episode_ends, horizons);
    let all: Vec<i64> = (0..windows.len() as i64).collect();
    let (mut clouds, mut states, mut actions) = (Vec::new(), Vec::new(), Vec::new());
    // A few hundred windows at a time: the whole dataset's clouds need not be gathered at once.
    for which in all.chunks(256) {
        let mut b = windows.batch(demos, which);
        b.obs.cloud = b.obs.cloud.narrow(2, 0, points as i64);
        let b = to_end_effector(&b);
        clouds.push(b.obs.cloud);
        states.push(b.obs.state);
        actions.push(b.action);
    }
    Normalizer::fit(&Tensor::cat(&clouds, 0), &Tensor::cat(&states, 0), &Tensor::cat(&actions, 0))
}

/// `inner`, reading and predicting in the end-effector frame (see the module doc);
/// like every model, it reads and returns world units.
pub struct InEndEffectorFrame {
    inner: Box<dyn Model>,
}

impl InEndEffectorFrame {
    pub fn new(inner: Box<dyn Model>) -> Self {
        Self { inner }
    }

    fn map_back(obs: &ObsBatch, samples: Vec<Tensor>) -> Vec<Tensor> {
        let frames = Frames::of(&obs.state);
        samples.iter().map(|x| frames.to_device(x.device()).to_world(x)).collect()
    }
}

impl Model for InEndEffectorFrame {
    fn loss(&self, batch: &Batch, rng: &mut ChaCha8Rng) -> Tensor {
        self.inner.loss(&to_end_effector(batch), rng)
    }

    /// The inner model's: a rigid motion of the clouds keeps what it precomputes from
    /// them (their kNN graphs).
    fn prepare(&mut self, demos: &Demos) {
        self.inner.prepare(demos)
    }

    fn sample(&self, obs: &ObsBatch, noise: &mut Noise) -> Tensor {
        Self::map_back(obs, vec![self.inner.sample(&in_end_effector_frame(obs), noise)]).remove(0)
    }

    fn sample_path(&self, obs: &ObsBatch, noise: &mut Noise) -> Vec<Tensor> {
        Self::map_back(obs, self.inner.sample_path(&in_end_effector_frame(obs), noise))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dp3::{self, Dp3};
    use crate::nets::UnetConfig;
    use crate::testing::{motion, moved, moved_rows, observation};
    use tch::{Device, Kind, nn};

    /// A small DP3 of two arms (D = 20) in the end-effector frame, in f64.
    fn model(vs: &mut nn::VarStore) -> InEndEffectorFrame {
        let mut config = dp3::preset(crate::schedule::Size::Small).model;
        (config.encoder.points, config.encoder.point_dims, config.encoder.cloud_out) = (16, vec![8, 8], 8);
        config.encoder.state_dims = vec![8];
        config.unet = UnetConfig { down_dims: vec![8, 16], kernel: 3, groups: 4, step_embed: 8 };
        let fit = observation(4, 16, 2);
        let normalizer = Normalizer::fit(&fit.cloud, &fit.state, &fit.state);
        let inner = Dp3::new(vs.root(), &config, Horizons::new(2, 4, 2).unwrap(), 20, normalizer);
        vs.double();
        InEndEffectorFrame::new(Box::new(inner))
    }

    #[test]
    fn a_moved_scene_gives_the_moved_chunk_and_the_same_loss() {
        let mut vs = nn::VarStore::new(Device::Cpu);
        let m = model(&mut vs);
        let obs = observation(3, 16, 2);
        let sample = |o: &ObsBatch| tch::no_grad(|| m.sample(o, &mut Noise::seeded(2, 3)));
        let a0 = sample(&obs);
        assert_eq!(a0.size(), [3, 4, 20]);
        let action = observation(3, 1, 2).state.repeat([1, 2, 1]); // [3, 4, 20] pose rows
        let loss = |batch: Batch| {
            let mut rng = <ChaCha8Rng as rand::SeedableRng>::seed_from_u64(5);
            m.loss(&batch, &mut rng).double_value(&[])
        };
        let l0 = loss(Batch { obs: obs.to_device(Device::Cpu), action: action.shallow_clone(), frames: None });
        for seed in 0..3 {
            let (r, t) = motion(seed);
            let err = (sample(&moved(&obs, &r, &t)) - moved_rows(&a0, &r, &t)).abs().max().double_value(&[]);
            assert!(err < 1e-9, "rows moved by motion {seed}: {err}");
            let l1 = loss(Batch { obs: moved(&obs, &r, &t), action: moved_rows(&action, &r, &t), frames: None });
            assert!((l1 - l0).abs() < 1e-9, "loss {l0} against {l1}");
        }
        // DP3 itself is not equivariant: the same motion moves its chunk otherwise.
        let mut vs = nn::VarStore::new(Device::Cpu);
        let plain = &model(&mut vs).inner;
        let (r, t) = motion(1);
        let world = |o: &ObsBatch| tch::no_grad(|| plain.sample(o, &mut Noise::seeded(2, 3)));
        let err = (world(&moved(&obs, &r, &t)) - moved_rows(&world(&obs), &r, &t)).abs().max().double_value(&[]);
        assert!(err > 1e-3, "{err}");
    }

    #[test]
    fn each_arm_predicts_in_its_own_frame_and_maps_back_exactly() {
        let obs = observation(2, 8, 2);
        let frames = Frames::of(&obs.state);
        // The latest state, as its own arm's action, is the identity in that arm's frame.
        let latest = obs.state.narrow(1, 1, 1);
        let own = frames.to_arms(&latest);
        let identity = Tensor::from_slice(&[0.0f64, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
        for a in 0..2 {
            let pose = own.narrow(2, 10 * a, 9).reshape([2, 9]);
            assert!((pose - &identity).abs().max().double_value(&[]) < 1e-12, "arm {a}");
        }
        assert!((frames.to_world(&own) - &latest).abs().max().double_value(&[]) < 1e-12);
        // The observation is in arm 0's frame: arm 0's latest pose is the identity there.
        let seen = frames.observation(&obs).state.select(1, 1).narrow(1, 0, 9);
        assert!((seen - identity.unsqueeze(0)).abs().max().double_value(&[]) < 1e-12);
        let _ = Kind::Double;
    }
}
