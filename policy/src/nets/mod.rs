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
pub use unet::{ConditionalUnet1d, UnetConfig};
pub use vec_encoder::{VecEncoderConfig, VecPointNet};
pub use vec_unet::{VecConditionalUnet1d, VecUnetConfig};
