//! Demonstrations as tensors, the training windows cut from them, and the
//! normaliser fitted on them.
//!
//! Layout (the DP3 / Diffusion Policy one, as `scripted_demos` writes it): `T`
//! control steps over all episodes, `N` points per cloud, `D = 10·arms` numbers per
//! state or action (per arm: position, 6-D rotation, gripper). Windows are padded at
//! the episode edges as Diffusion Policy's sequence sampler does: a window may start
//! `obs − 1` steps before an episode and end `exec − 1` steps after it, and the steps
//! outside repeat the first or last frame.

use crate::horizons::Horizons;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use tch::{Device, Kind, Tensor};

#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("{path}: {what}")]
    Invalid { path: PathBuf, what: String },
}

/// The demonstrations of one dataset, on the CPU.
#[derive(Debug)]
pub struct Demos {
    /// Where they came from, for messages.
    pub source: PathBuf,
    /// `[T, N, 6]` f32: xyz (world, m) and rgb.
    pub cloud: Tensor,
    /// `[T, D]` f32.
    pub state: Tensor,
    /// `[T, D]` f32.
    pub action: Tensor,
    /// Cumulative step counts, one per episode.
    pub episode_ends: Vec<usize>,
}

impl Demos {
    /// Checks the flat arrays against each other and wraps them as tensors.
    pub fn new(
        source: &Path,
        cloud: Vec<f32>,
        points: usize,
        state: Vec<f32>,
        action: Vec<f32>,
        dim: usize,
        episode_ends: Vec<usize>,
    ) -> Result<Self, DataError> {
        let invalid = |what: String| DataError::Invalid { path: source.to_owned(), what };
        let steps = episode_ends.last().copied().unwrap_or(0);
        if steps == 0 || points == 0 || dim == 0 {
            return Err(invalid(format!("empty demonstrations ({steps} steps, {points} points, {dim} dims)")));
        }
        if !episode_ends.windows(2).all(|w| w[0] < w[1]) || episode_ends[0] == 0 {
            return Err(invalid(format!("episode ends {episode_ends:?} are not strictly increasing")));
        }
        for (name, len, want) in [
            ("point_cloud", cloud.len(), steps * points * 6),
            ("state", state.len(), steps * dim),
            ("action", action.len(), steps * dim),
        ] {
            if len != want {
                return Err(invalid(format!("{name} holds {len} numbers, expected {want} for {steps} steps")));
            }
        }
        if let Some(bad) = [&cloud, &state, &action].iter().flat_map(|v| v.iter()).find(|x| !x.is_finite()) {
            return Err(invalid(format!("holds a non-finite value ({bad})")));
        }
        let (t, n, d) = (steps as i64, points as i64, dim as i64);
        Ok(Self {
            source: source.to_owned(),
            cloud: Tensor::from_slice(&cloud).reshape([t, n, 6]),
            state: Tensor::from_slice(&state).reshape([t, d]),
            action: Tensor::from_slice(&action).reshape([t, d]),
            episode_ends,
        })
    }

    pub fn steps(&self) -> usize {
        self.state.size()[0] as usize
    }

    pub fn points(&self) -> usize {
        self.cloud.size()[1] as usize
    }

    /// `D`.
    pub fn dim(&self) -> usize {
        self.state.size()[1] as usize
    }

    pub fn episodes(&self) -> usize {
        self.episode_ends.len()
    }

    /// Keeps the first `episodes` episodes (the overfit test trains on one).
    pub fn first_episodes(&self, episodes: usize) -> Self {
        let ends = self.episode_ends[..episodes.clamp(1, self.episodes())].to_vec();
        let t = *ends.last().expect("at least one") as i64;
        Self {
            source: self.source.clone(),
            cloud: self.cloud.narrow(0, 0, t),
            state: self.state.narrow(0, 0, t),
            action: self.action.narrow(0, 0, t),
            episode_ends: ends,
        }
    }
}

