//! SE(3)-Transformer layers (Fuchs et al., 2020) on tch, in the dense form that
//! keeps e3nn's structure: features of each degree `l` are `[nodes, C_l, 2l + 1]`;
//! a convolution mixes channels on the nodes, gathers them onto the edges and
//! applies the tensor-field kernel `Σ_J w_J(|x|) · Q_J Y_J(x̂)` with one radial
//! weight per channel and path; attention dots keys from such a convolution with
//! queries from the nodes and normalises over each node's incoming edges.
//!
//! The graph, its spherical harmonics and the kernel bases depend on the cloud
//! only, so [`Graph`] computes them once and every layer (and every denoising step
//! of a plan) reuses them.

use crate::so3::{kernel_basis, spherical_harmonics_up_to};
use std::cell::RefCell;
use std::collections::HashMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use tch::nn::{self, Module};
use tch::{Kind, Tensor};

/// Channels per degree: `fibre[l]` for `l = 0 ..= lmax` (0 leaves a degree out).
pub type Fibre = Vec<usize>;

/// Features per degree, `features[l]: [nodes, fibre[l], 2l + 1]` (absent degrees: `None`).
pub type Features = Vec<Option<Tensor>>;

/// Type-1 features are stored in the spherical harmonics' order (y, z, x):
/// `[…, 3]` xyz → yzx.
pub fn to_harmonic_order(v: &Tensor) -> Tensor {
    Tensor::stack(&[v.select(-1, 1), v.select(-1, 2), v.select(-1, 0)], -1)
}

/// `[…, 3]` yzx → xyz.
pub fn from_harmonic_order(v: &Tensor) -> Tensor {
    Tensor::stack(&[v.select(-1, 2), v.select(-1, 0), v.select(-1, 1)], -1)
}

/// Graphs of at least this many edges recompute their radial networks in backward
/// ([`super::fused::recomputed_radial`]): ET-SEED's `paper` network at its batch of 32
/// (524 288 edges) would otherwise keep about 7 GB of radial activations a training
/// step; below it they fit, and running each radial network twice would cost time.
pub const RECOMPUTE_RADIAL_FROM_EDGES: i64 = 1 << 18;

/// A directed graph over a batch of clouds with what the kernels need of it.
#[derive(Debug)]
pub struct Graph {
    /// `[E]` source and destination node (flat over the batch: `b·N + i`).
    pub src: Tensor,
    pub dst: Tensor,
    /// `[E, 1]` edge lengths.
    pub length: Tensor,
    pub nodes: i64,
    /// Per output degree `l`, the kernel bases of every input degree `k = 0 ..= lmax`
    /// stacked along the rows, `[E, Σ_k n_J·(2k + 1), 2l + 1]`, rows (k, J ascending,
    /// m_k): a convolution reads the rows of its input degrees in place.
    bases: Vec<Tensor>,
    /// Whether the convolutions' radial networks keep only their inputs for backward
    /// and run again there ([`RECOMPUTE_RADIAL_FROM_EDGES`]).
    pub recompute_radial: bool,
    /// Each convolution's radial weights on these edges, by the convolution's id:
    /// they depend on the edge lengths only, so the K denoising steps of a plan
    /// compute them once. A graph must therefore not outlive a change of weights
    /// (training builds one per step).
    radial: RefCell<HashMap<usize, Tensor>>,
}

impl Graph {
    /// The kNN graph of each cloud `xyz [B, N, 3]`: every node receives edges from its
    /// `k` nearest other points (no self loops: the zero vector has no direction).
    /// Bases for every degree pair up to `lmax`.
    pub fn knn(xyz: &Tensor, k: usize, lmax: usize) -> Self {
        let s = xyz.size();
        let (b, n) = (s[0], s[1]);
        let k = (k as i64).min(n - 1);
        let src = super::knn_flat(xyz, k + 1).narrow(2, 1, k).reshape([-1]);
        let dst = Tensor::arange(b * n, (Kind::Int64, xyz.device()))
            .reshape([b * n, 1])
            .expand([b * n, k], false)
            .reshape([-1]);
        let flat = xyz.reshape([b * n, 3]);
        let rel = flat.index_select(0, &dst) - flat.index_select(0, &src);
        Self::from_edges(src, dst, &rel, b * n, lmax)
    }

