//! Networks shared by the methods: the conditional 1-D UNet of Diffusion Policy
//! (FiLM conditioning) and the DP3 point encoder; EquiBot's vector-neuron layers,
//! point encoder and UNet; the SE(3)-Transformer layers of ET-SEED.

pub mod encoder;
pub mod fused;
pub mod se3t;
pub mod unet;
pub mod vec_encoder;
pub mod vec_unet;
pub mod vn;
pub mod vn_ops;

pub use encoder::{Dp3Encoder, EncoderConfig};

use tch::nn::{self, Module};
use tch::{Kind, Tensor};

/// Linear layers `input → widths…` with ReLU between them (none after the last),
/// named `0`, `1`, … under its path.
#[derive(Debug)]
pub struct Mlp {
    layers: Vec<nn::Linear>,
}

impl Mlp {
    pub fn new(p: nn::Path, input: usize, widths: &[usize]) -> Self {
        let mut width = input as i64;
        let layers = widths
            .iter()
            .enumerate()
            .map(|(i, &h)| {
                let layer = nn::linear(&p / i, width, h as i64, Default::default());
                width = h as i64;
                layer
            })
            .collect();
        Self { layers }
    }

    /// `[…, input]` → `[…, widths.last()]` (the input itself when there are no layers).
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let mut h = x.shallow_clone();
        for (i, layer) in self.layers.iter().enumerate() {
            h = layer.forward(&h);
            if i + 1 < self.layers.len() {
                h = h.relu();
            }
        }
        h
    }
}

/// The `k` nearest points of each point of the clouds `xyz [B, N, 3]`, nearest first
/// (the point itself first), as indices flat over the batch (`b·N + j`) `[B, N, k]`.
/// Distances are computed directly rather than by |x|² + |y|² − 2x·y, whose rounding
/// could reorder near neighbours between a cloud and its rotated copy.
pub fn knn_flat(xyz: &Tensor, k: i64) -> Tensor {
    flat(&knn(xyz, k), xyz.size()[1])
}

/// [`knn_flat`]'s neighbours as indices within each cloud, `[B, N, k]`.
pub fn knn(xyz: &Tensor, k: i64) -> Tensor {
    let n = xyz.size()[1];
    tch::no_grad(|| Tensor::cdist(xyz, xyz, 2.0, 2).topk(k.min(n), -1, false, true).1)
}

/// Indices within each of the clouds of `n` points, `[B, …]`, made flat over the batch (`b·n + j`).
pub fn flat(idx: &Tensor, n: i64) -> Tensor {
    let b = idx.size()[0];
    let mut shape = vec![1; idx.dim()];
    shape[0] = b;
    idx + Tensor::arange(b, (Kind::Int64, idx.device())).reshape(shape) * n
}
pub use unet::{ConditionalUnet1d, UnetConfig};
pub use vec_encoder::{VecEncoderConfig, VecPointNet};
pub use vec_unet::{VecConditionalUnet1d, VecUnetConfig};
