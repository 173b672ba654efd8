//! Vector-neuron layers (Deng et al., 2021) as EquiBot builds them. A feature is
//! a list of 3-D vectors `[B, 3, …, C]` that turns with the input: linear maps mix
//! channels only (no bias), the non-linearity acts on each vector's component
//! along a learned direction, and invariant scalars `[B, …, S]` enter by scaling
//! vector channels and leave as normalised dot products. Every layer here is
//! therefore exactly SO(3)-equivariant; translation and scale are removed before
//! (EquiBot's canonicalisation), so the layers need not be scale-equivariant.
//! Channels are last (the vector axis is 1), so that every channel map is one
//! matrix product over all vectors and positions.

pub use super::vn_ops::{Act, act_along, normalize, vector_norm};
use tch::nn::{self, Module};
use tch::{Kind, Tensor};

/// PyTorch's default (Kaiming-uniform, a = √5) bound: 1/√fan_in.
fn uniform(fan_in: i64) -> nn::Init {
    let b = 1.0 / (fan_in.max(1) as f64).sqrt();
    nn::Init::Uniform { lo: -b, up: b }
}

/// A hybrid vector/scalar linear map: vectors `[B, 3, …, V_in]` (and optional
/// invariant scalars `[B, …, S_in]`) → vectors `[B, 3, …, V_out]` and/or scalars
/// `[B, …, S_out]`.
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

    /// The vector output on the channel concatenation of `parts` (`[B, 3, …, C_j]`, any
    /// of whose axes but the channels' may be 1, broadcast as `cat` of their expansions
    /// would be) without building it: `Σ_j parts_j W_jᵀ` with `W_j` part j's columns of
    /// the weight. The same function (to rounding); a part of one position (EquiBot's
    /// pooled cloud) costs one row instead of a copy per point. Vector input only.
    pub fn vectors_of_cat(&self, parts: &[&Tensor]) -> Tensor {
        assert!(self.scalar_to_vec.is_none(), "vectors_of_cat takes no scalar input");
        let w = self.weight.as_ref().expect("this VecLinear outputs vectors");
        let mut start = 0;
        let mut terms = parts.iter().map(|part| {
            let width = *part.size().last().expect("a channel axis");
            let term = part.matmul(&w.narrow(1, start, width).tr());
            start += width;
            term
        });
        let first = terms.next().expect("at least one part");
        let sum = terms.fold(first, |sum, term| sum + term);
        assert_eq!(start, w.size()[1], "the parts' channels must add up to the layer's input");
        sum
    }

    /// `(vectors, scalars)`, each present when configured.
    pub fn forward(&self, v: &Tensor, s: Option<&Tensor>) -> (Option<Tensor>, Option<Tensor>) {
        let vectors = self.weight.as_ref().map(|w| {
            let out = v.matmul(&w.tr());
            match (&self.scalar_to_vec, s) {
                (Some(l), Some(s)) => out * normalize(&l.forward(s), -1).unsqueeze(1),
                (Some(_), None) => panic!("this VecLinear needs its scalar input"),
                _ => out,
            }
        });
        let scalars = self.vec_to_scalar.as_ref().map(|(dir, l)| {
            let d = normalize(&dir.vectors(v, None), 1);
            let out = l.forward(&normalize(&(v * d).sum_dim_intlist(1, false, None::<Kind>), -1));
            match (&self.scalar_to_scalar, s) {
                (Some(ss), Some(s)) => out + ss.forward(s),
                _ => out,
            }
        });
        (vectors, scalars)
    }
}

/// `x [G | 1, …, I]` by `G` matrices `w [G, O, I]`: `[G, …, O]`, row `g` by `w[g]`
/// (an input of leading size 1 is shared by all `G`). One batched product.
fn stacked_matmul(x: &Tensor, w: &Tensor) -> Tensor {
    let (g, o, i) = (w.size()[0], w.size()[1], w.size()[2]);
    let mut shape = x.size();
    shape[0] = g;
    let out = x.expand(&shape, false).reshape([g, -1, i]).bmm(&w.transpose(1, 2));
    *shape.last_mut().expect("a channel axis") = o;
    out.reshape(shape)
}