    /// A graph of the given edges; `rel [E, 3]` = position of dst − position of src.
    pub fn from_edges(src: Tensor, dst: Tensor, rel: &Tensor, nodes: i64, lmax: usize) -> Self {
        let length = rel.square().sum_dim_intlist(-1, true, None::<Kind>).sqrt();
        let harmonics = spherical_harmonics_up_to(2 * lmax, rel);
        let bases = (0..=lmax)
            .map(|l| {
                let per_kj: Vec<Tensor> = (0..=lmax)
                    .flat_map(|k| kernel_basis(l, k))
                    .map(|(j, q)| {
                        let q = q.to_kind(rel.kind()).to_device(rel.device());
                        // [E, 2k+1, 2l+1]: W_J(x)[a, b] = Σ_m Q[a, b, m] Y_J^m(x̂), transposed.
                        Tensor::einsum("abm,em->eba", &[&q, &harmonics[j]], None::<i64>)
                    })
                    .collect();
                Tensor::cat(&per_kj, 1)
            })
            .collect();
        let recompute_radial = src.size()[0] >= RECOMPUTE_RADIAL_FROM_EDGES;
        Self { src, dst, length, nodes, bases, recompute_radial, radial: RefCell::new(HashMap::new()) }
    }

    /// The bases of the pairs `(l, k)` for `k` in `ks` (ascending), stacked along the
    /// rows: `[E, Σ_k n_J·(2k + 1), 2l + 1]`, a view of the graph's when the degrees
    /// are consecutive (a convolution's usually are), a copy otherwise.
    fn bases_of(&self, l: usize, ks: &[usize]) -> Tensor {
        let first_row = |k: usize| (0..k).map(|k| Self::paths(l, k) * (2 * k + 1)).sum::<usize>() as i64;
        let rows = |k: usize| (Self::paths(l, k) * (2 * k + 1)) as i64;
        let run = |ks: &[usize]| self.bases[l].narrow(1, first_row(ks[0]), ks.iter().map(|&k| rows(k)).sum());
        if ks.windows(2).all(|w| w[1] == w[0] + 1) {
            run(ks)
        } else {
            Tensor::cat(&ks.iter().map(|&k| run(&[k])).collect::<Vec<_>>(), 1)
        }
    }

    /// Edge values `x [E, …]` summed onto their destination nodes: `[nodes, …]`.
    pub fn sum_at_destinations(&self, x: &Tensor) -> Tensor {
        let mut size = x.size();
        size[0] = self.nodes;
        Tensor::zeros(size, (x.kind(), x.device())).index_add(0, &self.dst, x)
    }

    /// The radial weights of convolution `id`, computed by `compute` on first use.
    fn radial_weights(&self, id: usize, compute: impl FnOnce() -> Tensor) -> Tensor {
        if let Some(w) = self.radial.borrow().get(&id) {
            return w.shallow_clone();
        }
        let w = compute();
        self.radial.borrow_mut().insert(id, w.shallow_clone());
        w
    }

    pub fn edges(&self) -> i64 {
        self.src.size()[0]
    }

    /// Paths (values of J) from degree `k` to degree `l`.
    pub fn paths(l: usize, k: usize) -> usize {
        2 * l.min(k) + 1
    }
}

/// The radial network of a convolution: edge length → one weight per output
/// channel and path, `Linear(1→h) LN ReLU Linear(h→h) LN ReLU Linear(h→Σ C·n_J)`.
#[derive(Debug)]
struct Radial {
    layers: (nn::Linear, nn::LayerNorm, nn::Linear, nn::LayerNorm, nn::Linear),
}

