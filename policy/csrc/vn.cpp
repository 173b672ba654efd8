// EquiBot's edge layer fused into one pass with its backward (see `policy::nets::vn`):
// two bias-free linear maps of each edge's input vectors, the vector-neuron ReLU of the
// one along the other, and the mean over each point's neighbours,
//
//   y[b, c, :, n] = mean_k  x − u · min(x·u, 0),   u = d / max(|d|, 1e-12),
//   x = Σ_i W[c, i] v[b, i, :, n, k],   d = Σ_i D[c, i] v[b, i, :, n, k],
//
// for edges v [B, I, 3, N, K] (any strides) and W, D [C, I]. With libtorch's operators
// the layer materialises x and d, B·2C·3·N·K elements, and makes a dozen passes over
// them forward and twice as many backward; here they live in registers, one edge at a
// time, and the weights' gradients are summed as the edges go by.
#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/csrc/autograd/custom_function.h>
#include "ffi.h"
#include <cmath>
#include <vector>

namespace {

using torch::autograd::AutogradContext;
using torch::autograd::variable_list;

struct Dims {
  int64_t I, C, N, K;
  // v's strides: batch, input channel, component, point, neighbour.
  int64_t sb, si, sm, sn, sk;
};

// Scratch of N elements: on the stack when N is known at compile time (then GCC unrolls
// the loops over it and knows it aliases nothing), else `n` on the heap.
template <typename T, int64_t N>
struct Buf {
  alignas(32) T v[N];
  explicit Buf(int64_t) {}
  T* data() { return v; }
};
template <typename T>
struct Buf<T, 0> {
  std::vector<T> v;
  explicit Buf(int64_t n) : v(n) {}
  T* data() { return v.data(); }
};

// The kernels are written once over the input and output channel counts `IT`, `CT`:
// compiled for the presets' (3 inputs; 16 or 32 channels, EquiBot `small` and `paper`)
// and for any (`IT = CT = 0`: the counts read at run time). At 16 channels a loop of
// run-time length costs more in its set-up than in its two vector iterations.
template <int64_t IT, int64_t CT>
struct Shape {
  int64_t I, C;
  explicit Shape(const Dims& d) : I(IT > 0 ? IT : d.I), C(CT > 0 ? CT : d.C) {}
};

// Edge (n, k) of batch b's inputs into `in` [I, 3].
template <typename T>
__attribute__((always_inline)) inline void load(const T* v, const Dims& d, int64_t I, int64_t b, int64_t n, int64_t k, T* in) {
  const T* e = v + b * d.sb + n * d.sn + k * d.sk;
  for (int64_t i = 0; i < I; ++i)
    for (int m = 0; m < 3; ++m) in[i * 3 + m] = e[i * d.si + m * d.sm];
}

// Every output channel of one edge at once, channels innermost so that the loops run
// in SIMD lanes: features x [3, C], unit directions u [3, C] (u = d · inv with inv =
// rsqrt(max(Σd², 1e-24)), `clamped` [C] when the max took 1e-24), a = x·u [C].
template <typename T, int64_t CT>
struct Channels {
  const int64_t C;
  Buf<T, 3 * CT> x, u;
  Buf<T, CT> inv, along, clamped;
  explicit Channels(int64_t C) : C(C), x(3 * C), u(3 * C), inv(C), along(C), clamped(C) {}

