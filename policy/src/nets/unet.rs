//! The conditional 1-D temporal UNet of Diffusion Policy, used by DP3 as its
//! noise head: residual blocks of `Conv1d → GroupNorm → Mish`, each modulated by
//! FiLM (a per-channel scale and bias computed from the diffusion step embedding
//! concatenated with the observation condition), stride-2 down- and up-sampling
//! with skip connections.

use serde::{Deserialize, Serialize};
use tch::nn::{self, Module};
use tch::{Kind, Tensor};

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UnetConfig {
    /// Channels per level; the prediction horizon must divide by `2^(levels − 1)`.
    pub down_dims: Vec<usize>,
    pub kernel: usize,
    /// GroupNorm groups (8 in Diffusion Policy).
    pub groups: usize,
    /// Width of the sinusoidal diffusion-step embedding.
    pub step_embed: usize,
}

/// `Conv1d → GroupNorm → Mish`, length-preserving.
#[derive(Debug)]
struct ConvBlock {
    conv: nn::Conv1D,
    norm: nn::GroupNorm,
}

/// The GroupNorms' epsilon (`tch::nn::GroupNormConfig`'s default, PyTorch's).
const GROUP_NORM_EPS: f64 = 1e-5;

impl ConvBlock {
    fn new(p: nn::Path, c_in: i64, c_out: i64, kernel: i64, groups: i64) -> Self {
        let cfg = nn::ConvConfig { padding: kernel / 2, ..Default::default() };
        let norm = nn::GroupNormConfig { eps: GROUP_NORM_EPS, ..Default::default() };
        Self {
            conv: nn::conv1d(&p / "conv", c_in, c_out, kernel, cfg),
            norm: nn::group_norm(&p / "norm", groups, c_out, norm),
        }
    }

    /// On a CPU GroupNorm and Mish in one call each way ([`super::fused::group_norm_mish`]).
    fn forward(&self, x: &Tensor) -> Tensor {
        let h = self.conv.forward(x);
        if h.device() != tch::Device::Cpu {
            return self.forward_norm_with_operators(&h);
        }
        let affine = |t: &Option<Tensor>| t.as_ref().expect("GroupNorm with its affine parameters").shallow_clone();
        let (gamma, beta) = (affine(&self.norm.ws), affine(&self.norm.bs));
        super::fused::group_norm_mish(&h, self.norm.num_groups, &gamma, &beta, GROUP_NORM_EPS)
    }

    fn forward_norm_with_operators(&self, h: &Tensor) -> Tensor {
        self.norm.forward(h).mish()
    }
}

/// Two conv blocks, the second's input modulated by FiLM from the condition.
#[derive(Debug)]
struct ResBlock {
    first: ConvBlock,
    second: ConvBlock,
    film: nn::Linear,
    residual: Option<nn::Conv1D>,
    c_out: i64,
}

impl ResBlock {
    fn new(p: nn::Path, c_in: i64, c_out: i64, cond: i64, cfg: &UnetConfig) -> Self {
        let (k, g) = (cfg.kernel as i64, cfg.groups as i64);
        Self {
            first: ConvBlock::new(&p / "first", c_in, c_out, k, g),
            second: ConvBlock::new(&p / "second", c_out, c_out, k, g),
            film: nn::linear(&p / "film", cond, 2 * c_out, Default::default()),
            residual: (c_in != c_out).then(|| nn::conv1d(&p / "residual", c_in, c_out, 1, Default::default())),
            c_out,
        }
    }

    /// `x [B, C_in, L]`, `cond [B, C_cond]` → `[B, C_out, L]`.
    fn forward(&self, x: &Tensor, cond: &Tensor) -> Tensor {
        let h = self.first.forward(x);
        let film = self.film.forward(&cond.mish()).reshape([-1, 2, self.c_out, 1]);
        let h = h * film.select(1, 0) + film.select(1, 1);
        let h = self.second.forward(&h);
        h + match &self.residual {
            Some(r) => r.forward(x),
            None => x.shallow_clone(),
        }
    }
}

/// The sinusoidal embedding of Diffusion Policy: `[B]` → `[B, dim]` (sin half, then cos half).
pub fn sinusoidal_embedding(t: &Tensor, dim: usize) -> Tensor {
    let half = (dim / 2) as i64;
    let scale = (10000f64).ln() / (half - 1) as f64;
    let freqs = (Tensor::arange(half, (Kind::Float, t.device())) * -scale).exp();
    let arg = t.to_kind(Kind::Float).unsqueeze(1) * freqs.unsqueeze(0);
    Tensor::cat(&[arg.sin(), arg.cos()], 1)
}

/// The noise head: `(x [B, Tp, D], t [B], cond [B, C]) → [B, Tp, D]`.
#[derive(Debug)]
pub struct ConditionalUnet1d {
    config: UnetConfig,
    step_mlp: (nn::Linear, nn::Linear),
    down: Vec<(ResBlock, ResBlock, Option<nn::Conv1D>)>,
    mid: (ResBlock, ResBlock),
    up: Vec<(ResBlock, ResBlock, nn::ConvTranspose1D)>,
    final_block: ConvBlock,
    final_conv: nn::Conv1D,
}