/// The part `part` of every one of `layers`, which have it, being of one shape.
fn each<'a, T>(layers: &[&'a VecLinear], part: impl Fn(&'a VecLinear) -> Option<&'a T>) -> Vec<&'a T> {
    layers.iter().map(|&l| part(l).expect("stacked layers of one shape")).collect()
}

/// `G` linear layers of one shape on `x [G | 1, B, …, I]` at once: `[G, B, …, O]`.
fn stacked_linear(layers: &[&nn::Linear], x: &Tensor) -> Tensor {
    let w = Tensor::stack(&layers.iter().map(|l| &l.ws).collect::<Vec<_>>(), 0);
    let out = stacked_matmul(x, &w);
    match layers.iter().map(|l| l.bs.as_ref()).collect::<Option<Vec<_>>>() {
        Some(b) => {
            let mut shape = vec![1; out.dim()];
            shape[0] = layers.len() as i64;
            shape[out.dim() - 1] = -1;
            out + Tensor::stack(&b, 0).reshape(shape)
        }
        None => out,
    }
}

/// Every layer of `layers` (all of one shape) on the vectors `v [G | 1, B, 3, …, V_in]`
/// (and scalars `s [G | 1, B, …, S_in]`) at once, layer `g` on row `g` (a row of size 1
/// is every layer's input): [`VecLinear::forward`] with a leading axis of `G`, in a few
/// batched products instead of a dozen operators per layer. The noise head computes the
/// FiLM terms of its residual blocks this way (they depend on the condition only).
pub fn stacked_vec_linear(layers: &[&VecLinear], v: &Tensor, s: Option<&Tensor>) -> (Option<Tensor>, Option<Tensor>) {
    let first = layers[0];
    let vectors = first.weight.as_ref().map(|_| {
        let out = stacked_matmul(v, &Tensor::stack(&each(layers, |l| l.weight.as_ref()), 0));
        match (&first.scalar_to_vec, s) {
            (Some(_), Some(s)) => {
                out * normalize(&stacked_linear(&each(layers, |l| l.scalar_to_vec.as_ref()), s), -1).unsqueeze(2)
            }
            (Some(_), None) => panic!("this VecLinear needs its scalar input"),
            _ => out,
        }
    });
    let scalars = first.vec_to_scalar.as_ref().map(|_| {
        let dirs: Vec<&VecLinear> = each(layers, |l| l.vec_to_scalar.as_ref().map(|(dir, _)| &**dir));
        let maps = each(layers, |l| l.vec_to_scalar.as_ref().map(|(_, map)| map));
        let d = normalize(&stacked_vec_linear(&dirs, v, None).0.expect("vector output"), 2);
        let out = stacked_linear(&maps, &normalize(&(v * d).sum_dim_intlist(2, false, None::<Kind>), -1));
        match (&first.scalar_to_scalar, s) {
            (Some(_), Some(s)) => out + stacked_linear(&each(layers, |l| l.scalar_to_scalar.as_ref()), s),
            _ => out,
        }
    });
    (vectors, scalars)
}

