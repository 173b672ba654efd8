//! Fused CPU kernels written in C++ against libtorch (`policy/csrc/`), each an
//! autograd function: where a sequence of libtorch operators on tensors with
//! dimensions of 1 to 7 elements costs more in memory traffic and loop overhead
//! than in arithmetic.

use super::vn_ops::{Act, act_along};
use tch::Tensor;
use torch_sys::C_tensor;

unsafe extern "C" {
    fn equibench_tfn_contract(
        x: *mut C_tensor,
        src: *mut C_tensor,
        w: *mut C_tensor,
        bases: *mut C_tensor,
        spec: *const i64,
        spec_len: i64,
    ) -> *mut C_tensor;
    fn equibench_recomputed_radial(length: *mut C_tensor, p: *const *mut C_tensor, count: i64) -> *mut C_tensor;
    fn equibench_vn_linear_relu_mean(v: *mut C_tensor, w: *mut C_tensor, d: *mut C_tensor) -> *mut C_tensor;
    fn equibench_vn_act_along(x: *mut C_tensor, k: *mut C_tensor, mish: i64) -> *mut C_tensor;
    fn equibench_conv_taps(x: *mut C_tensor, k: i64, stride: i64, padding: i64) -> *mut C_tensor;
    fn equibench_group_norm_mish(
        x: *mut C_tensor,
        g: *mut C_tensor,
        b: *mut C_tensor,
        groups: i64,
        eps: f64,
    ) -> *mut C_tensor;
    fn equibench_point_mlp_max(x: *mut C_tensor, p: *const *mut C_tensor, count: i64, eps: f64) -> *mut C_tensor;
    fn equibench_last_error() -> *const std::ffi::c_char;
}

/// The message the last kernel that failed on this thread left.
pub(crate) fn last_error() -> String {
    // SAFETY: the accessor returns this thread's message, alive until the next failure.
    unsafe { std::ffi::CStr::from_ptr(equibench_last_error()) }.to_string_lossy().into_owned()
}

/// A kernel's new tensor, or a panic with the message the kernel left (a shape or
/// kind the caller got wrong, as libtorch's own operators panic in tch).
///
/// # Safety
/// `y` is null or a tensor the caller owns from now on, returned by a kernel called
/// on this thread just before.
unsafe fn take(y: *mut C_tensor) -> Tensor {
    unsafe {
        if y.is_null() {
            panic!("{}", last_error());
        }
        Tensor::from_ptr(y)
    }
}

/// EquiBot's edge layer: two bias-free linear maps of the edges `v [B, I, 3, N, K]`,
/// features `x = W v` and directions `d = D v` (`w`, `d` `[C, I]`), the vector-neuron
/// ReLU of `x` along `d`, and the mean over the last axis (each point's neighbours):
/// `[B, C, 3, N]`, `mean_k x − u·min(x·u, 0)` with `u = d / max(|d|, 1e-12)`.
///
/// On a CPU one fused pass with its (first-order) backward, which never materialises
/// `x` and `d` (`[B, 2C, 3, N, K]`); elsewhere [`vn_linear_relu_mean_with_operators`].
pub fn vn_linear_relu_mean(v: &Tensor, w: &Tensor, d: &Tensor) -> Tensor {
    if v.device() != tch::Device::Cpu {
        return vn_linear_relu_mean_with_operators(v, w, d);
    }
    // SAFETY: live tensors for the call; the kernel returns a new tensor or null.
    unsafe { take(equibench_vn_linear_relu_mean(v.as_ptr() as *mut _, w.as_ptr() as *mut _, d.as_ptr() as *mut _)) }
}

/// [`vn_linear_relu_mean`] with libtorch's operators: both maps as one product, then
/// [`act_along`] and the mean.
pub fn vn_linear_relu_mean_with_operators(v: &Tensor, w: &Tensor, d: &Tensor) -> Tensor {
    let (s, c) = (v.size(), w.size()[0]);
    let both = Tensor::cat(&[w, d], 0).matmul(&v.reshape([s[0], s[1], -1])).reshape([s[0], 2 * c, s[2], s[3], s[4]]);
    act_along(&both.narrow(1, 0, c), &both.narrow(1, c, c), 2, Act::Relu).mean_dim(-1, false, None::<tch::Kind>)
}