/// The observation part of a batch, for training and for inference.
#[derive(Debug)]
pub struct ObsBatch {
    /// `[B, To, N, 6]`
    pub cloud: Tensor,
    /// `[B, To, D]`
    pub state: Tensor,
}

impl ObsBatch {
    pub fn batch_size(&self) -> usize {
        self.state.size()[0] as usize
    }

    pub fn to_device(&self, device: Device) -> Self {
        Self { cloud: self.cloud.to_device(device), state: self.state.to_device(device) }
    }
}

/// A training batch: observations and the action chunk that followed them.
#[derive(Debug)]
pub struct Batch {
    pub obs: ObsBatch,
    /// `[B, Tp, D]`
    pub action: Tensor,
    /// `[B, To]` i64: the dataset steps the observations were read at, for what a model
    /// precomputed per step ([`crate::model::Model::prepare`]); `None` for a batch not
    /// read from the training data.
    pub frames: Option<Tensor>,
}

impl Batch {
    pub fn to_device(&self, device: Device) -> Self {
        Self {
            obs: self.obs.to_device(device),
            action: self.action.to_device(device),
            frames: self.frames.as_ref().map(Tensor::shallow_clone),
        }
    }
}

/// Every training window of a dataset, as rows of global step indices.
#[derive(Debug)]
pub struct Windows {
    horizons: Horizons,
    /// `[W, Tp]` i64: the step of each window position (edges repeated).
    index: Tensor,
}

impl Windows {
    pub fn new(episode_ends: &[usize], horizons: Horizons) -> Self {
        let (pad_before, pad_after) = (horizons.obs() as i64 - 1, horizons.exec() as i64 - 1);
        let tp = horizons.pred() as i64;
        let mut rows = Vec::new();
        let mut start = 0i64;
        for &end in episode_ends {
            let len = end as i64 - start;
            for first in -pad_before..=(len - tp + pad_after).max(-pad_before) {
                rows.extend((first..first + tp).map(|j| start + j.clamp(0, len - 1)));
            }
            start = end as i64;
        }
        let w = rows.len() as i64 / tp;
        Self { horizons, index: Tensor::from_slice(&rows).reshape([w, tp]) }
    }

    pub fn len(&self) -> usize {
        self.index.size()[0] as usize
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// `[Tp]` global steps of window `w`.
    pub fn steps(&self, w: usize) -> Vec<i64> {
        Vec::<i64>::try_from(self.index.get(w as i64)).expect("i64 row")
    }

    /// The windows `which` of `demos`, gathered into a batch on the CPU.
    pub fn batch(&self, demos: &Demos, which: &[i64]) -> Batch {
        let rows = self.index.index_select(0, &Tensor::from_slice(which)); // [B, Tp]
        let (b, to) = (which.len() as i64, self.horizons.obs() as i64);
        let obs_rows = rows.narrow(1, 0, to).reshape([-1]);
        let n = demos.points() as i64;
        let (state, action) = self.states_and_actions_of(demos, &rows);
        let cloud = demos.cloud.index_select(0, &obs_rows).reshape([b, to, n, 6]);
        Batch { obs: ObsBatch { cloud, state }, action, frames: Some(obs_rows.reshape([b, to])) }
    }

    /// The observed states `[W, To, D]` and action chunks `[W, Tp, D]` of every
    /// window, without the clouds (what a model fits on the actions reads).
    pub fn states_and_actions(&self, demos: &Demos) -> (Tensor, Tensor) {
        self.states_and_actions_of(demos, &self.index)
    }

    /// States and actions of the windows whose step rows are `rows [B, Tp]`.
    fn states_and_actions_of(&self, demos: &Demos, rows: &Tensor) -> (Tensor, Tensor) {
        let (b, tp, to) = (rows.size()[0], self.horizons.pred() as i64, self.horizons.obs() as i64);
        let d = demos.dim() as i64;
        let state = demos.state.index_select(0, &rows.narrow(1, 0, to).reshape([-1])).reshape([b, to, d]);
        (state, demos.action.index_select(0, &rows.reshape([-1])).reshape([b, tp, d]))
    }
}

/// Min-max normalisation of one field to [−1, 1] per channel: `y = x·scale + offset`.
///
/// A channel whose range is below [`MIN_RANGE`] is centred and scaled as if its
/// range were `MIN_RANGE`. Diffusion Policy's own floor (1e-4) leaves a nearly
/// constant channel (the z of a planar motion, a rotation entry that barely moves)
/// with a scale up to 2·10⁴: a 1 mm deviation at rollout then reads as 20, far
/// outside anything trained on, and the network's output error on a constant
/// channel passes to the action unscaled. With the floor the scale is at most 200.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FieldNorm {
    pub scale: Vec<f32>,
    pub offset: Vec<f32>,
}

