//! Networks shared by the methods: the conditional 1-D UNet of Diffusion Policy
//! (FiLM conditioning) and the DP3 point encoder.

pub mod encoder;
pub mod unet;

pub use encoder::{Dp3Encoder, EncoderConfig};
pub use unet::{ConditionalUnet1d, UnetConfig};