/// The vector-neuron activation of `x [B, 3, …]` along directions `k` (same shape,
/// vectors on axis 1): [`act_along`]. On a CPU one pass forward and one
/// backward that keep only `x` and `k` ([`act_along`]'s operators make a
/// dozen passes forward and keep their intermediates); elsewhere the operators.
pub fn vn_act_along(x: &Tensor, k: &Tensor, act: Act) -> Tensor {
    if x.device() != tch::Device::Cpu {
        return act_along(x, k, 1, act);
    }
    let mish = i64::from(act == Act::Mish);
    // SAFETY: live tensors for the call; the kernel returns a new tensor or null.
    unsafe { take(equibench_vn_act_along(x.as_ptr() as *mut _, k.as_ptr() as *mut _, mish)) }
}

/// The shifted inputs of a temporal convolution of `x [R, L, C]` (channels last) with a
/// kernel of `k` taps, `stride` and zero `padding`: `[R, L', C·K]`, columns (channel,
/// tap) as PyTorch's weight `[C_out, C, K]` flattens, row `o` holding inputs
/// `o·stride − padding …` (zero outside the sequence). On a CPU one pass each way, the
/// value and gradient the operators' bit for bit; elsewhere [`conv_taps_with_operators`].
pub fn conv_taps(x: &Tensor, k: i64, stride: i64, padding: i64) -> Tensor {
    if x.device() != tch::Device::Cpu {
        return conv_taps_with_operators(x, k, stride, padding);
    }
    // SAFETY: a live tensor for the call; the kernel returns a new tensor or null.
    let cols = unsafe { take(equibench_conv_taps(x.as_ptr() as *mut _, k, stride, padding)) };
    // [R, L', C, K] → [R, L', C·K]
    cols.flatten(2, 3)
}

/// [`conv_taps`] with libtorch's operators: the padded rows, `k` strided slices stacked.
pub fn conv_taps_with_operators(x: &Tensor, k: i64, stride: i64, padding: i64) -> Tensor {
    let (r, l) = (x.size()[0], x.size()[1]);
    let padded = x.constant_pad_nd([0, 0, padding, padding]);
    let l_out = (l + 2 * padding - k) / stride + 1;
    let tap = |j: i64| padded.slice(1, j, j + stride * (l_out - 1) + 1, stride);
    Tensor::stack(&(0..k).map(tap).collect::<Vec<_>>(), -1).reshape([r, l_out, -1])
}

/// `mish(GroupNorm(x))` for `x [B, C, L]` in `groups` groups with per-channel `γ`, `β`
/// `[C]` (f32 or f64, on a CPU): one call forward and one backward
/// (`csrc/group_norm_mish.cpp`), the operators' values and gradients to rounding.
pub fn group_norm_mish(x: &Tensor, groups: i64, gamma: &Tensor, beta: &Tensor, eps: f64) -> Tensor {
    // SAFETY: live tensors for the call; the kernel returns a new tensor or null.
    unsafe {
        let (x, g, b) = (x.as_ptr() as *mut _, gamma.as_ptr() as *mut _, beta.as_ptr() as *mut _);
        take(equibench_group_norm_mish(x, g, b, groups, eps))
    }
}

/// The DP3 encoder's per-point layers and its max over the points, on a CPU in one
/// autograd function (`csrc/point_mlp.cpp`): for `x [G, N, C₀]` (f32 or f64) and
/// per layer `(weight [C_l, C_{l−1}], bias, γ, β)` (each `[C_l]`), `max over N of
/// ReLU(LN(h W_lᵀ + b_l) γ_l + β_l)` layer after layer → `[G, C_L]`: the operators'
/// values and gradients to rounding, its backward only over the points the max picked.
pub fn point_mlp_max(x: &Tensor, layers: &[[&Tensor; 4]], eps: f64) -> Tensor {
    let p: Vec<*mut C_tensor> = layers.iter().flatten().map(|t| t.as_ptr() as *mut _).collect();
    // SAFETY: live tensors for the call; the kernel returns a new tensor or null.
    unsafe { take(equibench_point_mlp_max(x.as_ptr() as *mut _, p.as_ptr(), p.len() as i64, eps)) }
}