impl Radial {
    fn new(p: nn::Path, hidden: i64, out: i64) -> Self {
        Self {
            layers: (
                nn::linear(&p / "l0", 1, hidden, Default::default()),
                nn::layer_norm(&p / "n0", vec![hidden], Default::default()),
                nn::linear(&p / "l1", hidden, hidden, Default::default()),
                nn::layer_norm(&p / "n1", vec![hidden], Default::default()),
                nn::linear(&p / "l2", hidden, out, Default::default()),
            ),
        }
    }

    /// `[E, 1]` → `[E, out]`; `recompute`: keep only `length` for backward
    /// ([`super::fused::recomputed_radial`], the same numbers).
    fn forward(&self, length: &Tensor, recompute: bool) -> Tensor {
        let (a, na, b, nb, c) = &self.layers;
        if recompute {
            fn affine(n: &nn::LayerNorm) -> [&Tensor; 2] {
                [n.ws.as_ref().expect("an affine norm"), n.bs.as_ref().expect("an affine norm")]
            }
            fn linear(l: &nn::Linear) -> [&Tensor; 2] {
                [&l.ws, l.bs.as_ref().expect("a bias")]
            }
            let [p0, p1] = linear(a);
            let [p2, p3] = affine(na);
            let [p4, p5] = linear(b);
            let [p6, p7] = affine(nb);
            let [p8, p9] = linear(c);
            return super::fused::recomputed_radial(length, [p0, p1, p2, p3, p4, p5, p6, p7, p8, p9]);
        }
        c.forward(&nb.forward(&b.forward(&na.forward(&a.forward(length)).relu())).relu())
    }
}

/// Channel mixing per degree, `[nodes, C_in, 2l+1]` → `[nodes, C_out, 2l+1]`
/// (a bias on degree 0 only: a constant vector would not turn).
#[derive(Debug)]
pub struct SelfInteraction {
    weights: Vec<Option<(Tensor, Option<Tensor>)>>,
}

impl SelfInteraction {
    pub fn new(p: nn::Path, fibre_in: &Fibre, fibre_out: &Fibre) -> Self {
        let weights = (0..fibre_out.len())
            .map(|l| {
                let (ci, co) = (*fibre_in.get(l).unwrap_or(&0) as i64, fibre_out[l] as i64);
                (ci > 0 && co > 0).then(|| {
                    let b = 1.0 / (ci as f64).sqrt();
                    let w = p.var(&format!("w{l}"), &[co, ci], nn::Init::Uniform { lo: -b, up: b });
                    (w, (l == 0).then(|| p.var("b0", &[co, 1], nn::Init::Const(0.0))))
                })
            })
            .collect();
        Self { weights }
    }

    pub fn forward(&self, f: &Features) -> Features {
        self.weights
            .iter()
            .enumerate()
            .map(|(l, w)| {
                let (w, bias) = w.as_ref()?;
                let x = f.get(l)?.as_ref()?;
                let y = w.matmul(x);
                Some(match bias {
                    Some(b) => y + b,
                    None => y,
                })
            })
            .collect()
    }
}

/// The equivariant convolution: for each output degree `l`, the message on edge
/// `e = (s → d)` is `Σ_k Σ_J w_{lkJ,c}(|x_e|) · W_J(x_e) (M_{lk} f^k)_c[s]`, with `M_{lk}`
/// a channel mixing on the nodes and one radial weight per output channel and path.
#[derive(Debug)]
pub struct Conv {
    /// `(l, k)` pairs with both degrees present, and each pair's mixing `[C_l, C_k]`.
    pairs: Vec<(usize, usize, Tensor)>,
    radial: Radial,
    /// Offsets of each pair's weights in the radial output.
    offsets: Vec<i64>,
    fibre_out: Fibre,
    /// Unique per convolution: the key of its radial weights in a [`Graph`].
    id: usize,
}

static NEXT_CONV: AtomicUsize = AtomicUsize::new(0);

