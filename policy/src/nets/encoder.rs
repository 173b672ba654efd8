//! The DP3 encoder: a per-point MLP with LayerNorm, max-pooled over the points and
//! projected (the point cloud feature), next to an MLP of the robot state; the
//! features of the `To` observed frames are concatenated into one condition.

use super::Mlp;
use serde::{Deserialize, Serialize};
use tch::Tensor;
use tch::nn::{self, Module};

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderConfig {
    /// Points read from each cloud: its first `points` (a farthest-point prefix is itself a farthest-point sample).
    pub points: usize,
    /// Per-point MLP widths (DP3: 64, 128, 256).
    pub point_dims: Vec<usize>,
    /// The cloud feature's width after the projection (DP3: 64).
    pub cloud_out: usize,
    /// State MLP widths; the last is the state feature's width (DP3: 64, 64).
    pub state_dims: Vec<usize>,
    /// Read rgb as well as xyz (DP3's `use_pc_color`; off in DP3's defaults).
    pub use_color: bool,
}

impl EncoderConfig {
    /// Width of one frame's feature.
    pub fn frame_dim(&self) -> usize {
        self.cloud_out + self.state_dims.last().copied().unwrap_or(0)
    }
}

#[derive(Debug)]
pub struct Dp3Encoder {
    config: EncoderConfig,
    point_mlp: Vec<(nn::Linear, nn::LayerNorm)>,
    projection: (nn::Linear, nn::LayerNorm),
    state_mlp: Mlp,
}

impl Dp3Encoder {
    pub fn new(p: nn::Path, state_dim: usize, config: &EncoderConfig) -> Self {
        let mut c_in = if config.use_color { 6 } else { 3 };
        let mut point_mlp = Vec::new();
        for (i, &c) in config.point_dims.iter().enumerate() {
            let q = &p / "point" / i;
            point_mlp.push((
                nn::linear(&q / "linear", c_in, c as i64, Default::default()),
                nn::layer_norm(&q / "norm", vec![c as i64], Default::default()),
            ));
            c_in = c as i64;
        }
        let projection = (
            nn::linear(&p / "projection", c_in, config.cloud_out as i64, Default::default()),
            nn::layer_norm(&p / "projection_norm", vec![config.cloud_out as i64], Default::default()),
        );
        let state_mlp = Mlp::new(&p / "state", state_dim, &config.state_dims);
        Self { config: config.clone(), point_mlp, projection, state_mlp }
    }

    /// `cloud [B, To, N, 6]` and `state [B, To, D]`, both normalised → `[B, To · frame_dim]`.
    pub fn forward(&self, cloud: &Tensor, state: &Tensor) -> Tensor {
        let b = cloud.size()[0];
        let n = (self.config.points as i64).min(cloud.size()[2]);
        let channels = if self.config.use_color { 6 } else { 3 };
        let mut h = cloud.narrow(2, 0, n).narrow(3, 0, channels);
        for (linear, norm) in &self.point_mlp {
            // In place: one activation fewer per layer; ReLU's backward reads its output.
            h = norm.forward(&linear.forward(&h)).relu_();
        }
        // `max_dim`, as DP3's `torch.max(x, dim)[0]`: its backward scatters through the
        // indices, three times cheaper than `amax`'s tie-sharing mask at 1024 points.
        let pooled = h.max_dim(2, false).0; // [B, To, C]
        let cloud_feat = self.projection.1.forward(&self.projection.0.forward(&pooled));
        let s = self.state_mlp.forward(state);
        Tensor::cat(&[cloud_feat, s], 2).reshape([b, -1])
    }
}
