//! EquiBot's vector-neuron PointNet: kNN edge features (cross product, offset,
//! position) → per-point vector features (mean over the neighbours) → layers that
//! mix each point with the cloud's mean → a mean-pooled latent of vectors.
//! SO(3)-equivariant; the caller canonicalises translation and scale.

use super::vn::{Act, VecLinear, VecLinearAct, normalize};
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor, nn};

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VecEncoderConfig {
    /// Points read (the first of the farthest-point-sampled cloud).
    pub points: usize,
    /// Neighbours per point (the point itself included, as `knn_points` does).
    pub knn: usize,
    /// Hidden vector channels.
    pub hidden: usize,
    pub layers: usize,
    /// Output vector channels.
    pub latent: usize,
    /// Read the points' rgb as invariant scalars that gate the vectors of the first
    /// per-point layer (EquiBot itself reads xyz only).
    pub use_color: bool,
}

#[derive(Debug)]
pub struct VecPointNet {
    input: VecLinearAct,
    layers: Vec<(VecLinearAct, VecLinearAct)>,
    output: VecLinear,
    knn: i64,
    use_color: bool,
}

impl VecPointNet {
    pub fn new(p: nn::Path, config: &VecEncoderConfig) -> Self {
        let h = config.hidden as i64;
        let colour = if config.use_color { 3 } else { 0 };
        Self {
            input: VecLinearAct::new(&p / "input", 3, h, 0, Act::Relu),
            layers: (0..config.layers)
                .map(|i| {
                    let q = &p / format!("layer{i}");
                    (
                        VecLinearAct::new(&q / "local", h, h, if i == 0 { colour } else { 0 }, Act::Relu),
                        VecLinearAct::new(&q / "global", 2 * h, h, 0, Act::Relu),
                    )
                })
                .collect(),
            output: VecLinear::new(&p / "output", h * config.layers as i64, config.latent as i64, 0, 0),
            knn: config.knn as i64,
            use_color: config.use_color,
        }
    }

    /// `xyz [B, N, 3]` (canonical: centred, scaled), `rgb [B, N, 3]` → latent `[B, latent, 3]`.
    pub fn forward(&self, xyz: &Tensor, rgb: &Tensor) -> Tensor {
        self.forward_with_neighbours(xyz, rgb, &self.neighbours(xyz))
    }

    /// Each point's neighbours in `xyz [B, N, 3]`, nearest first, `[B, N, k]` (indices
    /// within its cloud). Translation and uniform scale keep them, so they can be found
    /// before canonicalisation.
    pub fn neighbours(&self, xyz: &Tensor) -> Tensor {
        super::knn(xyz, self.knn.min(xyz.size()[1]))
    }

    /// [`Self::forward`] on the graph `graph [B, N, k]` ([`Self::neighbours`] of `xyz` or
    /// of any translated and uniformly scaled copy of it).
    pub fn forward_with_neighbours(&self, xyz: &Tensor, rgb: &Tensor, graph: &Tensor) -> Tensor {
        // [B, 3 channels, 3, N, K]
        let edges = edge_vectors(xyz, graph).permute([0, 1, 4, 2, 3]);
        // [B, 3, N, C] from here on (the layers' layout).
        let mut y = self.input.forward_mean(&edges);
        // [B, N, 3]: per-point colour, read by the first layer (gating on the
        // edges instead cost as much as the rest of the encoder).
        let colour = self.use_color.then_some(rgb);
        // Each layer's output averaged over the points, [B, 3, C]: the output map is
        // linear, so the mean of its image is its image of the mean, and it runs on B·3
        // rows instead of B·3·N.
        let mut means = Vec::with_capacity(self.layers.len());
        for (i, (local, global)) in self.layers.iter().enumerate() {
            let h = local.forward(&y, if i == 0 { colour } else { None });
            // The point and its cloud's mean, [h, mean h] channel by channel, without a
            // copy of the mean per point.
            y = global.forward_cat(&[&h, &h.mean_dim(2, true, None::<Kind>)]);
            means.push(y.mean_dim(2, false, None::<Kind>));
        }
        self.output.vectors(&Tensor::cat(&means, -1), None).transpose(1, 2)
    }
}