/// The vector-neuron non-linearity: with a learned direction `k̂ = normalize(W x)`
/// per channel, the component of `x` along `k̂` goes through `act`, the orthogonal
/// part passes unchanged. `[B, 3, …, C]` → same.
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
        super::fused::vn_act_along(x, &self.direction.vectors(x, None), self.act)
    }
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

    /// `forward` of the channel concatenation of `parts` ([`VecLinear::vectors_of_cat`]).
    pub fn forward_cat(&self, parts: &[&Tensor]) -> Tensor {
        self.act.forward(&self.linear.vectors_of_cat(parts))
    }

    /// [`stacked_vec_linear`] for [`VecLinearAct`]s: `[G | 1, B, 3, …]` → `[G, B, 3, …, V_out]`.
    pub fn forward_stacked(layers: &[&VecLinearAct], v: &Tensor, s: Option<&Tensor>) -> Tensor {
        let act = layers[0].act.act;
        assert!(layers.iter().all(|l| l.act.act == act), "stacked layers of one activation");
        let linears: Vec<&VecLinear> = layers.iter().map(|l| &l.linear).collect();
        let x = stacked_vec_linear(&linears, v, s).0.expect("vector output");
        let directions: Vec<&VecLinear> = layers.iter().map(|l| &l.act.direction).collect();
        let k = stacked_vec_linear(&directions, &x, None).0.expect("vector output");
        // The kernel's rows are [R, 3, …]: the layers' axis joins the batch's.
        let shape = x.size();
        let rows = |t: &Tensor| t.reshape([shape[0] * shape[1], 3, -1]);
        super::fused::vn_act_along(&rows(&x), &rows(&k), act).reshape(shape)
    }

    /// `forward(v, None)` of a ReLU layer on EquiBot's edges, averaged over each
    /// point's neighbours: edges `v [B, C_in, 3, N, K]` (the edge kernel's layout) →
    /// `[B, 3, N, C_out]`. The same function, computed as EquiBot's edge layer needs
    /// it cheap: both linear maps act on the C_in inputs (the direction `W_d (W v)` as
    /// `(W_d W) v`, so no C_out × C_out product runs on the edges), in one fused pass
    /// with the activation and the mean ([`super::fused::vn_linear_relu_mean`]).
    pub fn forward_mean(&self, v: &Tensor) -> Tensor {
        assert!(self.act.act == Act::Relu && self.linear.scalar_to_vec.is_none(), "a ReLU layer without scalars");
        let w = self.linear.weight.as_ref().expect("vector output");
        let wd = self.act.direction.weight.as_ref().expect("vector output");
        super::fused::vn_linear_relu_mean(v, w, &wd.matmul(w)).permute([0, 2, 3, 1]).contiguous()
    }
}

/// How a [`VecConv1d`] runs along the sequence.
#[derive(Debug, Clone, Copy)]
enum Stride {
    /// `Conv1d(stride, padding)`.
    Down { stride: i64, padding: i64 },
    /// `ConvTranspose1d(kernel 4, stride 2, padding 1)`: `L → 2L`.
    Up,
}

/// A temporal convolution of vector sequences `[B, 3, L, C_in]` → `[B, 3, L', C_out]`:
/// PyTorch's bias-free `Conv1d` (or `ConvTranspose1d`, for up-sampling) on each
/// coordinate, which commutes with any rotation of the coordinates. Computed as one
/// matrix product of the kernel's shifted inputs (channels last) with the weight over
/// all coordinates and batch rows at once: at these lengths (4 to 16) libtorch's
/// convolution of the `[B·3, C, L]` rows cost 2–3× as much in training.
#[derive(Debug)]
pub struct VecConv1d {
    /// `[C_out, C_in, K]`, or `[C_in, C_out, 4]` when up-sampling (PyTorch's layouts).
    weight: Tensor,
    stride: Stride,
}

impl VecConv1d {
    pub fn new(p: nn::Path, c_in: i64, c_out: i64, kernel: i64, stride: i64, padding: i64) -> Self {
        let weight = p.var("weight", &[c_out, c_in, kernel], uniform(c_in * kernel));
        Self { weight, stride: Stride::Down { stride, padding } }
    }

    /// The up-sampling of Diffusion Policy: `ConvTranspose1d(c, c, 4, stride 2, padding 1)`, `L → 2L`.
    pub fn upsample(p: nn::Path, c: i64) -> Self {
        let weight = p.var("weight", &[c, c, 4], uniform(c * 4));
        Self { weight, stride: Stride::Up }
    }

