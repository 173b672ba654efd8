//! EquiBot's noise head: the conditional 1-D UNet of Diffusion Policy rebuilt
//! from vector neurons. The sample is a sequence of vectors `[B, V, 3, L]` plus
//! invariant scalars `[B, S, L]` (the grippers), fused into vectors at the input;
//! FiLM takes a scalar scale and a vector bias per channel from the vector
//! condition, the scalar condition and the diffusion-step embedding; the
//! output's vectors turn with the input, its scalars do not. No normalisation
//! layers (EquiBot: they would break equivariance).

use super::unet::sinusoidal_embedding;
use super::vn::{Act, VecActivation, VecConv1d, VecLinear, VecLinearAct, stacked_vec_linear};
use serde::{Deserialize, Serialize};
use tch::Tensor;
use tch::nn::{self, Module};

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VecUnetConfig {
    /// Vector channels per level; the prediction horizon must divide by `2^(levels − 1)`.
    pub down_dims: Vec<usize>,
    pub kernel: usize,
}

impl VecUnetConfig {
    pub fn horizon_multiple(&self) -> usize {
        1 << self.down_dims.len().saturating_sub(1)
    }
}

/// `VecConv1d → VecActivation(Mish)`, length-preserving.
#[derive(Debug)]
struct VecConvBlock {
    conv: VecConv1d,
    act: VecActivation,
}

impl VecConvBlock {
    fn new(p: nn::Path, c_in: i64, c_out: i64, kernel: i64) -> Self {
        Self {
            conv: VecConv1d::new(&p / "conv", c_in, c_out, kernel, 1, kernel / 2),
            act: VecActivation::new(p / "act", c_out, Act::Mish),
        }
    }

    fn forward(&self, x: &Tensor) -> Tensor {
        self.act.forward(&self.conv.forward(x))
    }
}

/// The condition both FiLM terms are computed from, in the layers' layout.
struct Condition {
    /// `[B, 3, 1, C_v]`
    vectors: Tensor,
    /// `[B, 1, C_s]`: the step embedding and the scalar observations.
    scalars: Tensor,
}

#[derive(Debug)]
struct VecResBlock {
    first: VecConvBlock,
    second: VecConvBlock,
    film_hidden: VecLinearAct,
    /// → a vector bias and a scalar scale per output channel.
    film: VecLinear,
    residual: Option<VecConv1d>,
}

impl VecResBlock {
    fn new(p: nn::Path, c_in: i64, c_out: i64, cond_v: i64, cond_s: i64, kernel: i64) -> Self {
        Self {
            first: VecConvBlock::new(&p / "first", c_in, c_out, kernel),
            second: VecConvBlock::new(&p / "second", c_out, c_out, kernel),
            film_hidden: VecLinearAct::new(&p / "film_hidden", cond_v, 2 * c_out, cond_s, Act::Mish),
            film: VecLinear::new(&p / "film", 2 * c_out, c_out, 0, c_out),
            residual: (c_in != c_out).then(|| VecConv1d::new(&p / "residual", c_in, c_out, 1, 1, 0)),
        }
    }

    /// Output channels.
    fn width(&self) -> i64 {
        self.second.conv.out_channels()
    }

    /// `[B, 3, L, C_in]` → `[B, 3, L, C_out]`, with this block's FiLM terms ([`film_terms`]).
    fn forward(&self, x: &Tensor, film: &Film) -> Tensor {
        let h = self.first.forward(x);
        let h = self.second.forward(&(h * &film.scale + &film.bias));
        h + match &self.residual {
            Some(r) => r.forward(x),
            None => x.shallow_clone(),
        }
    }
}

/// A residual block's FiLM terms: a vector bias `[B, 3, 1, C]` and a scalar scale `[B, 1, 1, C]`.
struct Film {
    bias: Tensor,
    scale: Tensor,
}