impl Conv {
    pub fn new(p: nn::Path, fibre_in: &Fibre, fibre_out: &Fibre, radial_hidden: usize) -> Self {
        let mut pairs = Vec::new();
        let mut offsets = vec![0i64];
        for (l, &co) in fibre_out.iter().enumerate() {
            for (k, &ci) in fibre_in.iter().enumerate() {
                if co == 0 || ci == 0 {
                    continue;
                }
                let b = 1.0 / ((ci * fibre_in.iter().filter(|&&c| c > 0).count()) as f64).sqrt();
                let m = p.var(&format!("mix{l}{k}"), &[co as i64, ci as i64], nn::Init::Uniform { lo: -b, up: b });
                pairs.push((l, k, m));
                offsets.push(offsets.last().unwrap() + (co * Graph::paths(l, k)) as i64);
            }
        }
        let radial = Radial::new(&p / "radial", radial_hidden as i64, *offsets.last().unwrap());
        Self { pairs, radial, offsets, fibre_out: fibre_out.clone(), id: NEXT_CONV.fetch_add(1, Ordering::Relaxed) }
    }

    /// Messages per output degree, `[E, C_l, 2l+1]`.
    ///
    /// Per output degree, the inputs are mixed on the nodes, and one contraction
    /// ([`super::fused::contract`]) gathers each pair's `[C_l, 2k+1]` from the edge's
    /// source, weights it by its radial weights per path and sums it against the
    /// stacked bases `[E, Σ n_J·(2k+1), 2l+1]` over k, J and m_k at once: on a CPU in
    /// one fused pass over the edges, elsewhere with libtorch's operators.
    pub fn forward(&self, graph: &Graph, f: &Features) -> Features {
        let weights = graph.radial_weights(self.id, || self.radial.forward(&graph.length, graph.recompute_radial));
        (0..self.fibre_out.len())
            .map(|l| {
                let pairs: Vec<(usize, usize, &Tensor, &Tensor)> = self
                    .pairs
                    .iter()
                    .enumerate()
                    .filter(|(_, (pl, _, _))| *pl == l)
                    .filter_map(|(i, (_, k, mix))| Some((i, *k, mix, f.get(*k)?.as_ref()?)))
                    .collect();
                if pairs.is_empty() {
                    return None;
                }
                let mixed: Vec<Tensor> = pairs.iter().map(|(_, _, mix, x)| mix.matmul(x)).collect();
                let mixed = Tensor::cat(&mixed, 2); // [nodes, C_l, Σ (2k+1)]
                let ks: Vec<usize> = pairs.iter().map(|p| p.1).collect();
                // The radial weights of these pairs, [E, C_l·Σ n_J] pair-major (a view
                // when, as usual, every input degree is present and they are adjacent).
                let spans: Vec<(i64, i64)> =
                    pairs.iter().map(|&(i, ..)| (self.offsets[i], self.offsets[i + 1] - self.offsets[i])).collect();
                let w = if spans.windows(2).all(|s| s[0].0 + s[0].1 == s[1].0) {
                    weights.narrow(1, spans[0].0, spans.iter().map(|s| s.1).sum())
                } else {
                    Tensor::cat(&spans.iter().map(|&(at, n)| weights.narrow(1, at, n)).collect::<Vec<_>>(), 1)
                };
                let shape: Vec<(i64, i64)> =
                    ks.iter().map(|&k| ((2 * k + 1) as i64, Graph::paths(l, k) as i64)).collect();
                Some(super::fused::contract(&mixed, &graph.src, &w, &graph.bases_of(l, &ks), &shape))
            })
            .collect()
    }
}

/// Per degree, the norms of each channel's vectors go through LayerNorm and ReLU,
/// and the vectors are rescaled to them (directions kept).
#[derive(Debug)]
pub struct NormNonlinearity {
    norms: Vec<Option<nn::LayerNorm>>,
}

impl NormNonlinearity {
    pub fn new(p: nn::Path, fibre: &Fibre) -> Self {
        let norms = fibre
            .iter()
            .enumerate()
            .map(|(l, &c)| (c > 0).then(|| nn::layer_norm(&p / format!("ln{l}"), vec![c as i64], Default::default())))
            .collect();
        Self { norms }
    }