/// The tensor-field contraction of one output degree of a convolution, on the edges
/// `s → d` of a graph:
/// `y[e, c, a] = Σ_i Σ_j Σ_b w[e, o_i + c·n_i + j] · x[src[e], c, col_i + b] · B[e, row_i + j·m_i + b, a]`
/// for the input degrees `i` of `pairs` = `[(m_i = 2k_i + 1, n_i paths), …]` in order.
///
/// `x [N, C, Σ m_i]` (inputs on the nodes), `src [E]` (each edge's source node),
/// `w [E, C·Σ n_i]` (radial weights, pair-major), `bases [E, Σ n_i·m_i, A]` (no
/// gradient; a view of the first rows of wider bases is read in place) → `[E, C, A]`.
///
/// On a CPU, the fused kernel with its (first-order) backward, which gathers the
/// inputs as it reads them (nothing `[E, C, Σ m_i]` is kept for backward); elsewhere
/// [`contract_with_operators`].
pub fn contract(x: &Tensor, src: &Tensor, w: &Tensor, bases: &Tensor, pairs: &[(i64, i64)]) -> Tensor {
    if x.device() == tch::Device::Cpu {
        fused_contract(x, src, w, bases, pairs)
    } else {
        contract_with_operators(x, src, w, bases, pairs)
    }
}

/// [`contract`] with libtorch's operators: the inputs gathered onto the edges, each
/// pair's scaled by its weights per path, `[E, C, n_i·m_i]`, concatenated and
/// multiplied by the bases in one `bmm`. It stores the gathered and the weighted
/// inputs and runs E tiny matrix products, whose backward reduces over dimensions of
/// 1 to 7 elements: on a CPU the fused kernel costs a fraction of it (`bench perf`,
/// PERFORMANCE.md).
pub fn contract_with_operators(x: &Tensor, src: &Tensor, w: &Tensor, bases: &Tensor, pairs: &[(i64, i64)]) -> Tensor {
    let x = x.index_select(0, src);
    let s = x.size();
    let (e, c) = (s[0], s[1]);
    let (mut column, mut weight) = (0, 0);
    let weighted: Vec<Tensor> = pairs
        .iter()
        .map(|&(m, n)| {
            let xi = x.narrow(2, column, m).unsqueeze(2); // [E, C, 1, m]
            let wi = w.narrow(1, weight, c * n).reshape([e, c, n, 1]);
            column += m;
            weight += c * n;
            (wi * xi).reshape([e, c, n * m])
        })
        .collect();
    Tensor::cat(&weighted, 2).bmm(bases)
}

fn fused_contract(x: &Tensor, src: &Tensor, w: &Tensor, bases: &Tensor, pairs: &[(i64, i64)]) -> Tensor {
    let spec: Vec<i64> = pairs.iter().flat_map(|&(m, n)| [m, n]).collect();
    // SAFETY: live tensors for the call; the kernel copies what it keeps and returns
    // a new tensor or null.
    unsafe {
        let (x, s) = (x.as_ptr() as *mut _, src.as_ptr() as *mut _);
        let (w, b) = (w.as_ptr() as *mut _, bases.as_ptr() as *mut _);
        take(equibench_tfn_contract(x, s, w, b, spec.as_ptr(), spec.len() as i64))
    }
}