impl ConditionalUnet1d {
    pub fn new(p: nn::Path, input_dim: usize, cond_dim: usize, config: &UnetConfig) -> Self {
        let e = config.step_embed as i64;
        let cond = e + cond_dim as i64;
        let dims: Vec<i64> =
            std::iter::once(input_dim).chain(config.down_dims.iter().copied()).map(|d| d as i64).collect();
        let levels = config.down_dims.len();
        let stride2 = nn::ConvConfig { stride: 2, padding: 1, ..Default::default() };
        let down = (0..levels)
            .map(|i| {
                let q = &p / "down" / i;
                let (c_in, c_out) = (dims[i], dims[i + 1]);
                (
                    ResBlock::new(&q / "res0", c_in, c_out, cond, config),
                    ResBlock::new(&q / "res1", c_out, c_out, cond, config),
                    (i + 1 < levels).then(|| nn::conv1d(&q / "downsample", c_out, c_out, 3, stride2)),
                )
            })
            .collect();
        let mid_dim = dims[levels];
        let mid = (
            ResBlock::new(&p / "mid0", mid_dim, mid_dim, cond, config),
            ResBlock::new(&p / "mid1", mid_dim, mid_dim, cond, config),
        );
        let up_cfg = nn::ConvTransposeConfig { stride: 2, padding: 1, ..Default::default() };
        // Back up from the deepest level, each taking the skip of its resolution and doubling the length.
        let up = (1..levels)
            .rev()
            .enumerate()
            .map(|(j, i)| {
                let q = &p / "up" / j;
                let (c_in, c_out) = (dims[i + 1], dims[i]);
                (
                    ResBlock::new(&q / "res0", 2 * c_in, c_out, cond, config),
                    ResBlock::new(&q / "res1", c_out, c_out, cond, config),
                    nn::conv_transpose1d(&q / "upsample", c_out, c_out, 4, up_cfg),
                )
            })
            .collect();
        let start = dims[1];
        Self {
            config: config.clone(),
            step_mlp: (
                nn::linear(&p / "step0", e, 4 * e, Default::default()),
                nn::linear(&p / "step1", 4 * e, e, Default::default()),
            ),
            down,
            mid,
            up,
            final_block: ConvBlock::new(&p / "final_block", start, start, config.kernel as i64, config.groups as i64),
            final_conv: nn::conv1d(&p / "final_conv", start, input_dim as i64, 1, Default::default()),
        }
    }

    /// The factor the prediction horizon must divide by.
    pub fn horizon_multiple(config: &UnetConfig) -> usize {
        1 << config.down_dims.len().saturating_sub(1)
    }

    pub fn forward(&self, x: &Tensor, t: &Tensor, cond: &Tensor) -> Tensor {
        let emb = sinusoidal_embedding(t, self.config.step_embed).to_kind(x.kind());
        let emb = self.step_mlp.1.forward(&self.step_mlp.0.forward(&emb).mish());
        let cond = Tensor::cat(&[emb, cond.shallow_clone()], 1);
        let mut h = x.transpose(1, 2);
        let mut skips = Vec::new();
        for (r0, r1, down) in &self.down {
            h = r1.forward(&r0.forward(&h, &cond), &cond);
            skips.push(h.shallow_clone());
            if let Some(d) = down {
                h = d.forward(&h);
            }
        }
        h = self.mid.1.forward(&self.mid.0.forward(&h, &cond), &cond);
        // The deepest skip meets the middle's output; the shallowest is not reused, as in Diffusion Policy.
        for (r0, r1, upsample) in &self.up {
            let skip = skips.pop().expect("one skip per level");
            h = r1.forward(&r0.forward(&Tensor::cat(&[h, skip], 1), &cond), &cond);
            h = upsample.forward(&h);
        }
        self.final_conv.forward(&self.final_block.forward(&h)).transpose(1, 2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    /// A conv block's value and the gradients of its input and parameters (by name),
    /// fused and with the operators, on one block and one input (libtorch's generator
    /// is shared by the tests beside this one, so both ways read the same draws).
    fn both_ways(kind: Kind) -> [Vec<Tensor>; 2] {
        let mut vs = nn::VarStore::new(Device::Cpu);
        let block = ConvBlock::new(vs.root(), 6, 16, 5, 8);
        vs.set_kind(kind);
        let mut inputs = crate::testing::variables_with_drawn_norms(&vs, kind);
        // Inputs large enough that Mish sees both its tails.
        let x = (Tensor::randn([3, 6, 16], (kind, Device::Cpu)) * 4.0).set_requires_grad(true);
        let upstream = Tensor::randn([3, 16, 16], (kind, Device::Cpu));
        inputs.push(("x".into(), x));
        let refs: Vec<&Tensor> = inputs.iter().map(|(_, t)| t).collect();
        let x = refs[refs.len() - 1];
        [true, false].map(|fused| {
            let y = if fused { block.forward(x) } else { block.forward_norm_with_operators(&block.conv.forward(x)) };
            let grads = Tensor::run_backward(&[(&y * &upstream).sum(kind)], &refs, false, false);
            std::iter::once(y.detach()).chain(grads).map(|t| t.to_kind(Kind::Double)).collect()
        })
    }

    /// (In f32 Mish is computed by other formulas than libtorch's: they agree to rounding.)
    #[test]
    fn the_fused_group_norm_and_mish_equal_the_operators_value_and_gradients() {
        crate::testing::assert_fused_equals_operators(both_ways, "0 the value, then the parameters by name, x last");
    }

    #[test]
    fn the_fused_group_norm_names_a_bad_input() {
        let message = std::panic::catch_unwind(|| {
            let x = Tensor::zeros([2, 12, 4], (Kind::Float, Device::Cpu));
            let g = Tensor::ones([12], (Kind::Float, Device::Cpu));
            super::super::fused::group_norm_mish(&x, 5, &g, &g, GROUP_NORM_EPS)
        })
        .expect_err("refused");
        let message = message.downcast_ref::<String>().expect("a message");
        assert!(message.contains("group_norm_mish: 12 channels do not divide into 5 groups"), "{message}");
    }
}
