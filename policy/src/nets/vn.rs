//! Vector-neuron layers (Deng et al., 2021) as EquiBot builds them. A feature is
//! a list of 3-D vectors `[B, C, 3, …]` that turns with the input: linear maps mix
//! channels only (no bias), the non-linearity acts on each vector's component
//! along a learned direction, and invariant scalars `[B, S, …]` enter by scaling
//! vector channels and leave as normalised dot products. Every layer here is
//! therefore exactly SO(3)-equivariant; translation and scale are removed before
//! (EquiBot's canonicalisation), so the layers need not be scale-equivariant.

use tch::nn::{self, Module};
use tch::{Kind, Tensor};

/// `|x|` along `dim`, kept; as `√max(Σx², 1e-24)`, so the gradient at zero is
/// zero rather than NaN. (libtorch's `norm` over a short middle axis is ~50×
/// slower than this at the encoder's shapes.)
pub fn vector_norm(x: &Tensor, dim: i64) -> Tensor {
    x.square().sum_dim_intlist(dim, true, None::<Kind>).clamp_min(1e-24).sqrt()
}

/// `x / max(|x|, 1e-12)` along `dim` (PyTorch's `F.normalize`).
pub fn normalize(x: &Tensor, dim: i64) -> Tensor {
    x * x.square().sum_dim_intlist(dim, true, None::<Kind>).clamp_min(1e-24).rsqrt()
}

/// The activation applied along the learned direction.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Act {
    /// The encoder's (EquiBot: LeakyReLU with slope 0).
    Relu,
    /// The noise head's.
    Mish,
}

impl Act {
    fn apply(self, x: &Tensor) -> Tensor {
        match self {
            Act::Relu => x.relu(),
            Act::Mish => x.mish(),
        }
    }
}

/// PyTorch's default (Kaiming-uniform, a = √5) bound: 1/√fan_in.
fn uniform(fan_in: i64) -> nn::Init {
    let b = 1.0 / (fan_in.max(1) as f64).sqrt();
    nn::Init::Uniform { lo: -b, up: b }
}

/// `linear` applied to the channel axis 1 of `s [B, S, …]`.
fn channel_linear(linear: &nn::Linear, s: &Tensor) -> Tensor {
    linear.forward(&s.movedim(1, -1)).movedim(-1, 1)
}

/// A hybrid vector/scalar linear map: vectors `[B, V_in, 3, …]` (and optional
/// invariant scalars `[B, S_in, …]`) → vectors `[B, V_out, 3, …]` and/or scalars
/// `[B, S_out, …]`.
/// - vector path: `W v`, each output channel scaled by `normalize(Linear(s))`
///   when scalars come in;
/// - scalar path: the dot products of `v` with learned unit directions `Ŵ' v`,
///   normalised over channels, through a linear map (plus `Linear(s)`).
#[derive(Debug)]
pub struct VecLinear {
    /// `[V_out, V_in]`; absent when only scalars come out.
    weight: Option<Tensor>,
    scalar_to_vec: Option<nn::Linear>,
    vec_to_scalar: Option<(Box<VecLinear>, nn::Linear)>,
    scalar_to_scalar: Option<nn::Linear>,
}

impl VecLinear {
    pub fn new(p: nn::Path, v_in: i64, v_out: i64, s_in: i64, s_out: i64) -> Self {
        assert!(v_out + s_out > 0, "a VecLinear must output something");
        let weight = (v_out > 0).then(|| p.var("weight", &[v_out, v_in], uniform(v_in)));
        let scalar_to_vec = (s_in > 0 && v_out > 0).then(|| nn::linear(&p / "s2v", s_in, v_out, Default::default()));
        let vec_to_scalar = (s_out > 0).then(|| {
            (
                Box::new(VecLinear::new(&p / "v2s_dir", v_in, v_in, 0, 0)),
                nn::linear(&p / "v2s", v_in, s_out, Default::default()),
            )
        });
        let scalar_to_scalar = (s_in > 0 && s_out > 0).then(|| nn::linear(&p / "s2s", s_in, s_out, Default::default()));
        Self { weight, scalar_to_vec, vec_to_scalar, scalar_to_scalar }
    }

    /// The vector output alone.
    pub fn vectors(&self, v: &Tensor, s: Option<&Tensor>) -> Tensor {
        self.forward(v, s).0.expect("this VecLinear outputs vectors")
    }