/// 1 cm for positions, 0.01 for rotation entries (about 0.6°) and colours.
pub const MIN_RANGE: f64 = 0.01;

impl FieldNorm {
    /// Fits on `x` `[..., C]`.
    pub fn fit(x: &Tensor) -> Self {
        let c = *x.size().last().expect("a channel dimension");
        let flat = x.reshape([-1, c]).to_kind(Kind::Double);
        let lo = Vec::<f64>::try_from(flat.amin([0], false)).expect("f64");
        let hi = Vec::<f64>::try_from(flat.amax([0], false)).expect("f64");
        let (mut scale, mut offset) = (Vec::new(), Vec::new());
        for (l, h) in lo.into_iter().zip(hi) {
            let s = 2.0 / (h - l).max(MIN_RANGE);
            scale.push(s as f32);
            offset.push((-(l + h) / 2.0 * s) as f32);
        }
        Self { scale, offset }
    }

    pub fn channels(&self) -> usize {
        self.scale.len()
    }

    fn tensors(&self, like: &Tensor) -> (Tensor, Tensor) {
        let opts = (like.kind(), like.device());
        (
            Tensor::from_slice(&self.scale).to_kind(opts.0).to_device(opts.1),
            Tensor::from_slice(&self.offset).to_kind(opts.0).to_device(opts.1),
        )
    }

    /// `[..., C]` → `[..., C]`.
    pub fn normalize(&self, x: &Tensor) -> Tensor {
        let (s, o) = self.tensors(x);
        x * s + o
    }

    /// The inverse of [`normalize`](Self::normalize).
    pub fn unnormalize(&self, y: &Tensor) -> Tensor {
        let (s, o) = self.tensors(y);
        (y - o) / s
    }
}

/// What a run fits on its training data besides the normaliser, each method its own
/// (in its `resolve`); stored beside the normaliser in the checkpoint, so the
/// requested configuration is kept as it was asked for.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fitted {
    /// EquiBot: the mean point distance of a canonical cloud (`equibot::fit_target_norm`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target_norm: Option<f64>,
    /// ET-SEED's Euclidean process: the largest |coordinate| of a training chunk's
    /// translation relative to its end effector (`etseed::fit_translation_range`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub translation_range: Option<f64>,
    /// DP3+Aug: the training clouds' largest bounding-box extent (m), which scales
    /// the augmentation's offsets (`augment::workspace_size`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub workspace_size: Option<f64>,
}

/// The normaliser of every field a policy reads or writes; saved inside each checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Normalizer {
    /// The cloud's 6 channels.
    pub cloud: FieldNorm,
    pub state: FieldNorm,
    pub action: FieldNorm,
}

impl Normalizer {
    /// Fits every field on the given samples: `cloud [..., 6]`, `state [..., D]`, `action [..., D]`.
    pub fn fit(cloud: &Tensor, state: &Tensor, action: &Tensor) -> Self {
        Self { cloud: FieldNorm::fit(cloud), state: FieldNorm::fit(state), action: FieldNorm::fit(action) }
    }