  // `Wt`, `Dt` [I, C]: the maps transposed; `in` [I, 3].
  __attribute__((always_inline)) void compute(const T* Wt, const T* Dt, const T* in, int64_t I) {
    T *X = x.data(), *U = u.data();
    // Each sum in a register from 0 (not stored as 0 and read back: a vector load of
    // two narrower stores stalls).
    for (int m = 0; m < 3; ++m)
      for (int64_t c = 0; c < C; ++c) {
        T xs = 0, us = 0;
        for (int64_t i = 0; i < I; ++i) {
          xs += Wt[i * C + c] * in[i * 3 + m];
          us += Dt[i * C + c] * in[i * 3 + m];
        }
        X[m * C + c] = xs;
        U[m * C + c] = us;
      }
    T *iv = inv.data(), *a = along.data(), *cl = clamped.data();
    for (int64_t c = 0; c < C; ++c) {
      const T s = U[c] * U[c] + U[C + c] * U[C + c] + U[2 * C + c] * U[2 * C + c];
      cl[c] = s < T(1e-24) ? T(1) : T(0);
      iv[c] = T(1) / std::sqrt(s < T(1e-24) ? T(1e-24) : s);
    }
    for (int m = 0; m < 3; ++m)
      for (int64_t c = 0; c < C; ++c) U[m * C + c] *= iv[c];
    for (int64_t c = 0; c < C; ++c) a[c] = X[c] * U[c] + X[C + c] * U[C + c] + X[2 * C + c] * U[2 * C + c];
  }
};

// Batches [b0, b1) of y [B, C, 3, N].
template <typename T, int64_t IT, int64_t CT>
__attribute__((always_inline)) inline void forward_batches(const T* v, const T* Wt, const T* Dt, T* y, int64_t b0, int64_t b1, const Dims& d) {
  const Shape<IT, CT> shape(d);
  const int64_t C = shape.C, I = shape.I;
  const T scale = T(1) / T(d.K);
  Buf<T, 3 * IT> in(I * 3);
  Buf<T, 3 * CT> sum(3 * C);
  Channels<T, CT> e(C);
  for (int64_t b = b0; b < b1; ++b) {
    for (int64_t n = 0; n < d.N; ++n) {
      T* S = sum.data();
      for (int64_t k = 0; k < d.K; ++k) {
        load(v, d, I, b, n, k, in.data());
        e.compute(Wt, Dt, in.data(), I);
        const T *a = e.along.data(), *X = e.x.data(), *U = e.u.data();
        for (int m = 0; m < 3; ++m)
          for (int64_t c = 0; c < C; ++c) {
            const T below = a[c] > T(0) ? T(0) : a[c];
            // The sum from 0 as the first edge's term comes (no memset of the sums).
            S[m * C + c] = (k == 0 ? T(0) : S[m * C + c]) + (X[m * C + c] - below * U[m * C + c]);
          }
      }
      for (int64_t c = 0; c < C; ++c)
        for (int m = 0; m < 3; ++m) y[((b * C + c) * 3 + m) * d.N + n] = S[m * C + c] * scale;
    }
  }
}

// Given g [B, C, 3, N]: per edge and channel, with o = g / K and a = x·u,
//   a > 0:  gx = o, gd = 0;
//   else:   gx = o − (o·u) u,  gd = −inv · P [(o·u) x + a o],  P = I − u uᵀ (I when clamped);
// then gW[c, i] += gx · v_i, gD[c, i] += gd · v_i, and (when `gv` is given, contiguous
// [B, I, 3, N, K]) gv_i += W[c, i] gx + D[c, i] gd. `gWt`, `gDt` are batch b's own
// [I, C] (transposed, as `Wt` and `Dt`).
template <typename T, int64_t IT, int64_t CT>
__attribute__((always_inline)) inline void backward_batches(const T* v, const T* Wt, const T* Dt, const T* g, T* gv, T* gWt, T* gDt, int64_t b0, int64_t b1,
                      const Dims& d) {
  const Shape<IT, CT> shape(d);
  const int64_t C = shape.C, I = shape.I, NK = d.N * d.K;
  const T scale = T(1) / T(d.K);
  Buf<T, 3 * IT> in(I * 3);
  Buf<T, 3 * CT> o_(3 * C), gx_(3 * C), gd_(3 * C);
  Buf<T, CT> ou_(C), wu_(C);
  T *o = o_.data(), *gx = gx_.data(), *gd = gd_.data(), *ou = ou_.data(), *wu = wu_.data();
  Channels<T, CT> e(C);
  for (int64_t b = b0; b < b1; ++b) {
    T *gw = gWt + b * I * C, *gdw = gDt + b * I * C;
    for (int64_t j = 0; j < I * C; ++j) gw[j] = gdw[j] = T(0);
    for (int64_t n = 0; n < d.N; ++n) {
      for (int64_t c = 0; c < C; ++c)
        for (int m = 0; m < 3; ++m) o[m * C + c] = g[((b * C + c) * 3 + m) * d.N + n] * scale;
      for (int64_t k = 0; k < d.K; ++k) {
        load(v, d, I, b, n, k, in.data());
        e.compute(Wt, Dt, in.data(), I);
        const T *a = e.along.data(), *X = e.x.data(), *U = e.u.data(), *iv = e.inv.data(), *cl = e.clamped.data();
        for (int64_t c = 0; c < C; ++c) ou[c] = o[c] * U[c] + o[C + c] * U[C + c] + o[2 * C + c] * U[2 * C + c];
        // w = (o·u) x + a o, and w·u (0 when clamped), summed over m in order. Loops
        // over the channels innermost and both sides of each select computed, so that
        // they vectorise (a branch's loads GCC will not speculate; ivdep: the arrays
        // are distinct).
#pragma GCC ivdep
        for (int64_t c = 0; c < C; ++c) {
          T s = 0;
          for (int m = 0; m < 3; ++m) s += (ou[c] * X[m * C + c] + a[c] * o[m * C + c]) * U[m * C + c];
          wu[c] = cl[c] > T(0) ? T(0) : s;
        }
        for (int m = 0; m < 3; ++m)
#pragma GCC ivdep
          for (int64_t c = 0; c < C; ++c) {
            const int64_t j = m * C + c;
            const bool pos = a[c] > T(0);
            const T w = ou[c] * X[j] + a[c] * o[j];
            const T gx_negative = o[j] - ou[c] * U[j];
            const T gd_negative = -iv[c] * (w - wu[c] * U[j]);
            gx[j] = pos ? o[j] : gx_negative;
            gd[j] = pos ? T(0) : gd_negative;
          }
        // Summed over m in a register (in place in memory, each row's three sums would
        // wait on one another's stores).
        for (int64_t i = 0; i < I; ++i)
#pragma GCC ivdep
          for (int64_t c = 0; c < C; ++c) {
            T sw = gw[i * C + c], sd = gdw[i * C + c];
            for (int m = 0; m < 3; ++m) {
              sw += gx[m * C + c] * in.data()[i * 3 + m];
              sd += gd[m * C + c] * in.data()[i * 3 + m];
            }
            gw[i * C + c] = sw;
            gdw[i * C + c] = sd;
          }
        if (gv)
          for (int64_t i = 0; i < I; ++i)
            for (int m = 0; m < 3; ++m) {
              const T *w = Wt + i * C, *dw = Dt + i * C, *gxm = gx + m * C, *gdm = gd + m * C;
              T s = 0;
              for (int64_t c = 0; c < C; ++c) s += w[c] * gxm[c] + dw[c] * gdm[c];
              gv[((b * I + i) * 3 + m) * NK + n * d.K + k] = s;
            }
      }
    }
  }
}

#define EQUIBENCH_CLONES __attribute__((target_clones("avx2", "default")))

// One entry point per element type, dispatching on the shape to the compiled widths.
template <typename T>
EQUIBENCH_CLONES void forward_any(const T* v, const T* W, const T* D, T* y, int64_t b0, int64_t b1, const Dims& d) {
  if (d.I == 3 && d.C == 16)
    forward_batches<T, 3, 16>(v, W, D, y, b0, b1, d);
  else if (d.I == 3 && d.C == 32)
    forward_batches<T, 3, 32>(v, W, D, y, b0, b1, d);
  else
    forward_batches<T, 0, 0>(v, W, D, y, b0, b1, d);
}
template <typename T>
EQUIBENCH_CLONES void backward_any(const T* v, const T* W, const T* D, const T* g, T* gv, T* gW, T* gD, int64_t b0,
                                   int64_t b1, const Dims& d) {
  if (d.I == 3 && d.C == 16)
    backward_batches<T, 3, 16>(v, W, D, g, gv, gW, gD, b0, b1, d);
  else if (d.I == 3 && d.C == 32)
    backward_batches<T, 3, 32>(v, W, D, g, gv, gW, gD, b0, b1, d);
  else
    backward_batches<T, 0, 0>(v, W, D, g, gv, gW, gD, b0, b1, d);
}

Dims dims_of(const at::Tensor& v, const at::Tensor& W) {
  return Dims{v.size(1), W.size(0), v.size(3), v.size(4), v.stride(0), v.stride(1), v.stride(2), v.stride(3), v.stride(4)};
}

struct VnLinearReluMean : public torch::autograd::Function<VnLinearReluMean> {
  static at::Tensor forward(AutogradContext* ctx, const at::Tensor& v, const at::Tensor& W_in, const at::Tensor& D_in) {
    TORCH_CHECK(v.dim() == 5 && v.size(2) == 3, "vn_linear_relu_mean: edges must be [B, I, 3, N, K], got ", v.sizes());
    TORCH_CHECK(W_in.dim() == 2 && W_in.size(1) == v.size(1) && D_in.sizes() == W_in.sizes(),
                "vn_linear_relu_mean: the maps must both be [C, ", v.size(1), "], got ", W_in.sizes(), " and ",
                D_in.sizes());
    TORCH_CHECK(v.device().is_cpu() && W_in.device().is_cpu() && D_in.device().is_cpu(),
                "vn_linear_relu_mean: CPU tensors only");
    TORCH_CHECK((v.scalar_type() == at::kFloat || v.scalar_type() == at::kDouble) &&
                    W_in.scalar_type() == v.scalar_type() && D_in.scalar_type() == v.scalar_type(),
                "vn_linear_relu_mean: f32 or f64 tensors of one kind only, got ", v.scalar_type(), ", ",
                W_in.scalar_type(), ", ", D_in.scalar_type());
    // The maps transposed, [I, C]: the kernels run over the output channels innermost.
    const at::Tensor W = W_in.t().contiguous(), D = D_in.t().contiguous();
    const Dims d = dims_of(v, W_in);
    at::Tensor y = at::empty({v.size(0), d.C, 3, d.N}, v.options());
    at::parallel_for(0, v.size(0), 1, [&](int64_t b0, int64_t b1) {
      if (v.scalar_type() == at::kFloat)
        forward_any<float>(v.data_ptr<float>(), W.data_ptr<float>(), D.data_ptr<float>(), y.data_ptr<float>(), b0, b1, d);
      else
        forward_any<double>(v.data_ptr<double>(), W.data_ptr<double>(), D.data_ptr<double>(), y.data_ptr<double>(), b0, b1,
                    d);
    });
    ctx->save_for_backward({v, W, D});
    return y;
  }