    /// `C_out`.
    pub fn out_channels(&self) -> i64 {
        match self.stride {
            Stride::Down { .. } => self.weight.size()[0],
            Stride::Up => self.weight.size()[1],
        }
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        let s = x.size();
        let (b, l, c) = (s[0], s[2], s[3]);
        let rows = x.reshape([b * 3, l, c]);
        // The weight is read in place (a view), never copied: at batch 1 (a plan) a copy
        // of it per call would cost more than the product.
        let out = match self.stride {
            Stride::Down { stride, padding } => {
                let (c_out, k) = (self.weight.size()[0], self.weight.size()[2]);
                // [B·3, L', C_in·K], columns (channel, tap) as the weight's `[C_out, C_in·K]`;
                // one tap without padding is a view of the input.
                let inputs = if k == 1 && padding == 0 {
                    rows.slice(1, 0, l, stride)
                } else {
                    super::fused::conv_taps(&rows, k, stride, padding)
                };
                inputs.matmul(&self.weight.reshape([c_out, -1]).tr())
            }
            Stride::Up => {
                // Every tap of every (zero-padded) input at once, `[B·3, L + 2, C_out, 4]`
                // (row j holds input j − 1); output 2i sums taps 1 of input i and 3 of
                // input i − 1, output 2i + 1 taps 0 of input i + 1 and 2 of input i.
                let c_out = self.weight.size()[1];
                let padded = rows.constant_pad_nd([0, 0, 1, 1]);
                let taps = padded.matmul(&self.weight.reshape([c, -1])).reshape([b * 3, l + 2, c_out, 4]);
                let tap = |row: i64, j: i64| taps.narrow(1, row, l).select(3, j);
                let (even, odd) = (tap(1, 1) + tap(0, 3), tap(2, 0) + tap(1, 2));
                Tensor::stack(&[even, odd], 2).reshape([b * 3, 2 * l, c_out])
            }
        };
        let o = out.size();
        out.reshape([b, 3, o[1], o[2]])
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use tch::Device;

    /// A random rotation `[3, 3]` (f32) from a seeded draw.
    pub fn rotation(seed: i64) -> Tensor {
        let mut draws = crate::random::TestDraws::new(seed as u64);
        crate::lie::quaternion_to_matrix(&draws.randn(&[4])).to_kind(Kind::Float)
    }

    /// `R` applied to the vector axis `dim` of `x`.
    pub fn rotate_along(x: &Tensor, r: &Tensor, dim: i64) -> Tensor {
        x.movedim(dim, -1).matmul(&r.tr()).movedim(-1, dim)
    }

    /// `R` applied to the vector axis 2 of `[B, C, 3, …]` (the networks' interfaces).
    pub fn rotate(x: &Tensor, r: &Tensor) -> Tensor {
        rotate_along(x, r, 2)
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
        let turn = |x: &Tensor, r: &Tensor| rotate_along(x, r, 1);
        for seed in 0..20 {
            let r = rotation(seed);
            let v = Tensor::randn([2, 3, 8, 5], (Kind::Float, Device::Cpu));
            let s = Tensor::randn([2, 8, 3], (Kind::Float, Device::Cpu));
            let rv = turn(&v, &r);
            let (a, sa) = lin.forward(&v, Some(&s));
            let (b, sb) = lin.forward(&rv, Some(&s));
            assert!(max_diff(&turn(&a.unwrap(), &r), &b.unwrap()) < 1e-5);
            assert!(max_diff(&sa.unwrap(), &sb.unwrap()) < 1e-5, "scalars are invariant");
            assert!(max_diff(&turn(&act.forward(&v), &r), &act.forward(&rv)) < 1e-5);
            assert!(max_diff(&turn(&conv.forward(&v), &r), &conv.forward(&rv)) < 1e-5);
            assert!(max_diff(&turn(&up.forward(&v), &r), &up.forward(&rv)) < 1e-5);
        }
        assert_eq!(conv.forward(&Tensor::zeros([2, 3, 8, 5], (Kind::Float, Device::Cpu))).size(), [2, 3, 4, 6]);
        assert_eq!(up.forward(&Tensor::zeros([2, 3, 8, 5], (Kind::Float, Device::Cpu))).size(), [2, 3, 16, 5]);
    }

    /// The convolutions are PyTorch's, on each coordinate: `conv1d` and
    /// `conv_transpose1d` of the `[B·3, C, L]` rows with the same weight, in f64.
    #[test]
    fn the_convolutions_are_pytorchs_on_each_coordinate() {
        let vs = nn::VarStore::new(Device::Cpu);
        let p = vs.root();
        let x = Tensor::randn([2, 3, 8, 5], (Kind::Double, Device::Cpu));
        let rows = x.reshape([6, 8, 5]).transpose(1, 2);
        let back = |y: Tensor| y.transpose(1, 2).reshape([2, 3, -1, y.size()[1]]);
        let double = |c: VecConv1d| VecConv1d { weight: c.weight.to_kind(Kind::Double), stride: c.stride };
        for (kernel, stride, padding) in [(3, 1, 1), (3, 2, 1), (1, 1, 0), (5, 1, 2)] {
            let conv = double(VecConv1d::new(&p / format!("c{kernel}{stride}"), 5, 4, kernel, stride, padding));
            let reference = rows.conv1d(&conv.weight, None::<Tensor>, [stride], [padding], [1], 1);
            let e = max_diff(&conv.forward(&x), &back(reference));
            assert!(e < 1e-12, "kernel {kernel}, stride {stride}: {e}");
        }
        let up = double(VecConv1d::upsample(&p / "up", 5));
        let reference = rows.conv_transpose1d(&up.weight, None::<Tensor>, [2], [1], [0], 1, [1]);
        let e = max_diff(&up.forward(&x), &back(reference));
        assert!(e < 1e-12, "up-sampling: {e}");
    }

    /// Stacked layers compute each layer's function on its row, from a shared input and
    /// from one input per layer.
    #[test]
    fn stacked_layers_are_the_layers_side_by_side() {
        let vs = nn::VarStore::new(Device::Cpu);
        let p = vs.root();
        let linears: Vec<VecLinear> = (0..3).map(|i| VecLinear::new(&p / format!("l{i}"), 5, 4, 3, 2)).collect();
        let acts: Vec<VecLinearAct> =
            (0..3).map(|i| VecLinearAct::new(&p / format!("a{i}"), 5, 4, 3, Act::Mish)).collect();
        let (linears, acts): (Vec<&VecLinear>, Vec<&VecLinearAct>) = (linears.iter().collect(), acts.iter().collect());
        let shared = (
            Tensor::randn([1, 2, 3, 6, 5], (Kind::Float, Device::Cpu)),
            Tensor::randn([1, 2, 6, 3], (Kind::Float, Device::Cpu)),
        );
        let own = (
            Tensor::randn([3, 2, 3, 6, 5], (Kind::Float, Device::Cpu)),
            Tensor::randn([3, 2, 6, 3], (Kind::Float, Device::Cpu)),
        );
        for (v, s) in [shared, own] {
            let row = |t: &Tensor, g: i64| t.select(0, if t.size()[0] == 1 { 0 } else { g });
            let (vectors, scalars) = stacked_vec_linear(&linears, &v, Some(&s));
            let (vectors, scalars) = (vectors.unwrap(), scalars.unwrap());
            let activated = VecLinearAct::forward_stacked(&acts, &v, Some(&s));
            assert_eq!((vectors.size(), scalars.size()), (vec![3, 2, 3, 6, 4], vec![3, 2, 6, 2]));
            for g in 0..3 {
                let (a, b) = linears[g as usize].forward(&row(&v, g), Some(&row(&s, g)));
                assert!(max_diff(&vectors.select(0, g), &a.unwrap()) < 1e-6);
                assert!(max_diff(&scalars.select(0, g), &b.unwrap()) < 1e-6);
                let a = acts[g as usize].forward(&row(&v, g), Some(&row(&s, g)));
                assert!(max_diff(&activated.select(0, g), &a) < 1e-6);
            }
        }
    }

    /// A layer on parts, one of them broadcast along the points, is the layer on their
    /// concatenation: value and the weights' gradients.
    #[test]
    fn a_layer_on_parts_is_the_layer_on_their_concatenation() {
        let vs = nn::VarStore::new(Device::Cpu);
        let layer = VecLinearAct::new(vs.root(), 7, 4, 0, Act::Relu);
        let h = Tensor::randn([2, 3, 6, 5], (Kind::Float, Device::Cpu));
        let pooled = h.mean_dim(2, true, None::<Kind>).narrow(3, 0, 2);
        let (by_parts, by_cat) = (
            layer.forward_cat(&[&h, &pooled]),
            layer.forward(&Tensor::cat(&[h.shallow_clone(), pooled.expand([2, 3, 6, 2], false)], -1), None),
        );
        assert_eq!(by_parts.size(), [2, 3, 6, 4]);
        assert!(max_diff(&by_parts, &by_cat) < 1e-6, "{}", max_diff(&by_parts, &by_cat));
        let grad = |y: Tensor| {
            let g = Tensor::run_backward(&[y.square().sum(Kind::Float)], &vs.trainable_variables(), false, false);
            Tensor::cat(&g.iter().map(|t| t.reshape([-1])).collect::<Vec<_>>(), 0)
        };
        // Relative to the gradients' size: the two paths sum in different orders, and
        // with random inputs the gradients reach ~80, where f32 rounding passes 1e-5.
        let (a, b) = (grad(by_parts), grad(by_cat));
        assert!(max_diff(&a, &b) < 1e-5 * b.abs().max().double_value(&[]), "gradients {}", max_diff(&a, &b));
    }

    #[test]
    fn the_fused_edge_layer_is_the_layer_averaged_over_neighbours() {
        let vs = nn::VarStore::new(Device::Cpu);
        let layer = VecLinearAct::new(vs.root(), 3, 16, 0, Act::Relu);
        let v = Tensor::randn([4, 3, 3, 32, 8], (Kind::Float, Device::Cpu));
        // The layer on the edges in the layers' layout `[B, 3, N, K, C_in]`, averaged over K.
        let by_layer = || layer.forward(&v.permute([0, 2, 3, 4, 1]), None).mean_dim(-2, false, None::<Kind>);
        let (reference, fused) = (by_layer(), layer.forward_mean(&v));
        assert!(max_diff(&fused, &reference) < 1e-5, "{}", max_diff(&fused, &reference));
        let grad = |y: Tensor| {
            let g = Tensor::run_backward(&[y.square().sum(Kind::Float)], &vs.trainable_variables(), false, false);
            Tensor::cat(&g.iter().map(|t| t.reshape([-1])).collect::<Vec<_>>(), 0)
        };
        let (a, b) = (grad(layer.forward_mean(&v)), grad(by_layer()));
        assert!(max_diff(&a, &b) < 1e-4 * b.abs().max().double_value(&[]), "gradients {}", max_diff(&a, &b));
    }

    #[test]
    fn the_activation_acts_only_along_its_direction() {
        let vs = nn::VarStore::new(Device::Cpu);
        let act = VecActivation::new(vs.root(), 1, Act::Relu);
        // With W = 1, the direction is x itself: ReLU of |x| ≥ 0 keeps x.
        let mut w = act.direction.weight.as_ref().unwrap().shallow_clone();
        let _ = tch::no_grad(|| w.fill_(1.0));
        let x = Tensor::from_slice(&[0.3f32, -0.4, 1.2]).reshape([1, 3, 1]);
        assert!(max_diff(&act.forward(&x), &x) < 1e-6);
        // With W = −1, the component along −x̂ is −|x| < 0: ReLU removes all of x.
        let _ = tch::no_grad(|| w.fill_(-1.0));
        assert!(act.forward(&x).abs().max().double_value(&[]) < 1e-6);
    }
}