/// The FiLM terms of every block of `blocks`. They depend on the condition alone, so the
/// blocks of one width (four each at three widths in the presets) compute theirs at once,
/// as stacked layers ([`VecLinearAct::forward_stacked`]): the same function in a quarter of
/// the operators.
fn film_terms(blocks: &[&VecResBlock], cond: &Condition) -> Vec<Film> {
    let mut films: Vec<Option<Film>> = blocks.iter().map(|_| None).collect();
    let mut widths: Vec<i64> = blocks.iter().map(|b| b.width()).collect();
    widths.sort_unstable();
    widths.dedup();
    for width in widths {
        let group: Vec<usize> = (0..blocks.len()).filter(|&i| blocks[i].width() == width).collect();
        let hidden: Vec<&VecLinearAct> = group.iter().map(|&i| &blocks[i].film_hidden).collect();
        let film: Vec<&VecLinear> = group.iter().map(|&i| &blocks[i].film).collect();
        // [G, B, 3, 1, 2C] from the shared condition, then bias [G, B, 3, 1, C], scale [G, B, 1, C].
        let h = VecLinearAct::forward_stacked(&hidden, &cond.vectors.unsqueeze(0), Some(&cond.scalars.unsqueeze(0)));
        let (bias, scale) = stacked_vec_linear(&film, &h, None);
        let (bias, scale) = (bias.expect("vector output"), scale.expect("scalar output").unsqueeze(2));
        for (j, &i) in group.iter().enumerate() {
            films[i] = Some(Film { bias: bias.select(0, j as i64), scale: scale.select(0, j as i64) });
        }
    }
    films.into_iter().map(|f| f.expect("every block has a width")).collect()
}

type Level = (VecResBlock, VecResBlock, Option<VecConv1d>);

#[derive(Debug)]
pub struct VecConditionalUnet1d {
    step_dim: usize,
    step_mlp: (nn::Linear, nn::Linear),
    fuse_scalars: VecLinearAct,
    down: Vec<Level>,
    mid: Vec<VecResBlock>,
    up: Vec<Level>,
    final_block: VecConvBlock,
    final_vectors: VecConv1d,
    final_scalars: VecLinear,
}

impl VecConditionalUnet1d {
    /// A head for samples of `vectors` vector and `scalars` scalar channels, conditioned
    /// on `cond_vectors` vectors and `cond_scalars` scalars, with a diffusion-step
    /// embedding of width `step_dim`.
    pub fn new(
        p: nn::Path,
        vectors: usize,
        scalars: usize,
        cond_vectors: usize,
        cond_scalars: usize,
        step_dim: usize,
        config: &VecUnetConfig,
    ) -> Self {
        let k = config.kernel as i64;
        let dims: Vec<i64> = config.down_dims.iter().map(|&d| d as i64).collect();
        let (cv, cs) = (cond_vectors as i64, (cond_scalars + step_dim) as i64);
        let sd = step_dim as i64;
        let res = |q: nn::Path, a: i64, b: i64| VecResBlock::new(q, a, b, cv, cs, k);
        // The input is fused to the first width, so every level goes dims[i] → dims[i+1].
        let mut widths = vec![dims[0]];
        widths.extend(&dims);
        let levels = dims.len();
        let down = (0..levels)
            .map(|i| {
                let q = &p / format!("down{i}");
                let (a, b) = (widths[i], widths[i + 1]);
                (
                    res(&q / "res0", a, b),
                    res(&q / "res1", b, b),
                    (i + 1 < levels).then(|| VecConv1d::new(&q / "downsample", b, b, 3, 2, 1)),
                )
            })
            .collect();
        let mid_dim = dims[levels - 1];
        let mid = (0..2).map(|i| res(&p / format!("mid{i}"), mid_dim, mid_dim)).collect();
        let up = (1..levels)
            .rev()
            .enumerate()
            .map(|(j, i)| {
                let q = &p / format!("up{j}");
                let (a, b) = (widths[i], widths[i + 1]);
                (res(&q / "res0", 2 * b, a), res(&q / "res1", a, a), Some(VecConv1d::upsample(&q / "upsample", a)))
            })
            .collect();
        Self {
            step_dim,
            step_mlp: (
                nn::linear(&p / "step_mlp0", sd, 4 * sd, Default::default()),
                nn::linear(&p / "step_mlp1", 4 * sd, sd, Default::default()),
            ),
            fuse_scalars: VecLinearAct::new(&p / "fuse_scalars", vectors as i64, dims[0], scalars as i64, Act::Mish),
            down,
            mid,
            up,
            final_block: VecConvBlock::new(&p / "final_block", dims[0], dims[0], k),
            final_vectors: VecConv1d::new(&p / "final_vectors", dims[0], vectors as i64, 1, 1, 0),
            final_scalars: VecLinear::new(&p / "final_scalars", dims[0], 0, 0, scalars as i64),
        }
    }