/// EquiBot's three input vectors of each edge of `graph [B, N, K]` on `xyz [B, N, 3]`:
/// `normalize(centre) × neighbour`, `neighbour − centre` and `centre`, as
/// `[B, 3 channels, N, K, 3]`.
fn edge_vectors(xyz: &Tensor, graph: &Tensor) -> Tensor {
    let (b, n, k) = (xyz.size()[0], xyz.size()[1], graph.size()[2]);
    let flat = super::flat(graph, n).reshape([-1]);
    let neighbours = xyz.reshape([b * n, 3]).index_select(0, &flat).reshape([b, n, k, 3]);
    let centre = xyz.unsqueeze(2).expand_as(&neighbours);
    let cross = normalize(&centre, -1).linalg_cross(&neighbours, -1);
    Tensor::stack(&[cross, &neighbours - &centre, centre], 1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nets::vn::tests::{rotate, rotation};
    use tch::Device;

    /// The encoder as EquiBot writes it, layer by layer on materialised tensors: each
    /// layer on the edges then averaged over the neighbours, the cloud's mean copied to
    /// every point and concatenated, the output map on every point then averaged.
    fn plain_forward(enc: &VecPointNet, xyz: &Tensor, rgb: &Tensor) -> Tensor {
        // [B, 3, N, K, 3 channels]
        let edges = edge_vectors(xyz, &enc.neighbours(xyz)).permute([0, 4, 2, 3, 1]);
        let mut y = enc.input.forward(&edges, None).mean_dim(3, false, None::<Kind>);
        let mut features = Vec::new();
        for (i, (local, global)) in enc.layers.iter().enumerate() {
            let h = local.forward(&y, if i == 0 && enc.use_color { Some(rgb) } else { None });
            let pooled = h.mean_dim(2, true, None::<Kind>).expand_as(&h);
            y = global.forward(&Tensor::cat(&[h, pooled], -1), None);
            features.push(y.shallow_clone());
        }
        enc.output.vectors(&Tensor::cat(&features, -1), None).mean_dim(2, false, None::<Kind>).transpose(1, 2)
    }

    /// The encoder computes EquiBot's function on the same weights: in f32 its latent to
    /// 1e-5 of the latent's size; in f64 the
    /// latent and the weights' gradients to 1e-10 (in f32 a ReLU whose input is within
    /// rounding of 0 may take the other side, and a gradient with it).
    #[test]
    fn the_encoder_is_equibots_layer_by_layer() {
        let mut vs = nn::VarStore::new(Device::Cpu);
        let cfg = VecEncoderConfig { points: 64, knn: 8, hidden: 16, layers: 4, latent: 16, use_color: true };
        let enc = VecPointNet::new(vs.root(), &cfg);
        let relative = |a: &Tensor, b: &Tensor| (a - b).abs().max().double_value(&[]) / b.abs().max().double_value(&[]);
        for kind in [Kind::Float, Kind::Double] {
            vs.set_kind(kind);
            let xyz = Tensor::randn([3, 64, 3], (kind, Device::Cpu));
            let rgb = Tensor::rand([3, 64, 3], (kind, Device::Cpu));
            let (fast, plain) = (enc.forward(&xyz, &rgb), plain_forward(&enc, &xyz, &rgb));
            assert_eq!(fast.size(), [3, 16, 3]);
            let tolerance = if kind == Kind::Float { 1e-5 } else { 1e-10 };
            let diff = relative(&fast, &plain);
            assert!(diff < tolerance, "{kind:?} latent: {diff} of its largest");
            if kind == Kind::Double {
                let grad = |y: Tensor| {
                    let g = Tensor::run_backward(&[y.square().sum(kind)], &vs.trainable_variables(), false, false);
                    Tensor::cat(&g.iter().map(|t| t.reshape([-1])).collect::<Vec<_>>(), 0)
                };
                let diff = relative(&grad(fast), &grad(plain));
                assert!(diff < 1e-10, "gradients: {diff} of the largest");
            }
        }
    }

    #[test]
    fn the_latent_turns_with_the_cloud() {
        let vs = nn::VarStore::new(Device::Cpu);
        let cfg = VecEncoderConfig { points: 64, knn: 8, hidden: 16, layers: 3, latent: 8, use_color: true };
        let enc = VecPointNet::new(vs.root(), &cfg);
        for seed in 0..20 {
            let r = rotation(100 + seed);
            let xyz = Tensor::randn([2, 64, 3], (Kind::Float, Device::Cpu));
            let rgb = Tensor::rand([2, 64, 3], (Kind::Float, Device::Cpu));
            let z = enc.forward(&xyz, &rgb);
            assert_eq!(z.size(), [2, 8, 3]);
            let zr = enc.forward(&xyz.matmul(&r.tr()), &rgb);
            let err = (rotate(&z, &r) - zr).abs().max().double_value(&[]);
            assert!(err < 1e-5, "{err}");
        }
    }
}