    pub fn forward(&self, f: &Features) -> Features {
        f.iter()
            .zip(&self.norms)
            .map(|(x, ln)| {
                let (x, ln) = (x.as_ref()?, ln.as_ref()?);
                let norm = x.square().sum_dim_intlist(-1, false, None::<Kind>).clamp_min(1e-12).sqrt();
                let scale = ln.forward(&norm).relu() / &norm;
                Some(x * scale.unsqueeze(-1))
            })
            .collect()
    }
}

/// One SE(3)-Transformer attention block (one head): keys and values from
/// convolutions of the source nodes, queries from a channel mixing of the
/// destination node, logits `⟨k, q⟩ / √dim` softmaxed over each node's incoming
/// edges, and the attended values concatenated with the input (the skip) into an
/// output projection, then the norm non-linearity.
#[derive(Debug)]
pub struct AttentionBlock {
    key: Conv,
    value: Conv,
    query: SelfInteraction,
    project: SelfInteraction,
    norm: NormNonlinearity,
    key_fibre: Fibre,
    value_fibre: Fibre,
}

impl AttentionBlock {
    pub fn new(p: nn::Path, fibre_in: &Fibre, fibre_out: &Fibre, radial_hidden: usize) -> Self {
        let key_fibre = fibre_out.clone();
        let value_fibre = fibre_out.clone();
        let cat: Fibre = (0..fibre_out.len()).map(|l| value_fibre[l] + fibre_in.get(l).copied().unwrap_or(0)).collect();
        Self {
            key: Conv::new(&p / "key", fibre_in, &key_fibre, radial_hidden),
            value: Conv::new(&p / "value", fibre_in, &value_fibre, radial_hidden),
            query: SelfInteraction::new(&p / "query", fibre_in, &key_fibre),
            project: SelfInteraction::new(&p / "project", &cat, fibre_out),
            norm: NormNonlinearity::new(&p / "norm", fibre_out),
            key_fibre,
            value_fibre,
        }
    }

    pub fn forward(&self, graph: &Graph, f: &Features) -> Features {
        let keys = self.key.forward(graph, f);
        let values = self.value.forward(graph, f);
        let queries = self.query.forward(f);
        let dim: usize = self.key_fibre.iter().enumerate().map(|(l, c)| c * (2 * l + 1)).sum();
        let mut logits: Option<Tensor> = None;
        for (k, q) in keys.iter().zip(&queries) {
            let (Some(k), Some(q)) = (k, q) else { continue };
            let dot = (k * q.index_select(0, &graph.dst)).sum_dim_intlist([1, 2].as_slice(), false, None::<Kind>);
            logits = Some(match logits {
                Some(acc) => acc + dot,
                None => dot,
            });
        }
        let logits = logits.expect("keys of some degree") / (dim as f64).sqrt();
        let alpha = edge_softmax(&logits, &graph.dst, graph.nodes);
        let alpha = alpha.reshape([-1, 1, 1]);
        let attended: Features =
            values.iter().map(|v| Some(graph.sum_at_destinations(&(v.as_ref()? * &alpha)))).collect();
        let cat: Features = (0..self.value_fibre.len())
            .map(|l| match (attended.get(l).and_then(|x| x.as_ref()), f.get(l).and_then(|x| x.as_ref())) {
                (Some(a), Some(x)) => Some(Tensor::cat(&[a, x], 1)),
                (Some(a), None) => Some(a.shallow_clone()),
                (None, Some(x)) => Some(x.shallow_clone()),
                (None, None) => None,
            })
            .collect();
        self.norm.forward(&self.project.forward(&cat))
    }
}

/// Softmax of `logits [E]` over the edges that share a destination node. Shifted
/// by the largest logit of all (a softmax does not change under a shift), not per
/// node: libtorch's per-index maximum (`index_reduce`) is a beta API that warns.
pub fn edge_softmax(logits: &Tensor, dst: &Tensor, nodes: i64) -> Tensor {
    let max = tch::no_grad(|| logits.max());
    let e = (logits - max).exp();
    let sum = Tensor::zeros([nodes], (logits.kind(), logits.device())).index_add(0, dst, &e);
    e / sum.index_select(0, dst)
}