    /// `x [B, V, 3, L]`, `s [B, S, L]`, `t [B]`, condition `[B, C_v, 3]` and `[B, C_s]`
    /// → the predicted noise `([B, V, 3, L], [B, S, L])`.
    pub fn forward(&self, x: &Tensor, s: &Tensor, t: &Tensor, cond_v: &Tensor, cond_s: &Tensor) -> (Tensor, Tensor) {
        let emb = sinusoidal_embedding(t, self.step_dim).to_kind(x.kind());
        let emb = self.step_mlp.1.forward(&self.step_mlp.0.forward(&emb).mish());
        let cond = Condition {
            vectors: cond_v.transpose(1, 2).unsqueeze(2),
            scalars: Tensor::cat(&[emb, cond_s.shallow_clone()], 1).unsqueeze(1),
        };
        // The layers' layout: vectors `[B, 3, L, C]`, scalars `[B, L, S]`.
        let mut h = self.fuse_scalars.forward(&x.permute([0, 2, 3, 1]), Some(&s.transpose(1, 2)));
        // Every block in the order they run, so that their FiLM terms come in that order.
        fn pairs(levels: &[Level]) -> impl Iterator<Item = &VecResBlock> {
            levels.iter().flat_map(|(a, b, _)| [a, b])
        }
        let blocks: Vec<&VecResBlock> = pairs(&self.down).chain(&self.mid).chain(pairs(&self.up)).collect();
        let mut films = film_terms(&blocks, &cond).into_iter();
        let mut film = || films.next().expect("one FiLM per block");
        let mut skips = Vec::with_capacity(self.down.len());
        for (a, b, down) in &self.down {
            let (fa, fb) = (film(), film());
            h = b.forward(&a.forward(&h, &fa), &fb);
            skips.push(h.shallow_clone());
            if let Some(d) = down {
                h = d.forward(&h);
            }
        }
        for m in &self.mid {
            h = m.forward(&h, &film());
        }
        for (a, b, up) in &self.up {
            let skip = skips.pop().expect("one skip per level");
            let (fa, fb) = (film(), film());
            h = b.forward(&a.forward(&Tensor::cat(&[h, skip], -1), &fa), &fb);
            if let Some(u) = up {
                h = u.forward(&h);
            }
        }
        let scalars = self.final_scalars.forward(&h, None).1.expect("scalar output");
        let vectors = self.final_vectors.forward(&self.final_block.forward(&h));
        (vectors.permute([0, 3, 1, 2]), scalars.transpose(1, 2))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nets::vn::tests::{rotate, rotation};
    use tch::{Device, Kind};

    #[test]
    fn the_noise_head_turns_its_vectors_and_keeps_its_scalars() {
        let vs = nn::VarStore::new(Device::Cpu);
        let cfg = VecUnetConfig { down_dims: vec![8, 16, 24], kernel: 3 };
        assert_eq!(cfg.horizon_multiple(), 4);
        let unet = VecConditionalUnet1d::new(vs.root(), 3, 1, 5, 2, 10, &cfg);
        let f = |d: &[i64]| Tensor::randn(d, (Kind::Float, Device::Cpu));
        let t = Tensor::from_slice(&[3i64, 77]);
        for seed in 0..20 {
            let r = rotation(200 + seed);
            let (x, s, cv, cs) = (f(&[2, 3, 3, 16]), f(&[2, 1, 16]), f(&[2, 5, 3]), f(&[2, 2]));
            let (v, sc) = unet.forward(&x, &s, &t, &cv, &cs);
            assert_eq!((v.size(), sc.size()), (vec![2, 3, 3, 16], vec![2, 1, 16]));
            let (vr, scr) = unet.forward(&rotate(&x, &r), &s, &t, &rotate(&cv, &r), &cs);
            let err = (rotate(&v, &r) - vr).abs().max().double_value(&[]);
            assert!(err < 1e-4, "vectors {err}");
            let err = (sc - scr).abs().max().double_value(&[]);
            assert!(err < 1e-4, "scalars {err}");
        }
    }
}