    /// `(vectors, scalars)`, each present when configured.
    pub fn forward(&self, v: &Tensor, s: Option<&Tensor>) -> (Option<Tensor>, Option<Tensor>) {
        let vectors = self.weight.as_ref().map(|w| {
            let size = v.size();
            let mixed = Tensor::einsum("oc,bcm->bom", &[w, &v.reshape([size[0], size[1], -1])], None::<i64>);
            let mut out_size = size.clone();
            out_size[1] = w.size()[0];
            let out = mixed.reshape(out_size);
            match (&self.scalar_to_vec, s) {
                (Some(l), Some(s)) => {
                    // Normalised in channel-last layout, then laid out as `out` is:
                    // broadcasting a strided view over the vectors is slow.
                    let gain = normalize(&l.forward(&s.movedim(1, -1)), -1).movedim(-1, 1).unsqueeze(2).contiguous();
                    out * gain
                }
                (Some(_), None) => panic!("this VecLinear needs its scalar input"),
                _ => out,
            }
        });
        let scalars = self.vec_to_scalar.as_ref().map(|(dir, l)| {
            let d = normalize(&dir.vectors(v, None), 2);
            let dots = normalize(&(v * d).sum_dim_intlist(2, false, None::<Kind>), 1);
            let out = channel_linear(l, &dots);
            match (&self.scalar_to_scalar, s) {
                (Some(ss), Some(s)) => out + channel_linear(ss, s),
                _ => out,
            }
        });
        (vectors, scalars)
    }
}

/// The vector-neuron non-linearity: with a learned direction `k̂ = normalize(W x)`
/// per channel, the component of `x` along `k̂` goes through `act`, the orthogonal
/// part passes unchanged. `[B, C, 3, …]` → same.
#[derive(Debug)]
pub struct VecActivation {
    direction: VecLinear,
    act: Act,
}

impl VecActivation {
    pub fn new(p: nn::Path, channels: i64, act: Act) -> Self {
        Self { direction: VecLinear::new(p / "direction", channels, channels, 0, 0), act }
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        act_along(x, &self.direction.vectors(x, None), self.act)
    }
}

/// The activation of `x [B, C, 3, …]` along directions `k` (same shape), per channel:
/// `x + k̂·(act(a) − a)` with `a = x·k̂`, `k̂ = k / max(|k|, 1e-12)`, written so that
/// only four operations touch full-size tensors (this layer dominates the encoder's cost).
pub fn act_along(x: &Tensor, k: &Tensor, act: Act) -> Tensor {
    let inv_norm = (k * k).sum_dim_intlist(2, true, None::<Kind>).clamp_min(1e-24).rsqrt();
    let along = (x * k).sum_dim_intlist(2, true, None::<Kind>) * &inv_norm;
    x + k * ((act.apply(&along) - &along) * inv_norm)
}

/// [`VecLinear`] (vector output, optional scalar input) then [`VecActivation`].
#[derive(Debug)]
pub struct VecLinearAct {
    linear: VecLinear,
    act: VecActivation,
}

impl VecLinearAct {
    pub fn new(p: nn::Path, v_in: i64, v_out: i64, s_in: i64, act: Act) -> Self {
        Self {
            linear: VecLinear::new(&p / "linear", v_in, v_out, s_in, 0),
            act: VecActivation::new(p / "act", v_out, act),
        }
    }

    pub fn forward(&self, v: &Tensor, s: Option<&Tensor>) -> Tensor {
        self.act.forward(&self.linear.vectors(v, s))
    }

    /// `forward(v, None)` of a ReLU layer averaged over the last axis of
    /// `v [B, C_in, 3, N, K]`: `[B, C_out, 3, N]`. The same function, computed as
    /// EquiBot's edge layer needs it cheap: both linear maps act on the C_in inputs
    /// (the direction `W_d (W v)` as `(W_d W) v`, so no C_out × C_out product runs on
    /// the edges), in one fused pass with the activation and the mean
    /// ([`super::fused::vn_linear_relu_mean`]).
    pub fn forward_mean(&self, v: &Tensor) -> Tensor {
        assert!(self.act.act == Act::Relu && self.linear.scalar_to_vec.is_none(), "a ReLU layer without scalars");
        let w = self.linear.weight.as_ref().expect("vector output");
        let wd = self.act.direction.weight.as_ref().expect("vector output");
        super::fused::vn_linear_relu_mean(v, w, &wd.matmul(w))
    }
}

/// A temporal convolution of vector sequences `[B, C_in, 3, L]` → `[B, C_out, 3, L']`:
/// the same bias-free `Conv1d` (or transposed, for up-sampling) on each coordinate,
/// which commutes with any rotation of the coordinates.
#[derive(Debug)]
pub struct VecConv1d {
    /// `[C_out, C_in, K]`, or `[C_in, C_out, K]` when transposed.
    weight: Tensor,
    stride: i64,
    padding: i64,
    transposed: bool,
}

impl VecConv1d {
    pub fn new(p: nn::Path, c_in: i64, c_out: i64, kernel: i64, stride: i64, padding: i64) -> Self {
        let weight = p.var("weight", &[c_out, c_in, kernel], uniform(c_in * kernel));
        Self { weight, stride, padding, transposed: false }
    }