/// A stack of attention blocks and a final convolution (aggregated by mean over
/// each node's incoming edges) to the output fibre.
#[derive(Debug)]
pub struct Se3Transformer {
    blocks: Vec<AttentionBlock>,
    output: Conv,
}

impl Se3Transformer {
    pub fn new(
        p: nn::Path,
        fibre_in: &Fibre,
        hidden: &Fibre,
        layers: usize,
        fibre_out: &Fibre,
        radial_hidden: usize,
    ) -> Self {
        let blocks = (0..layers)
            .map(|i| {
                AttentionBlock::new(
                    &p / format!("block{i}"),
                    if i == 0 { fibre_in } else { hidden },
                    hidden,
                    radial_hidden,
                )
            })
            .collect();
        let last = if layers == 0 { fibre_in } else { hidden };
        Self { blocks, output: Conv::new(&p / "output", last, fibre_out, radial_hidden) }
    }

    /// Node features of the output fibre.
    pub fn forward(&self, graph: &Graph, f: &Features) -> Features {
        let mut h: Features = f.iter().map(|x| x.as_ref().map(|t| t.shallow_clone())).collect();
        for b in &self.blocks {
            h = b.forward(graph, &h);
        }
        let messages = self.output.forward(graph, &h);
        let degree = graph.sum_at_destinations(&graph.length.ones_like()).clamp_min(1.0).reshape([-1, 1, 1]);
        messages.into_iter().map(|m| Some(graph.sum_at_destinations(&m?) / &degree)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::so3::wigner_d;
    use nalgebra::{Matrix3, Rotation3, Unit, Vector3};
    use tch::Device;

    const F64: (Kind, Device) = (Kind::Double, Device::Cpu);

    fn rotation(seed: u64) -> Matrix3<f64> {
        let a = [0.3 + seed as f64, -0.2 * seed as f64, 1.0];
        *Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::from(a)), 0.4 + 0.37 * seed as f64).matrix()
    }

    /// `D_l(R)` applied to features `[n, C, 2l+1]`.
    fn turn(f: &Features, r: &Matrix3<f64>) -> Features {
        f.iter()
            .enumerate()
            .map(|(l, x)| {
                let x = x.as_ref()?;
                let d = wigner_d(l, r);
                let dt = Tensor::from_slice(d.as_slice()).reshape([(2 * l + 1) as i64; 2]); // Dᵀ (column-major)
                Some(x.matmul(&dt))
            })
            .collect()
    }

    fn max_diff(a: &Features, b: &Features) -> f64 {
        a.iter()
            .zip(b)
            .filter_map(|(x, y)| Some((x.as_ref()? - y.as_ref()?).abs().max().double_value(&[])))
            .fold(0.0, f64::max)
    }

    /// The convolution by its definition, one edge, output channel and path at a time:
    /// `Σ_k Σ_J w_{lkJ,c}(|x_e|) · Σ_{a,b,m} Q_J[a, b, m] Y_J^m(x̂_e) (M_{lk} f^k)_c[s, b]`.
    fn conv_by_definition(conv: &Conv, g: &Graph, rel: &Tensor, f: &Features) -> Features {
        use crate::so3::{kernel_basis, spherical_harmonics_up_to};
        let harmonics = spherical_harmonics_up_to(6, rel);
        let w = conv.radial.forward(&g.length, false); // [E, Σ C·n_J]
        let src = Vec::<i64>::try_from(&g.src).unwrap();
        let mut out: Features = conv.fibre_out.iter().map(|_| None).collect();
        for (i, (l, k, mix)) in conv.pairs.iter().enumerate() {
            let (l, k) = (*l, *k);
            let co = conv.fibre_out[l] as i64;
            let mixed = mix.matmul(f[k].as_ref().unwrap()); // [N, C_l, 2k+1]
            let msg = Tensor::zeros([g.edges(), co, (2 * l + 1) as i64], F64);
            for (p, (j, q)) in kernel_basis(l, k).into_iter().enumerate() {
                let q = q.to_kind(Kind::Double);
                for e in 0..g.edges() {
                    let kernel = Tensor::einsum("abm,m->ab", &[&q, &harmonics[j].get(e)], None::<i64>);
                    for c in 0..co {
                        let weight = w.get(e).get(conv.offsets[i] + c * Graph::paths(l, k) as i64 + p as i64);
                        let x = mixed.get(src[e as usize]).get(c); // [2k+1]
                        let add = weight * kernel.mv(&x);
                        let _ = msg.get(e).get(c).f_add_(&add).unwrap();
                    }
                }
            }
            out[l] = Some(match out[l].take() {
                Some(acc) => acc + msg,
                None => msg,
            });
        }
        out
    }

