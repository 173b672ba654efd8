// The tensor-field contraction of an SE(3)-Transformer convolution, fused into one
// pass over the edges, with its backward: what `policy::nets::se3t::Conv` computes
// per output degree on a CPU (see `policy/src/nets/fused.rs` for the Rust side).
//
//   y[e, c, a] = sum_k sum_j sum_b  w[e, c, j] x[src[e], c, b] B[e, q, a]
//
// over the input degrees k of the output degree (pairs, in order), their paths j
// and components b; q = (pair's first row) + j m_k + b. Written with libtorch's
// operators the same contraction gathers the inputs onto the edges, stores the
// weighted inputs, concatenates them and calls E tiny matrix products whose backward
// reduces over 1 to 7 elements; here every edge reads its source node's inputs once
// and writes its message once, and nothing edge-sized but the bases and weights is
// kept for backward. At 8 channels (the
// networks') a vector form with the channels in SIMD lanes does it (`forward_lanes`).
#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/csrc/autograd/custom_function.h>
#include "ffi.h"
#include <cstring>
#include <vector>

namespace {

using torch::autograd::AutogradContext;
using torch::autograd::variable_list;

// One pair (input degree k) of an output degree: components m = 2k+1, paths n.
struct Pair {
  int64_t m, n;
};

// Offsets of pair i: its first column of x, row of B and weight column (per channel).
struct Layout {
  std::vector<Pair> pairs;
  int64_t columns = 0, rows = 0, paths = 0;
  explicit Layout(const std::vector<int64_t>& spec) {
    for (size_t i = 0; i + 1 < spec.size(); i += 2) {
      pairs.push_back({spec[i], spec[i + 1]});
      columns += spec[i];
      rows += spec[i] * spec[i + 1];
      paths += spec[i + 1];
    }
  }
};

// The kernels work on one edge at a time with the channels innermost (x, w and g
// are transposed into small buffers first), so that every inner loop runs over the
// C channels with one basis entry broadcast, which the compiler vectorises.

// One edge's block [C, M] → [M, C] (channels innermost), or back when !to_last.
template <bool to_last, typename T>
__attribute__((always_inline)) inline void turn(const T* src, T* dst, int64_t C, int64_t M) {
  for (int64_t c = 0; c < C; ++c)
    for (int64_t b = 0; b < M; ++b) {
      if (to_last)
        dst[b * C + c] = src[c * M + b];
      else
        dst[c * M + b] = src[b * C + c];
    }
}

// One edge's radial weights, pair-major [Σ_i C·n_i] → [Σ_i n_i, C] (or back): each
// pair's block [C, n_i] turns on its own.
template <bool to_last, typename T>
__attribute__((always_inline)) inline void turn_weights(const Layout& lay, const T* src, T* dst, int64_t C) {
  for (const Pair& p : lay.pairs) {
    turn<to_last>(src, dst, C, p.n);
    src += C * p.n;
    dst += C * p.n;
  }
}

// What every kernel reads: node inputs x [N, C, M], each edge's source node src [E],
// radial weights w [E, C·P] (pair-major: pair i's columns c·n_i + j), edge e's at
// w + e·ws, and bases B [E, Q, A], edge e's at basis + e·bs: a view of some columns
// of all of a convolution's weights has ws > C·P, one of the first rows of wider
// bases bs > Q·A, and neither is copied.
template <typename T>
struct Operands {
  const T* x;
  const int64_t* src;
  const T* w;
  int64_t ws;
  const T* basis;
  int64_t bs;
};

// → y [E, C, A].
template <typename T>
__attribute__((always_inline)) inline void forward_kernel(const Layout& lay, const Operands<T>& o, T* y,
                                                          int64_t begin, int64_t end, int64_t C, int64_t A) {
  const int64_t M = lay.columns, P = lay.paths;
  std::vector<T> xt(M * C), wt(P * C), v(C), acc(A * C);
    for (int64_t e = begin; e < end; ++e) {
      const T* be = o.basis + e * o.bs;
      turn<true>(o.x + o.src[e] * C * M, xt.data(), C, M);
      turn_weights<true>(lay, o.w + e * o.ws, wt.data(), C);
      std::fill(acc.begin(), acc.end(), T(0));
      int64_t col = 0, row = 0, path = 0;
      for (const Pair& p : lay.pairs) {
        for (int64_t j = 0; j < p.n; ++j) {
          const T* wj = &wt[(path + j) * C];
          for (int64_t b = 0; b < p.m; ++b) {
            const T* xb = &xt[(col + b) * C];
            const T* br = be + (row + j * p.m + b) * A;
            for (int64_t c = 0; c < C; ++c) v[c] = wj[c] * xb[c];
            for (int64_t a = 0; a < A; ++a) {
              const T s = br[a];
              T* acc_a = &acc[a * C];
              for (int64_t c = 0; c < C; ++c) acc_a[c] += s * v[c];
            }
          }
        }
        col += p.m;
        row += p.n * p.m;
        path += p.n;
      }
      turn<false>(acc.data(), y + e * C * A, C, A);
    }
}

// Given g [E, C, A]: h = B g per row q; per edge gx[e, b] = Σ_j w[j] h[q] (the
// gradient of the gathered inputs, [E, C, M]), gw[j] = Σ_b x[src[e], b] h[q].
template <typename T>
__attribute__((always_inline)) inline void backward_kernel(const Layout& lay, const Operands<T>& o, const T* g, T* gx,
                                                           T* gw, int64_t begin, int64_t end, int64_t C, int64_t A) {
  const int64_t M = lay.columns, P = lay.paths;
  std::vector<T> xt(M * C), wt(P * C), gt(A * C), h(C), gxt(M * C), gwt(P * C);
    for (int64_t e = begin; e < end; ++e) {
      const T* be = o.basis + e * o.bs;
      turn<true>(o.x + o.src[e] * C * M, xt.data(), C, M);
      turn<true>(g + e * C * A, gt.data(), C, A);
      turn_weights<true>(lay, o.w + e * o.ws, wt.data(), C);
      std::fill(gxt.begin(), gxt.end(), T(0));
      std::fill(gwt.begin(), gwt.end(), T(0));
      int64_t col = 0, row = 0, path = 0;
      for (const Pair& p : lay.pairs) {
        for (int64_t j = 0; j < p.n; ++j) {
          const T* wj = &wt[(path + j) * C];
          T* gwj = &gwt[(path + j) * C];
          for (int64_t b = 0; b < p.m; ++b) {
            const T* br = be + (row + j * p.m + b) * A;
            std::fill(h.begin(), h.end(), T(0));
            for (int64_t a = 0; a < A; ++a) {
              const T s = br[a];
              const T* ga = &gt[a * C];
              for (int64_t c = 0; c < C; ++c) h[c] += s * ga[c];
            }
            const T* xb = &xt[(col + b) * C];
            T* gxb = &gxt[(col + b) * C];
            for (int64_t c = 0; c < C; ++c) {
              gxb[c] += wj[c] * h[c];
              gwj[c] += xb[c] * h[c];
            }
          }
        }
        col += p.m;
        row += p.n * p.m;
        path += p.n;
      }
      turn<false>(gxt.data(), gx + e * C * M, C, M);
      turn_weights<false>(lay, gwt.data(), gw + e * C * P, C);
    }
}

// The networks' case, C = 8 channels and A = 2l + 1 ≤ 7 known at compile time: the
// channels of one edge fill one vector (GCC's vector extension: one AVX2 register for
// f32, two for f64) and the A accumulators of the message live in registers, where the
// loops above keep them in memory and every update waits on the one before it.
constexpr int64_t kLanes = 8;
// The most columns (Σ 2k+1) and paths (Σ n) of one output degree up to degree 3.
constexpr int64_t kMaxColumns = 16, kMaxPaths = 16;

// (An attribute on a dependent type is ignored: one typedef per element type.)
typedef float Lanes32 __attribute__((vector_size(kLanes * sizeof(float))));
typedef double Lanes64 __attribute__((vector_size(kLanes * sizeof(double))));
template <typename T>
struct LanesOf;
template <>
struct LanesOf<float> {
  using type = Lanes32;
};
template <>
struct LanesOf<double> {
  using type = Lanes64;
};
template <typename T>
using Lanes = typename LanesOf<T>::type;

// Column b of an edge's block [8, M] (channel-major) as one vector (through an array:
// GCC does not subscript a vector type that depends on a template parameter).
template <typename T>
__attribute__((always_inline)) inline Lanes<T> column(const T* src, int64_t M, int64_t b) {
  T lanes[kLanes];
  for (int64_t c = 0; c < kLanes; ++c) lanes[c] = src[c * M + b];
  Lanes<T> v;
  std::memcpy(&v, lanes, sizeof v);
  return v;
}

// Vector v as column b of an edge's block [8, M].
template <typename T>
__attribute__((always_inline)) inline void set_column(T* dst, int64_t M, int64_t b, const Lanes<T>& v) {
  T lanes[kLanes];
  std::memcpy(lanes, &v, sizeof v);
  for (int64_t c = 0; c < kLanes; ++c) dst[c * M + b] = lanes[c];
}

// One edge's inputs and radial weights as vectors over the channels: xt [M], wt [P].
template <typename T>
__attribute__((always_inline)) inline void lanes_of_edge(const Layout& lay, const T* x, const T* w, Lanes<T>* xt,
                                                         Lanes<T>* wt) {
  for (int64_t b = 0; b < lay.columns; ++b) xt[b] = column(x, lay.columns, b);
  int64_t path = 0;
  for (const Pair& p : lay.pairs) {
    for (int64_t j = 0; j < p.n; ++j) wt[path + j] = column(w, p.n, j);
    w += kLanes * p.n;
    path += p.n;
  }
}

template <typename T, int64_t A>
__attribute__((always_inline)) inline void forward_lanes(const Layout& lay, const Operands<T>& o, T* y, int64_t begin,
                                                         int64_t end) {
  const int64_t M = lay.columns;
  Lanes<T> xt[kMaxColumns], wt[kMaxPaths];
  for (int64_t e = begin; e < end; ++e) {
    const T* br = o.basis + e * o.bs;
    lanes_of_edge(lay, o.x + o.src[e] * kLanes * M, o.w + e * o.ws, xt, wt);
    Lanes<T> acc[A] = {};
    int64_t col = 0, path = 0;
    for (const Pair& p : lay.pairs) {
      for (int64_t j = 0; j < p.n; ++j)
        for (int64_t b = 0; b < p.m; ++b, br += A) {
          const Lanes<T> v = wt[path + j] * xt[col + b];
          for (int64_t a = 0; a < A; ++a) acc[a] += br[a] * v;
        }
      col += p.m;
      path += p.n;
    }
    for (int64_t a = 0; a < A; ++a) set_column(y + e * kLanes * A, A, a, acc[a]);
  }
}

template <typename T, int64_t A>
__attribute__((always_inline)) inline void backward_lanes(const Layout& lay, const Operands<T>& o, const T* g, T* gx,
                                                          T* gw, int64_t begin, int64_t end) {
  const int64_t M = lay.columns, P = lay.paths;
  Lanes<T> xt[kMaxColumns], wt[kMaxPaths], gxt[kMaxColumns], gt[A];
  for (int64_t e = begin; e < end; ++e) {
    const T* br = o.basis + e * o.bs;
    lanes_of_edge(lay, o.x + o.src[e] * kLanes * M, o.w + e * o.ws, xt, wt);
    for (int64_t a = 0; a < A; ++a) gt[a] = column(g + e * kLanes * A, A, a);
    for (int64_t b = 0; b < M; ++b) gxt[b] = Lanes<T>{};
    T* gwe = gw + e * kLanes * P;
    int64_t col = 0, path = 0;
    for (const Pair& p : lay.pairs) {
      for (int64_t j = 0; j < p.n; ++j) {
        Lanes<T> gwj = {};
        for (int64_t b = 0; b < p.m; ++b, br += A) {
          Lanes<T> h = br[0] * gt[0];
          for (int64_t a = 1; a < A; ++a) h += br[a] * gt[a];
          gxt[col + b] += wt[path + j] * h;
          gwj += xt[col + b] * h;
        }
        set_column(gwe, p.n, j, gwj);
      }
      gwe += kLanes * p.n;
      col += p.m;
      path += p.n;
    }
    for (int64_t b = 0; b < M; ++b) set_column(gx + e * kLanes * M, M, b, gxt[b]);
  }
}

// Whether the vector kernels take a contraction: 8 channels, degrees up to 3.
bool lanes_fit(const Layout& lay, int64_t C, int64_t A) {
  return C == kLanes && lay.columns <= kMaxColumns && lay.paths <= kMaxPaths && A <= 7 && A % 2 == 1;
}

// The kernels on edges [begin, end): the vector ones where they fit, else the loops.
template <typename T>
__attribute__((always_inline)) inline void forward_any(const Layout& l, const Operands<T>& o, T* y, int64_t begin,
                                                       int64_t end, int64_t c, int64_t a) {
  if (!lanes_fit(l, c, a)) return forward_kernel<T>(l, o, y, begin, end, c, a);
  switch (a) {
    case 1: return forward_lanes<T, 1>(l, o, y, begin, end);
    case 3: return forward_lanes<T, 3>(l, o, y, begin, end);
    case 5: return forward_lanes<T, 5>(l, o, y, begin, end);
    default: return forward_lanes<T, 7>(l, o, y, begin, end);
  }
}

template <typename T>
__attribute__((always_inline)) inline void backward_any(const Layout& l, const Operands<T>& o, const T* g, T* gx,
                                                        T* gw, int64_t begin, int64_t end, int64_t c, int64_t a) {
  if (!lanes_fit(l, c, a)) return backward_kernel<T>(l, o, g, gx, gw, begin, end, c, a);
  switch (a) {
    case 1: return backward_lanes<T, 1>(l, o, g, gx, gw, begin, end);
    case 3: return backward_lanes<T, 3>(l, o, g, gx, gw, begin, end);
    case 5: return backward_lanes<T, 5>(l, o, g, gx, gw, begin, end);
    default: return backward_lanes<T, 7>(l, o, g, gx, gw, begin, end);
  }
}

// Edges [begin, end) of each kernel, built for AVX2 and the baseline (a lambda
// handed to at::parallel_for would be compiled for the baseline only, so the
// parallel loop calls these).
#define EQUIBENCH_CLONES __attribute__((target_clones("avx2", "default")))

EQUIBENCH_CLONES void forward_f32(const Layout& l, const Operands<float>& o, float* y, int64_t begin, int64_t end,
                                  int64_t c, int64_t a) {
  forward_any<float>(l, o, y, begin, end, c, a);
}
EQUIBENCH_CLONES void forward_f64(const Layout& l, const Operands<double>& o, double* y, int64_t begin, int64_t end,
                                  int64_t c, int64_t a) {
  forward_any<double>(l, o, y, begin, end, c, a);
}
EQUIBENCH_CLONES void backward_f32(const Layout& l, const Operands<float>& o, const float* g, float* gx, float* gw,
                                   int64_t begin, int64_t end, int64_t c, int64_t a) {
  backward_any<float>(l, o, g, gx, gw, begin, end, c, a);
}
EQUIBENCH_CLONES void backward_f64(const Layout& l, const Operands<double>& o, const double* g, double* gx,
                                   double* gw, int64_t begin, int64_t end, int64_t c, int64_t a) {
  backward_any<double>(l, o, g, gx, gw, begin, end, c, a);
}

// Runs `range(begin, end)` over the edges, in parallel where libtorch has threads.
template <typename F>
void over_edges(int64_t edges, const F& range) {
  at::parallel_for(0, edges, 256, [&](int64_t begin, int64_t end) { range(begin, end); });
}

void check(const Layout& lay, const at::Tensor& x, const at::Tensor& src, const at::Tensor& w,
           const at::Tensor& basis) {
  TORCH_CHECK(x.dim() == 3 && src.dim() == 1 && w.dim() == 2 && basis.dim() == 3,
              "tfn_contract: x [N, C, M], src [E], w [E, C·P], bases [E, Q, A]");
  const int64_t E = src.size(0), C = x.size(1);
  TORCH_CHECK(x.size(2) == lay.columns, "tfn_contract: x has ", x.size(2), " columns, the pairs ", lay.columns);
  TORCH_CHECK(w.size(0) == E && w.size(1) == C * lay.paths, "tfn_contract: w is ", w.sizes(), ", expected [", E, ", ",
              C * lay.paths, "]");
  TORCH_CHECK(basis.size(0) == E && basis.size(1) == lay.rows, "tfn_contract: bases are ", basis.sizes(),
              ", expected [", E, ", ", lay.rows, ", A]");
  TORCH_CHECK(x.device().is_cpu() && src.device().is_cpu() && w.device().is_cpu() && basis.device().is_cpu(),
              "tfn_contract: CPU tensors only");
  TORCH_CHECK(src.scalar_type() == at::kLong, "tfn_contract: src must be int64, got ", src.scalar_type());
  TORCH_CHECK(x.scalar_type() == w.scalar_type() && x.scalar_type() == basis.scalar_type(),
              "tfn_contract: x, w and bases differ in dtype");
  TORCH_CHECK(x.scalar_type() == at::kFloat || x.scalar_type() == at::kDouble,
              "tfn_contract: f32 or f64 tensors only, got ", x.scalar_type());
  if (E > 0 && x.size(0) > 0) {
    const auto [lo, hi] = at::aminmax(src);
    TORCH_CHECK(lo.item<int64_t>() >= 0 && hi.item<int64_t>() < x.size(0), "tfn_contract: src holds nodes outside [0, ",
                x.size(0), ")");
  } else {
    TORCH_CHECK(E == 0, "tfn_contract: edges but no nodes");
  }
}

// Weights [E, C·P] or bases [E, Q, A] whose edges may be strided (a view of some
// columns or of the first rows of a wider tensor) but each edge's numbers contiguous,
// as the kernels read them; a copy otherwise.
at::Tensor edges_strided(const at::Tensor& t) {
  const int64_t inner = t.dim() == 3 ? t.size(1) * t.size(2) : t.size(1);
  const bool rows = t.dim() == 2 || t.stride(1) == t.size(2) || t.size(1) == 1;
  if (t.stride(t.dim() - 1) == 1 && rows && t.stride(0) >= inner) return t;
  return t.contiguous();
}

template <typename T>
Operands<T> operands(const at::Tensor& x, const at::Tensor& src, const at::Tensor& w, const at::Tensor& basis) {
  return {x.data_ptr<T>(), src.data_ptr<int64_t>(), w.data_ptr<T>(), w.stride(0), basis.data_ptr<T>(), basis.stride(0)};
}

struct TfnContract : public torch::autograd::Function<TfnContract> {
  static at::Tensor forward(AutogradContext* ctx, const at::Tensor& x_in, const at::Tensor& src_in,
                            const at::Tensor& w_in, const at::Tensor& basis_in, std::vector<int64_t> spec) {
    const Layout lay(spec);
    check(lay, x_in, src_in, w_in, basis_in);
    const at::Tensor x = x_in.contiguous(), src = src_in.contiguous(), w = edges_strided(w_in),
                     basis = edges_strided(basis_in);
    const int64_t E = src.size(0), C = x.size(1), A = basis.size(2);
    at::Tensor y = at::empty({E, C, A}, x.options());
    over_edges(E, [&](int64_t begin, int64_t end) {
      if (x.scalar_type() == at::kFloat)
        forward_f32(lay, operands<float>(x, src, w, basis), y.data_ptr<float>(), begin, end, C, A);
      else
        forward_f64(lay, operands<double>(x, src, w, basis), y.data_ptr<double>(), begin, end, C, A);
    });
    ctx->save_for_backward({x, src, w, basis});
    ctx->saved_data["spec"] = spec;
    return y;
  }