    /// The up-sampling of Diffusion Policy: `ConvTranspose1d(c, c, 4, stride 2, padding 1)`, `L → 2L`.
    pub fn upsample(p: nn::Path, c: i64) -> Self {
        let weight = p.var("weight", &[c, c, 4], uniform(c * 4));
        Self { weight, stride: 2, padding: 1, transposed: true }
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        let s = x.size();
        let (b, c, l) = (s[0], s[1], s[3]);
        let flat = x.transpose(1, 2).reshape([b * 3, c, l]);
        let out = if self.transposed {
            flat.conv_transpose1d(&self.weight, None::<Tensor>, [self.stride], [self.padding], [0], 1, [1])
        } else {
            flat.conv1d(&self.weight, None::<Tensor>, [self.stride], [self.padding], [1], 1)
        };
        let o = out.size();
        out.reshape([b, 3, o[1], o[2]]).transpose(1, 2)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use tch::Device;

    /// A random rotation `[3, 3]` (f32) from a seeded draw.
    pub fn rotation(seed: i64) -> Tensor {
        tch::manual_seed(seed);
        crate::lie::quaternion_to_matrix(&Tensor::randn([4], (Kind::Double, Device::Cpu))).to_kind(Kind::Float)
    }

    /// `R` applied to the vector axis 2 of `[B, C, 3, …]`.
    pub fn rotate(x: &Tensor, r: &Tensor) -> Tensor {
        x.movedim(2, -1).matmul(&r.tr()).movedim(-1, 2)
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> f64 {
        (a - b).abs().max().double_value(&[])
    }

    #[test]
    fn every_layer_commutes_with_rotations() {
        let vs = nn::VarStore::new(Device::Cpu);
        let p = vs.root();
        let lin = VecLinear::new(&p / "lin", 5, 4, 3, 2);
        let act = VecActivation::new(&p / "act", 5, Act::Mish);
        let conv = VecConv1d::new(&p / "conv", 5, 6, 3, 2, 1);
        let up = VecConv1d::upsample(&p / "up", 5);
        for seed in 0..20 {
            let r = rotation(seed);
            let v = Tensor::randn([2, 5, 3, 8], (Kind::Float, Device::Cpu));
            let s = Tensor::randn([2, 3, 8], (Kind::Float, Device::Cpu));
            let rv = rotate(&v, &r);
            let (a, sa) = lin.forward(&v, Some(&s));
            let (b, sb) = lin.forward(&rv, Some(&s));
            assert!(max_diff(&rotate(&a.unwrap(), &r), &b.unwrap()) < 1e-5);
            assert!(max_diff(&sa.unwrap(), &sb.unwrap()) < 1e-5, "scalars are invariant");
            assert!(max_diff(&rotate(&act.forward(&v), &r), &act.forward(&rv)) < 1e-5);
            assert!(max_diff(&rotate(&conv.forward(&v), &r), &conv.forward(&rv)) < 1e-5);
            assert!(max_diff(&rotate(&up.forward(&v), &r), &up.forward(&rv)) < 1e-5);
        }
        assert_eq!(conv.forward(&Tensor::zeros([2, 5, 3, 8], (Kind::Float, Device::Cpu))).size(), [2, 6, 3, 4]);
        assert_eq!(up.forward(&Tensor::zeros([2, 5, 3, 8], (Kind::Float, Device::Cpu))).size(), [2, 5, 3, 16]);
    }

    #[test]
    fn the_fused_edge_layer_is_the_layer_averaged_over_neighbours() {
        let vs = nn::VarStore::new(Device::Cpu);
        let layer = VecLinearAct::new(vs.root(), 3, 16, 0, Act::Relu);
        let v = Tensor::randn([4, 3, 3, 32, 8], (Kind::Float, Device::Cpu));
        let reference = layer.forward(&v, None).mean_dim(-1, false, None::<Kind>);
        let fused = layer.forward_mean(&v);
        assert!(max_diff(&fused, &reference) < 1e-5, "{}", max_diff(&fused, &reference));
        let grad = |y: Tensor| {
            let g = Tensor::run_backward(&[y.square().sum(Kind::Float)], &vs.trainable_variables(), false, false);
            Tensor::cat(&g.iter().map(|t| t.reshape([-1])).collect::<Vec<_>>(), 0)
        };
        let (a, b) = (grad(layer.forward_mean(&v)), grad(layer.forward(&v, None).mean_dim(-1, false, None::<Kind>)));
        assert!(max_diff(&a, &b) < 1e-4 * b.abs().max().double_value(&[]), "gradients {}", max_diff(&a, &b));
    }

    #[test]
    fn the_activation_acts_only_along_its_direction() {
        let vs = nn::VarStore::new(Device::Cpu);
        let act = VecActivation::new(vs.root(), 1, Act::Relu);
        // With W = 1, the direction is x itself: ReLU of |x| ≥ 0 keeps x.
        let mut w = act.direction.weight.as_ref().unwrap().shallow_clone();
        let _ = tch::no_grad(|| w.fill_(1.0));
        let x = Tensor::from_slice(&[0.3f32, -0.4, 1.2]).reshape([1, 1, 3]);
        assert!(max_diff(&act.forward(&x), &x) < 1e-6);
        // With W = −1, the component along −x̂ is −|x| < 0: ReLU removes all of x.
        let _ = tch::no_grad(|| w.fill_(-1.0));
        assert!(act.forward(&x).abs().max().double_value(&[]) < 1e-6);
    }
}
