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

/// The per-point LayerNorms' epsilon (`tch::nn::LayerNormConfig`'s default, PyTorch's).
const LAYER_NORM_EPS: f64 = 1e-5;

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
                nn::layer_norm(
                    &q / "norm",
                    vec![c as i64],
                    nn::LayerNormConfig { eps: LAYER_NORM_EPS, ..Default::default() },
                ),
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
    /// On a CPU the per-point layers and their max run as one fused function
    /// ([`super::fused::point_mlp_max`]); elsewhere as [`Self::forward_with_operators`].
    pub fn forward(&self, cloud: &Tensor, state: &Tensor) -> Tensor {
        let fused = cloud.device() == tch::Device::Cpu && !self.point_mlp.is_empty();
        self.forward_pooling(cloud, state, if fused { Self::pooled_fused } else { Self::pooled_with_operators })
    }

    /// [`Self::forward`] with libtorch's operators only.
    pub fn forward_with_operators(&self, cloud: &Tensor, state: &Tensor) -> Tensor {
        self.forward_pooling(cloud, state, Self::pooled_with_operators)
    }

    /// The points of `cloud [B, To, N, 6]` the encoder reads: its first `points`.
    pub fn points_read(&self, cloud: &Tensor) -> Tensor {
        cloud.narrow(2, 0, (self.config.points as i64).min(cloud.size()[2]))
    }

    fn forward_pooling(&self, cloud: &Tensor, state: &Tensor, pooled: fn(&Self, &Tensor) -> Tensor) -> Tensor {
        let (b, to) = (cloud.size()[0], cloud.size()[1]);
        let channels = if self.config.use_color { 6 } else { 3 };
        let read = self.points_read(cloud);
        let n = read.size()[2];
        let points = read.narrow(3, 0, channels).reshape([b * to, n, channels]);
        let pooled = pooled(self, &points).reshape([b, to, -1]); // [B, To, C]
        let cloud_feat = self.projection.1.forward(&self.projection.0.forward(&pooled));
        let s = self.state_mlp.forward(state);
        Tensor::cat(&[cloud_feat, s], 2).reshape([b, -1])
    }

    /// `points [G, N, C₀]` → the max over the points of the last layer `[G, C]`.
    fn pooled_with_operators(&self, points: &Tensor) -> Tensor {
        let mut h = points.shallow_clone();
        for (linear, norm) in &self.point_mlp {
            // In place: one activation fewer per layer; ReLU's backward reads its output.
            h = norm.forward(&linear.forward(&h)).relu_();
        }
        // `max_dim`, as DP3's `torch.max(x, dim)[0]`: its backward scatters through the
        // indices, three times cheaper than `amax`'s tie-sharing mask at 1024 points.
        h.max_dim(1, false).0
    }

    fn pooled_fused(&self, points: &Tensor) -> Tensor {
        let affine = |t: &Option<Tensor>| t.as_ref().expect("LayerNorm with its affine parameters").shallow_clone();
        let owned: Vec<[Tensor; 4]> = self
            .point_mlp
            .iter()
            .map(|(l, n)| {
                let bias = l.bs.as_ref().expect("Linear with its bias").shallow_clone();
                [l.ws.shallow_clone(), bias, affine(&n.ws), affine(&n.bs)]
            })
            .collect();
        let layers: Vec<[&Tensor; 4]> = owned.iter().map(|[a, b, c, d]| [a, b, c, d]).collect();
        super::fused::point_mlp_max(points, &layers, LAYER_NORM_EPS)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    /// The encoder's value and the gradients of its parameters (by name) and of the
    /// cloud, through the fused per-point layers (`forward` on a CPU) and through the
    /// operators alone, on one encoder and one input (libtorch's generator is shared by
    /// the tests running beside this one, so the two are drawn once).
    fn both_ways(kind: Kind) -> [Vec<Tensor>; 2] {
        let mut vs = nn::VarStore::new(Device::Cpu);
        let config = EncoderConfig {
            points: 24,
            point_dims: vec![8, 16, 32],
            cloud_out: 8,
            state_dims: vec![8, 8],
            use_color: true,
        };
        let encoder = Dp3Encoder::new(vs.root(), 5, &config);
        vs.set_kind(kind);
        let mut inputs = crate::testing::variables_with_drawn_norms(&vs, kind);
        // 30 points of which 24 are read; the first two clouds' points 0 and 1 coincide,
        // so that their maxima tie.
        let cloud = Tensor::randn([3, 2, 30, 6], (kind, Device::Cpu));
        cloud.narrow(0, 0, 2).narrow(2, 1, 1).copy_(&cloud.narrow(0, 0, 2).narrow(2, 0, 1));
        inputs.push(("cloud".into(), cloud.set_requires_grad(true)));
        let state = Tensor::randn([3, 2, 5], (kind, Device::Cpu));
        let upstream = Tensor::randn([3, 2 * config.frame_dim() as i64], (kind, Device::Cpu));
        let refs: Vec<&Tensor> = inputs.iter().map(|(_, t)| t).collect();
        let cloud = refs[refs.len() - 1];
        [true, false].map(|fused| {
            let y = if fused { encoder.forward(cloud, &state) } else { encoder.forward_with_operators(cloud, &state) };
            let grads = Tensor::run_backward(&[(&y * &upstream).sum(kind)], &refs, false, false);
            let mut out: Vec<Tensor> =
                std::iter::once(y.detach()).chain(grads).map(|t| t.to_kind(Kind::Double)).collect();
            // Which of two tied points the max hands the gradient is either's: the
            // parameters' gradients are the same; the cloud's is compared summed over them.
            let g = out.pop().expect("the cloud's gradient");
            out.push(Tensor::cat(&[g.narrow(2, 0, 1) + g.narrow(2, 1, 1), g.narrow(2, 2, 28)], 2));
            out
        })
    }

    #[test]
    fn the_fused_point_layers_equal_the_operators_value_and_gradients() {
        let names = "0 the value, then the parameters by name, the cloud last";
        crate::testing::assert_fused_equals_operators(both_ways, names);
    }

    #[test]
    fn the_fused_point_layers_name_a_bad_input() {
        let message = std::panic::catch_unwind(|| {
            let x = Tensor::zeros([2, 3, 6], (Kind::Float, Device::Cpu));
            let w = Tensor::zeros([4, 5], (Kind::Float, Device::Cpu));
            let b = Tensor::zeros([4], (Kind::Float, Device::Cpu));
            super::super::fused::point_mlp_max(&x, &[[&w, &b, &b, &b]], LAYER_NORM_EPS)
        })
        .expect_err("refused");
        let message = message.downcast_ref::<String>().expect("a message");
        assert!(message.contains("point_mlp_max: layer 0's weight must be [C, 6], got [4, 5]"), "{message}");
    }
}