  // First-order only: the gradients come from a kernel, not from traced operators.
  // The inputs' gradient is computed per edge, then summed onto the source nodes.
  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    const auto saved = ctx->get_saved_variables();
    const at::Tensor &x = saved[0], &src = saved[1], &w = saved[2], &basis = saved[3];
    const Layout lay(ctx->saved_data["spec"].toIntVector());
    const at::Tensor g = grads[0].contiguous();
    const int64_t E = src.size(0), C = x.size(1), A = basis.size(2);
    at::Tensor gx_edges = at::empty({E, C, lay.columns}, x.options()), gw = at::empty({E, C * lay.paths}, w.options());
    over_edges(E, [&](int64_t begin, int64_t end) {
      if (x.scalar_type() == at::kFloat)
        backward_f32(lay, operands<float>(x, src, w, basis), g.data_ptr<float>(), gx_edges.data_ptr<float>(),
                     gw.data_ptr<float>(), begin, end, C, A);
      else
        backward_f64(lay, operands<double>(x, src, w, basis), g.data_ptr<double>(), gx_edges.data_ptr<double>(),
                     gw.data_ptr<double>(), begin, end, C, A);
    });
    at::Tensor gx = at::zeros_like(x).index_add_(0, src, gx_edges);
    return {gx, at::Tensor(), gw, at::Tensor(), at::Tensor()};
  }
};

}  // namespace

// A new tensor, or null with the message in `equibench_last_error` (ffi.h).
extern "C" at::Tensor* equibench_tfn_contract(at::Tensor* x, at::Tensor* src, at::Tensor* w, at::Tensor* basis,
                                              const int64_t* spec, int64_t spec_len) {
  return guarded(
      [&] { return TfnContract::apply(*x, *src, *w, *basis, std::vector<int64_t>(spec, spec + spec_len)); });
}