    /// Inputs of every degree, and of degrees 0 and 2 (bases not a view of the graph's).
    #[test]
    fn the_convolution_computes_its_definition() {
        for fin in [vec![3, 2, 2], vec![3, 0, 2]] {
            let mut vs = nn::VarStore::new(Device::Cpu);
            let fout: Fibre = vec![2, 3, 2];
            let conv = Conv::new(vs.root(), &fin, &fout, 8);
            vs.double();
            let xyz = Tensor::randn([1, 12, 3], F64);
            let g = Graph::knn(&xyz, 3, 2);
            let flat = xyz.reshape([12, 3]);
            let rel = flat.index_select(0, &g.dst) - flat.index_select(0, &g.src);
            let f = features(12, &fin);
            let e = tch::no_grad(|| max_diff(&conv.forward(&g, &f), &conv_by_definition(&conv, &g, &rel, &f)));
            assert!(e < 1e-12, "inputs {fin:?}: {e}");
        }
    }

    fn features(n: i64, fibre: &Fibre) -> Features {
        fibre
            .iter()
            .enumerate()
            .map(|(l, &c)| (c > 0).then(|| Tensor::randn([n, c as i64, (2 * l + 1) as i64], F64)))
            .collect()
    }

    fn cloud_and_turned(r: &Matrix3<f64>) -> (Tensor, Tensor) {
        let xyz = Tensor::randn([2, 40, 3], F64);
        let rt = Tensor::from_slice(r.as_slice()).reshape([3, 3]);
        let shift = Tensor::from_slice(&[0.5, -2.0, 1.0]);
        (xyz.shallow_clone(), xyz.matmul(&rt) + shift)
    }

    /// At 4 hidden channels (the kernel's loops) and at the networks' 8 (its vector
    /// kernels, `csrc/tfn.cpp`).
    #[test]
    fn every_layer_is_equivariant_in_f64() {
        for width in [4, 8] {
            layers_are_equivariant(width);
        }
    }

    fn layers_are_equivariant(width: usize) {
        let mut vs = nn::VarStore::new(Device::Cpu);
        let fin: Fibre = vec![5, 3];
        let hidden: Fibre = vec![width; 4];
        let conv = Conv::new(vs.root() / "conv", &fin, &hidden, 16);
        let si = SelfInteraction::new(vs.root() / "si", &hidden, &fin);
        let norm = NormNonlinearity::new(vs.root() / "norm", &hidden);
        let block = AttentionBlock::new(vs.root() / "att", &fin, &hidden, 16);
        let net = Se3Transformer::new(vs.root() / "net", &fin, &hidden, 2, &vec![2, 1], 16);
        vs.double();
        for seed in 0..5 {
            let r = rotation(seed);
            let (xyz, turned) = cloud_and_turned(&r);
            let (g, gr) = (Graph::knn(&xyz, 8, 3), Graph::knn(&turned, 8, 3));
            assert_eq!(Vec::<i64>::try_from(&g.src).unwrap(), Vec::<i64>::try_from(&gr.src).unwrap(), "same graph");
            let f = features(80, &fin);
            let fr = turn(&f, &r);
            let h = features(80, &hidden);
            let e = max_diff(&turn(&conv.forward(&g, &f), &r), &conv.forward(&gr, &fr));
            assert!(e < 1e-9, "conv, width {width}: {e}");
            assert!(
                max_diff(&turn(&si.forward(&h), &r), &si.forward(&turn(&h, &r))) < 1e-9,
                "self-interaction, width {width}"
            );
            assert!(max_diff(&turn(&norm.forward(&h), &r), &norm.forward(&turn(&h, &r))) < 1e-9, "norm, width {width}");
            let e = max_diff(&turn(&block.forward(&g, &f), &r), &block.forward(&gr, &fr));
            assert!(e < 1e-9, "attention, width {width}: {e}");
            let e = max_diff(&turn(&net.forward(&g, &f), &r), &net.forward(&gr, &fr));
            assert!(e < 1e-9, "transformer, width {width}: {e}");
        }
    }