  // First-order only: the gradients come from a kernel, not from traced operators.
  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    const auto saved = ctx->get_saved_variables();
    const at::Tensor &v = saved[0], &W = saved[1], &D = saved[2];
    const at::Tensor g = grads[0].contiguous();
    const Dims d = dims_of(v, W.t());
    const int64_t B = v.size(0);
    at::Tensor gv = ctx->needs_input_grad(0) ? at::empty({B, d.I, 3, d.N, d.K}, v.options()) : at::Tensor();
    at::Tensor gW = at::empty({B, d.I, d.C}, v.options()), gD = at::empty({B, d.I, d.C}, v.options());
    at::parallel_for(0, B, 1, [&](int64_t b0, int64_t b1) {
      if (v.scalar_type() == at::kFloat)
        backward_any<float>(v.data_ptr<float>(), W.data_ptr<float>(), D.data_ptr<float>(), g.data_ptr<float>(),
                     gv.defined() ? gv.data_ptr<float>() : nullptr, gW.data_ptr<float>(), gD.data_ptr<float>(), b0,
                     b1, d);
      else
        backward_any<double>(v.data_ptr<double>(), W.data_ptr<double>(), D.data_ptr<double>(), g.data_ptr<double>(),
                     gv.defined() ? gv.data_ptr<double>() : nullptr, gW.data_ptr<double>(), gD.data_ptr<double>(),
                     b0, b1, d);
    });
    return {gv, gW.sum(0).t(), gD.sum(0).t()};
  }
};

}  // namespace

// A new tensor, or null with the message in `equibench_last_error` (ffi.h).
extern "C" at::Tensor* equibench_vn_linear_relu_mean(at::Tensor* v, at::Tensor* w, at::Tensor* d) {
  return guarded([&] { return VnLinearReluMean::apply(*v, *w, *d); });
}