/// A convolution's radial network `Linear LN ReLU Linear LN ReLU Linear` on edge
/// lengths `[E, 1]` → `[E, out]`, the same numbers as its layers give, that keeps only
/// its input and its parameters for backward and runs again there (`csrc/radial.cpp`):
/// `parameters` = each layer's weight and bias, in order. Any device.
pub fn recomputed_radial(length: &Tensor, parameters: [&Tensor; 10]) -> Tensor {
    let p: Vec<*mut C_tensor> = parameters.iter().map(|t| t.as_ptr() as *mut _).collect();
    // SAFETY: live tensors for the call; the function returns a new tensor or null.
    unsafe { take(equibench_recomputed_radial(length.as_ptr() as *mut _, p.as_ptr(), p.len() as i64)) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    /// The message of the panic `f` raises (a kernel refusing its inputs).
    fn refused(f: &dyn Fn() -> Tensor) -> String {
        let message = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).expect_err("refused");
        message.downcast_ref::<String>().expect("a message").clone()
    }

    /// A contraction's operands: node inputs, edges' sources, weights, bases, pairs.
    struct Inputs {
        x: Tensor,
        src: Tensor,
        w: Tensor,
        bases: Tensor,
        pairs: Vec<(i64, i64)>,
    }

    /// Random inputs of a contraction with input degrees 0, 1, 2 to output degree 2.
    fn inputs(kind: Kind) -> Inputs {
        inputs_of(kind, 4, vec![(1, 1), (3, 3), (5, 5)], 5)
    }

    /// Random inputs `x [11, c, Σ m]` on 11 nodes, 37 edges from random sources (most
    /// nodes the source of several, some of none), `w [37, c·Σ n]`, bases
    /// `[37, Σ m·n, a]` of `pairs`.
    fn inputs_of(kind: Kind, c: i64, pairs: Vec<(i64, i64)>, a: i64) -> Inputs {
        let (nodes, e) = (11, 37);
        let m: i64 = pairs.iter().map(|p| p.0).sum();
        let n: i64 = pairs.iter().map(|p| p.1).sum();
        let q: i64 = pairs.iter().map(|p| p.0 * p.1).sum();
        let x = Tensor::randn([nodes, c, m], (kind, Device::Cpu)).set_requires_grad(true);
        let src = Tensor::randint(nodes - 2, [e], (Kind::Int64, Device::Cpu));
        let w = Tensor::randn([e, c * n], (kind, Device::Cpu)).set_requires_grad(true);
        Inputs { x, src, w, bases: Tensor::randn([e, q, a], (kind, Device::Cpu)), pairs }
    }

    type Contraction = fn(&Tensor, &Tensor, &Tensor, &Tensor, &[(i64, i64)]) -> Tensor;

    fn value_and_gradients(f: Contraction, i: &Inputs, upstream: &Tensor) -> [Tensor; 3] {
        let y = f(&i.x, &i.src, &i.w, &i.bases, &i.pairs);
        let grads = Tensor::run_backward(&[(&y * upstream).sum(Kind::Double)], &[&i.x, &i.w], false, false);
        [y.detach(), grads[0].shallow_clone(), grads[1].shallow_clone()]
    }

    /// The largest difference of value and gradients between the kernel and the operators.
    fn fused_against_operators(inputs: &Inputs) -> [f64; 3] {
        let s = inputs.w.size();
        let upstream =
            Tensor::randn([s[0], inputs.x.size()[1], inputs.bases.size()[2]], (inputs.x.kind(), Device::Cpu));
        let fused = value_and_gradients(fused_contract, inputs, &upstream);
        let operators = value_and_gradients(contract_with_operators, inputs, &upstream);
        [0, 1, 2].map(|i| (&fused[i] - &operators[i]).abs().max().double_value(&[]))
    }

    #[test]
    fn the_fused_kernel_and_its_backward_equal_the_operators_in_f64() {
        let diffs = fused_against_operators(&inputs(Kind::Double));
        for (what, diff) in ["value", "x's gradient", "w's gradient"].iter().zip(diffs) {
            assert!(diff < 1e-12, "{what}: {diff}");
        }
    }

    /// Views read in place, as a convolution hands them over: the bases of degrees 0–1
    /// as the first rows of those of 0–2 (a graph's), the weights as some columns of
    /// all of a convolution's; the same value and gradients as copies of them give.
    #[test]
    fn the_fused_kernel_reads_views_of_wider_weights_and_bases() {
        let i = inputs(Kind::Double);
        let views = Inputs {
            x: i.x.narrow(2, 0, 4).detach().set_requires_grad(true),
            w: i.w.narrow(1, 0, 4 * 4).detach().set_requires_grad(true),
            bases: i.bases.narrow(1, 0, 1 + 9),
            pairs: vec![(1, 1), (3, 3)],
            ..i
        };
        assert!(!views.w.is_contiguous() && !views.bases.is_contiguous());
        let diffs = fused_against_operators(&views);
        for (what, diff) in ["value", "x's gradient", "w's gradient"].iter().zip(diffs) {
            assert!(diff < 1e-12, "{what}: {diff}");
        }
    }

    /// The networks' 8 channels take the vector kernels (one per output degree 0–3):
    /// every output degree from the input degrees 0–3, in f64 and f32.
    #[test]
    fn the_vector_kernels_of_eight_channels_equal_the_operators() {
        for l in 0..=3i64 {
            let pairs: Vec<(i64, i64)> = (0..=3i64).map(|k| (2 * k + 1, 2 * k.min(l) + 1)).collect();
            for (kind, tolerance) in [(Kind::Double, 1e-12), (Kind::Float, 1e-4)] {
                let diffs = fused_against_operators(&inputs_of(kind, 8, pairs.clone(), 2 * l + 1));
                for (what, diff) in ["value", "x's gradient", "w's gradient"].iter().zip(diffs) {
                    assert!(diff < tolerance, "degree {l}, {kind:?}, {what}: {diff}");
                }
            }
        }
    }

    #[test]
    fn the_fused_kernel_accepts_non_contiguous_inputs_and_names_bad_shapes() {
        let Inputs { x, src, w, bases: b, pairs } = inputs(Kind::Float);
        let wt = w.transpose(0, 1).contiguous().transpose(0, 1); // same values, other strides
        let diff = (fused_contract(&x, &src, &wt, &b, &pairs) - contract_with_operators(&x, &src, &w, &b, &pairs))
            .abs()
            .max()
            .double_value(&[]);
        assert!(diff < 1e-4, "{diff}");
        let message = refused(&|| fused_contract(&x, &src, &w.narrow(1, 0, 5), &b, &pairs));
        assert!(message.contains("tfn_contract: w is [37, 5], expected [37, 36]"), "{message}");
        let message = refused(&|| fused_contract(&x, &(&src + 10), &w, &b, &pairs));
        assert!(message.contains("tfn_contract: src holds nodes outside [0, 11)"), "{message}");
    }

    /// The taps and their gradient are the operators' bit for bit, in f32 and f64, at the
    /// UNet's shapes (kernel 3, stride 1 or 2) and others; bad sizes are named.
    #[test]
    fn the_convolution_taps_and_their_gradient_are_the_operators_bit_for_bit() {
        for kind in [Kind::Float, Kind::Double] {
            for (l, k, stride, padding) in
                [(16, 3, 1, 1), (8, 3, 2, 1), (7, 3, 2, 1), (4, 5, 1, 2), (6, 1, 1, 1), (9, 4, 3, 0)]
            {
                let x = Tensor::randn([5, l, 6], (kind, Device::Cpu)).set_requires_grad(true);
                let upstream = Tensor::randn([5, (l + 2 * padding - k) / stride + 1, 6 * k], (kind, Device::Cpu));
                let run = |f: fn(&Tensor, i64, i64, i64) -> Tensor| {
                    let y = f(&x, k, stride, padding);
                    let g = Tensor::run_backward(&[(&y * &upstream).sum(kind)], &[&x], false, false);
                    (y.detach(), g[0].shallow_clone())
                };
                let ((y, g), (y_ops, g_ops)) = (run(conv_taps), run(conv_taps_with_operators));
                let case = format!("{kind:?}, length {l}, kernel {k}, stride {stride}, padding {padding}");
                assert_eq!(y.size(), y_ops.size(), "{case}");
                assert!(y.equal(&y_ops), "{case}: taps");
                assert!(g.equal(&g_ops), "{case}: gradient {}", (&g - &g_ops).abs().max().double_value(&[]));
            }
        }
        let x = Tensor::randn([2, 2, 3], (Kind::Float, Device::Cpu));
        let message = refused(&|| conv_taps(&x, 5, 1, 1));
        assert!(message.contains("conv_taps: kernel 5, stride 1 and padding 1 do not fit length 2"), "{message}");
    }

    #[test]
    fn the_fused_edge_layer_and_its_backward_equal_the_operators_in_f64() {
        // 5 channels (the kernel for any width), and EquiBot's 16 (`small`) and 32 (`paper`), each compiled apart.
        for c in [5, 16, 32] {
            // Edges laid out as the encoder builds them (components innermost, a permuted view).
            let v = Tensor::randn([2, 3, 7, 4, 3], (Kind::Double, Device::Cpu))
                .permute([0, 1, 4, 2, 3])
                .set_requires_grad(true);
            let w = Tensor::randn([c, 3], (Kind::Double, Device::Cpu)).set_requires_grad(true);
            // Channel 4's directions are zero for every edge: the clamped branch.
            let d = Tensor::randn([c, 3], (Kind::Double, Device::Cpu));
            let _ = d.get(4).zero_();
            let d = d.set_requires_grad(true);
            let upstream = Tensor::randn([2, c, 3, 7], (Kind::Double, Device::Cpu));
            let run = |f: fn(&Tensor, &Tensor, &Tensor) -> Tensor| {
                let y = f(&v, &w, &d);
                let g = Tensor::run_backward(&[(&y * &upstream).sum(Kind::Double)], &[&v, &w, &d], false, false);
                [y.detach(), g[0].shallow_clone(), g[1].shallow_clone(), g[2].shallow_clone()]
            };
            let (fused, operators) = (run(vn_linear_relu_mean), run(vn_linear_relu_mean_with_operators));
            for (what, (a, b)) in
                ["value", "edges' gradient", "W's gradient", "D's gradient"].iter().zip(fused.iter().zip(&operators))
            {
                let diff = (a - b).abs().max().double_value(&[]);
                assert!(diff < 1e-10, "{c} channels, {what}: {diff}");
            }
            // Edges that need no gradient (the encoder's: they come from the data) get none.
            let y = vn_linear_relu_mean(&v.detach(), &w, &d);
            let g = Tensor::run_backward(&[(&y * &upstream).sum(Kind::Double)], &[&w], false, false);
            assert!((&g[0] - &fused[2]).abs().max().double_value(&[]) < 1e-12);
        }
        let (v, w) = (
            Tensor::randn([2, 3, 3, 7, 4], (Kind::Double, Device::Cpu)),
            Tensor::randn([5, 3], (Kind::Double, Device::Cpu)),
        );
        let message = refused(&|| vn_linear_relu_mean(&v, &w, &w.narrow(1, 0, 2)));
        assert!(
            message.contains("vn_linear_relu_mean: the maps must both be [C, 3], got [5, 3] and [5, 2]"),
            "{message}"
        );
    }

    #[test]
    fn the_fused_activation_and_its_backward_equal_the_operators_in_f64() {
        for act in [Act::Relu, Act::Mish] {
            let x = Tensor::randn([3, 3, 5, 7], (Kind::Double, Device::Cpu)) * 3.0;
            // Some directions zero (the clamped branch), some along ±x (a = ±|x|).
            let k = Tensor::randn([3, 3, 5, 7], (Kind::Double, Device::Cpu));
            let _ = k.get(0).narrow(1, 0, 1).zero_();
            let _ = k.get(1).narrow(1, 0, 1).copy_(&x.get(1).narrow(1, 0, 1));
            let _ = k.get(2).narrow(1, 0, 1).copy_(&-x.get(2).narrow(1, 0, 1));
            let (x, k) = (x.set_requires_grad(true), k.set_requires_grad(true));
            let upstream = Tensor::randn([3, 3, 5, 7], (Kind::Double, Device::Cpu));
            let run = |f: &dyn Fn(&Tensor, &Tensor) -> Tensor| {
                let y = f(&x, &k);
                let g = Tensor::run_backward(&[(&y * &upstream).sum(Kind::Double)], &[&x, &k], false, false);
                [y.detach(), g[0].shallow_clone(), g[1].shallow_clone()]
            };
            let fused = run(&|x, k| vn_act_along(x, k, act));
            let operators = run(&|x, k| super::super::vn_ops::act_along(x, k, 1, act));
            for (what, (a, b)) in ["value", "x's gradient", "k's gradient"].iter().zip(fused.iter().zip(&operators)) {
                let diff = (a - b).abs().max().double_value(&[]);
                assert!(diff < 1e-12, "{act:?} {what}: {diff}");
            }
        }
        // Non-contiguous inputs are read as their values; a shape mismatch is named.
        let x = Tensor::randn([2, 4, 3], (Kind::Float, Device::Cpu)).transpose(1, 2);
        let k = Tensor::randn([2, 3, 4], (Kind::Float, Device::Cpu));
        let diff =
            (vn_act_along(&x, &k, Act::Mish) - super::super::vn_ops::act_along(&x, &k, 1, Act::Mish)).abs().max();
        assert!(diff.double_value(&[]) < 1e-6);
        let message = refused(&|| vn_act_along(&x, &k.narrow(2, 0, 2), Act::Relu));
        assert!(message.contains("vn_act_along: the directions must be [2, 3, 4], got [2, 3, 2]"), "{message}");
    }

    /// In f32 the kernel computes Mish's e^a by its own polynomial (so that its loops
    /// vectorise): its value and gradients stay as close to the f64 truth as libtorch's
    /// f32 operators are, on inputs along their directions (`x = a k̂`, so `y = k̂ mish(a)`)
    /// with a in [−3, 10], where e^a matters and `x + k̂ (mish(a) − a)` cancels little,
    /// and on one row past the clamps (a = −120 and 30).
    #[test]
    fn the_fused_mish_in_f32_is_as_exact_as_the_operators() {
        let mut draws = crate::random::TestDraws::new(7);
        let shape = [4, 3, 64, 16];
        let k = draws.randn(&shape);
        let a = draws.rand(&[4, 1, 64, 16]) * 13.0 - 3.0;
        let _ = a.get(3).copy_(&Tensor::from_slice(&[-120.0, 30.0]).repeat([512]).reshape([1, 64, 16]));
        // Inputs that f32 holds exactly, so that the errors are the arithmetic's.
        let exact = |t: Tensor| t.to_kind(Kind::Float).to_kind(Kind::Double);
        let x = exact(super::super::vn_ops::normalize(&k, 1) * a);
        let (k, upstream) = (exact(k), exact(draws.randn(&shape)));
        let run = |f: &dyn Fn(&Tensor, &Tensor) -> Tensor, kind: Kind| {
            let (x, k) = (x.to_kind(kind).set_requires_grad(true), k.to_kind(kind).set_requires_grad(true));
            let y = f(&x, &k);
            let g = Tensor::run_backward(&[(&y * upstream.to_kind(kind)).sum(kind)], &[&x, &k], false, false);
            [y.detach(), g[0].shallow_clone(), g[1].shallow_clone()].map(|t| t.to_kind(Kind::Double))
        };
        let operators = |x: &Tensor, k: &Tensor| super::super::vn_ops::act_along(x, k, 1, Act::Mish);
        let truth = run(&operators, Kind::Double);
        let fused = run(&|x, k| vn_act_along(x, k, Act::Mish), Kind::Float);
        let libtorch = run(&operators, Kind::Float);
        let error = |a: &Tensor, b: &Tensor| ((a - b).abs() / b.abs().clamp_min(1.0)).max().double_value(&[]);
        for (i, what) in ["value", "x's gradient", "k's gradient"].iter().enumerate() {
            let (ours, theirs) = (error(&fused[i], &truth[i]), error(&libtorch[i], &truth[i]));
            assert!(ours <= 2.0 * theirs.max(1e-7), "{what}: {ours:e} against the operators' {theirs:e}");
        }
    }
}