    #[test]
    fn a_graph_reused_across_passes_gives_what_a_fresh_one_gives() {
        let vs = nn::VarStore::new(Device::Cpu);
        let fin: Fibre = vec![3, 2];
        let net = Se3Transformer::new(vs.root(), &fin, &vec![4, 4], 2, &vec![2, 1], 8);
        let xyz = Tensor::randn([2, 30, 3], (Kind::Float, Device::Cpu));
        let f = features(60, &fin).into_iter().map(|x| x.map(|t| t.to_kind(Kind::Float))).collect::<Features>();
        let reused = Graph::knn(&xyz, 6, 1);
        for _ in 0..3 {
            let a = net.forward(&reused, &f);
            let b = net.forward(&Graph::knn(&xyz, 6, 1), &f);
            assert_eq!(max_diff(&a, &b), 0.0);
        }
        assert_eq!(reused.radial.borrow().len(), 2 * 2 + 1, "key and value of two blocks, the output");
    }

    /// A transformer's value and every parameter's gradient are the same whether its
    /// radial networks keep their activations or run again in backward (f64).
    #[test]
    fn recomputing_the_radial_networks_changes_no_number() {
        let mut vs = nn::VarStore::new(Device::Cpu);
        let fin: Fibre = vec![3, 2];
        let net = Se3Transformer::new(vs.root(), &fin, &vec![4, 4, 4], 2, &vec![2, 1], 8);
        vs.double();
        let xyz = Tensor::randn([2, 30, 3], F64);
        let f = features(60, &fin);
        let run = |recompute: bool| {
            let mut g = Graph::knn(&xyz, 6, 2);
            assert!(!g.recompute_radial, "a small graph keeps its activations");
            g.recompute_radial = recompute;
            let out = net.forward(&g, &f);
            let loss =
                out.iter().flatten().map(|t| (t * t).sum(Kind::Double)).fold(Tensor::zeros([], F64), |a, b| a + b);
            let params = vs.trainable_variables();
            let grads = Tensor::run_backward(&[loss.shallow_clone()], &params, false, false);
            (loss.double_value(&[]), grads)
        };
        let ((kept, g_kept), (again, g_again)) = (run(false), run(true));
        assert_eq!(kept, again);
        assert_eq!(g_kept.len(), g_again.len());
        let mut compared = 0;
        for (a, b) in g_kept.iter().zip(&g_again) {
            // (A parameter the loss does not reach, as the last block's queries of
            // degrees the output lacks, has no gradient either way.)
            assert_eq!(a.defined(), b.defined());
            if a.defined() {
                let diff = (a - b).abs().max().double_value(&[]);
                assert!(diff < 1e-12, "{diff}");
                compared += 1;
            }
        }
        assert!(compared > 5 * 10, "{compared}: the five radial networks' parameters among them");
    }

    #[test]
    fn edge_softmax_normalises_over_each_destination() {
        let logits = Tensor::from_slice(&[1.0, 2.0, 3.0, 0.5, 100.0]);
        let dst = Tensor::from_slice(&[0i64, 0, 1, 1, 2]);
        let a = Vec::<f64>::try_from(edge_softmax(&logits, &dst, 4)).unwrap();
        let s = |x: f64, y: f64| x.exp() / (x.exp() + y.exp());
        assert!((a[0] - s(1.0, 2.0)).abs() < 1e-12 && (a[2] - s(3.0, 0.5)).abs() < 1e-12 && (a[4] - 1.0).abs() < 1e-12);
    }
}