    pub fn normalize_obs(&self, obs: &ObsBatch) -> ObsBatch {
        ObsBatch { cloud: self.cloud.normalize(&obs.cloud), state: self.state.normalize(&obs.state) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn demos(lengths: &[usize], dim: usize) -> Demos {
        let mut ends = Vec::new();
        let mut total = 0;
        for l in lengths {
            total += l;
            ends.push(total);
        }
        // Every number of step t is t, so windows can be read back from the values.
        let cloud = (0..total).flat_map(|t| std::iter::repeat_n(t as f32, 2 * 6)).collect();
        let rows = |t: usize| std::iter::repeat_n(t as f32, dim);
        let state = (0..total).flat_map(rows).collect();
        let action = (0..total).flat_map(|t| rows(t).map(|x| x + 0.5)).collect();
        Demos::new(Path::new("mem"), cloud, 2, state, action, dim, ends).unwrap()
    }

    #[test]
    fn windows_repeat_the_episode_edges_as_diffusion_policy_pads() {
        let h = Horizons::new(2, 4, 2).unwrap();
        let d = demos(&[5, 3], 1);
        let w = Windows::new(&d.episode_ends, h);
        // Episode 0 (steps 0..5): starts −1..=2; episode 1 (5..8): starts −1..=0.
        assert_eq!(w.len(), 4 + 2);
        assert_eq!(w.steps(0), vec![0, 0, 1, 2]);
        assert_eq!(w.steps(3), vec![2, 3, 4, 4]);
        assert_eq!(w.steps(4), vec![5, 5, 6, 7]);
        assert_eq!(w.steps(5), vec![5, 6, 7, 7]);
        let b = w.batch(&d, &[3, 4]);
        assert_eq!(b.obs.cloud.size(), [2, 2, 2, 6]);
        assert_eq!(b.obs.state.size(), [2, 2, 1]);
        assert_eq!(Vec::<f32>::try_from(b.obs.state.reshape([-1])).unwrap(), vec![2.0, 3.0, 5.0, 5.0]);
        assert_eq!(Vec::<f32>::try_from(b.action.reshape([-1])).unwrap(), vec![2.5, 3.5, 4.5, 4.5, 5.5, 5.5, 6.5, 7.5]);
        // An episode shorter than the prediction still yields its padded windows.
        let short = Windows::new(&[2], Horizons::new(2, 8, 4).unwrap());
        assert_eq!(short.steps(0), vec![0, 0, 1, 1, 1, 1, 1, 1]);
    }

    #[test]
    fn inconsistent_arrays_are_rejected_naming_the_source() {
        let err = Demos::new(Path::new("x.zarr"), vec![0.0; 6], 1, vec![0.0; 3], vec![0.0; 2], 1, vec![3]).unwrap_err();
        assert!(err.to_string().starts_with("x.zarr: point_cloud holds 6 numbers, expected 18"), "{err}");
        let err =
            Demos::new(Path::new("x.zarr"), vec![0.0; 12], 1, vec![0.0; 2], vec![0.0; 2], 1, vec![2, 2]).unwrap_err();
        assert!(err.to_string().contains("not strictly increasing"), "{err}");
    }

    #[test]
    fn normaliser_maps_the_range_to_minus_one_one_and_back() {
        // Channels: a range of 4, a constant, a range of 0.002 (below the floor).
        let x = Tensor::from_slice(&[1.0f32, 5.0, 0.0, 3.0, 5.0, 0.001, -1.0, 5.0, 0.002]).reshape([3, 3]);
        let n = FieldNorm::fit(&x);
        let y = Vec::<f32>::try_from(n.normalize(&x).reshape([-1])).unwrap();
        let want = [0.0, 0.0, -0.2, 1.0, 0.0, 0.0, -1.0, 0.0, 0.2];
        assert!(y.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-4), "{y:?}");
        assert_eq!(n.scale[1], 200.0);
        let back = n.unnormalize(&n.normalize(&x));
        assert!((back - &x).abs().max().double_value(&[]) < 1e-6);
    }
}
