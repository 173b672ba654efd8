//! Networks shared by the methods: the conditional 1-D UNet of Diffusion Policy
//! (FiLM conditioning) and the DP3 point encoder; EquiBot's vector-neuron layers,
//! point encoder and UNet; the SE(3)-Transformer layers of ET-SEED.

pub mod encoder;
pub mod se3t;
pub mod unet;
pub mod vec_encoder;
pub mod vec_unet;
pub mod vn;

pub use encoder::{Dp3Encoder, EncoderConfig};

use tch::{Kind, Tensor};

/// The `k` nearest points of each point of the clouds `xyz [B, N, 3]`, nearest first
/// (the point itself first), as indices flat over the batch (`b·N + j`) `[B, N, k]`.
/// Distances are computed directly rather than by |x|² + |y|² − 2x·y, whose rounding
/// could reorder near neighbours between a cloud and its rotated copy.
pub fn knn_flat(xyz: &Tensor, k: i64) -> Tensor {
    let s = xyz.size();
    let (b, n) = (s[0], s[1]);
    let (_, idx) = tch::no_grad(|| Tensor::cdist(xyz, xyz, 2.0, 2).topk(k.min(n), -1, false, true));
    idx + Tensor::arange(b, (Kind::Int64, xyz.device())).reshape([b, 1, 1]) * n
}
pub use unet::{ConditionalUnet1d, UnetConfig};
pub use vec_encoder::{VecEncoderConfig, VecPointNet};
pub use vec_unet::{VecConditionalUnet1d, VecUnetConfig};
