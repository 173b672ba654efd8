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

// Edge (n, k) of batch b's inputs into `in` [I, 3].
template <typename T>
__attribute__((always_inline)) inline void load(const T* v, const Dims& d, int64_t b, int64_t n, int64_t k, T* in) {
  const T* e = v + b * d.sb + n * d.sn + k * d.sk;
  for (int64_t i = 0; i < d.I; ++i)
    for (int m = 0; m < 3; ++m) in[i * 3 + m] = e[i * d.si + m * d.sm];
}

// Every output channel of one edge at once, channels innermost so that the loops run
// in SIMD lanes: features x [3, C], unit directions u [3, C] (u = d · inv with inv =
// rsqrt(max(Σd², 1e-24)), `clamped` [C] when the max took 1e-24), a = x·u [C].
template <typename T>
struct Channels {
  int64_t C;
  std::vector<T> x, u, inv, along, clamped;
  explicit Channels(int64_t C) : C(C), x(3 * C), u(3 * C), inv(C), along(C), clamped(C) {}

  // `Wt`, `Dt` [I, C]: the maps transposed; `in` [I, 3].
  __attribute__((always_inline)) void compute(const T* Wt, const T* Dt, const T* in, int64_t I) {
    T *X = x.data(), *U = u.data();
    for (int m = 0; m < 3; ++m) {
      T *xm = X + m * C, *um = U + m * C;
      for (int64_t c = 0; c < C; ++c) xm[c] = um[c] = 0;
      for (int64_t i = 0; i < I; ++i) {
        const T e = in[i * 3 + m];
        const T *w = Wt + i * C, *dw = Dt + i * C;
        for (int64_t c = 0; c < C; ++c) {
          xm[c] += w[c] * e;
          um[c] += dw[c] * e;
        }
      }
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
template <typename T>
__attribute__((always_inline)) inline void forward_batches(const T* v, const T* Wt, const T* Dt, T* y, int64_t b0, int64_t b1, const Dims& d) {
  const int64_t C = d.C;
  const T scale = T(1) / T(d.K);
  std::vector<T> in(d.I * 3), sum(3 * C);
  Channels<T> e(C);
  for (int64_t b = b0; b < b1; ++b) {
    for (int64_t n = 0; n < d.N; ++n) {
      std::fill(sum.begin(), sum.end(), T(0));
      for (int64_t k = 0; k < d.K; ++k) {
        load(v, d, b, n, k, in.data());
        e.compute(Wt, Dt, in.data(), d.I);
        const T *a = e.along.data(), *X = e.x.data(), *U = e.u.data();
        for (int m = 0; m < 3; ++m)
          for (int64_t c = 0; c < C; ++c) {
            const T below = a[c] > T(0) ? T(0) : a[c];
            sum[m * C + c] += X[m * C + c] - below * U[m * C + c];
          }
      }
      for (int64_t c = 0; c < C; ++c)
        for (int m = 0; m < 3; ++m) y[((b * C + c) * 3 + m) * d.N + n] = sum[m * C + c] * scale;
    }
  }
}

// Given g [B, C, 3, N]: per edge and channel, with o = g / K and a = x·u,
//   a > 0:  gx = o, gd = 0;
//   else:   gx = o − (o·u) u,  gd = −inv · P [(o·u) x + a o],  P = I − u uᵀ (I when clamped);
// then gW[c, i] += gx · v_i, gD[c, i] += gd · v_i, and (when `gv` is given, contiguous
// [B, I, 3, N, K]) gv_i += W[c, i] gx + D[c, i] gd. `gWt`, `gDt` are batch b's own
// [I, C] (transposed, as `Wt` and `Dt`).
template <typename T>
__attribute__((always_inline)) inline void backward_batches(const T* v, const T* Wt, const T* Dt, const T* g, T* gv, T* gWt, T* gDt, int64_t b0, int64_t b1,
                      const Dims& d) {
  const int64_t C = d.C, I = d.I, NK = d.N * d.K;
  const T scale = T(1) / T(d.K);
  std::vector<T> in(I * 3), o(3 * C), gx(3 * C), gd(3 * C), ou(C), wu(C);
  Channels<T> e(C);
  for (int64_t b = b0; b < b1; ++b) {
    T *gw = gWt + b * I * C, *gdw = gDt + b * I * C;
    std::fill(gw, gw + I * C, T(0));
    std::fill(gdw, gdw + I * C, T(0));
    for (int64_t n = 0; n < d.N; ++n) {
      for (int64_t c = 0; c < C; ++c)
        for (int m = 0; m < 3; ++m) o[m * C + c] = g[((b * C + c) * 3 + m) * d.N + n] * scale;
      for (int64_t k = 0; k < d.K; ++k) {
        load(v, d, b, n, k, in.data());
        e.compute(Wt, Dt, in.data(), I);
        const T *a = e.along.data(), *X = e.x.data(), *U = e.u.data(), *iv = e.inv.data(), *cl = e.clamped.data();
        for (int64_t c = 0; c < C; ++c) ou[c] = o[c] * U[c] + o[C + c] * U[C + c] + o[2 * C + c] * U[2 * C + c];
        // w = (o·u) x + a o, and w·u (0 when clamped), summed over m in order. Loops
        // over the channels innermost and both sides of each select computed, so that
        // they vectorise (a branch's loads GCC will not speculate; ivdep: the arrays
        // are distinct).
        std::fill(wu.begin(), wu.end(), T(0));
        for (int m = 0; m < 3; ++m)
#pragma GCC ivdep
          for (int64_t c = 0; c < C; ++c) wu[c] += (ou[c] * X[m * C + c] + a[c] * o[m * C + c]) * U[m * C + c];
#pragma GCC ivdep
        for (int64_t c = 0; c < C; ++c) wu[c] = cl[c] > T(0) ? T(0) : wu[c];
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
        for (int64_t i = 0; i < I; ++i)
          for (int m = 0; m < 3; ++m) {
            const T e_im = in[i * 3 + m];
            T *gwi = gw + i * C, *gdi = gdw + i * C;
            const T *gxm = gx.data() + m * C, *gdm = gd.data() + m * C;
            for (int64_t c = 0; c < C; ++c) {
              gwi[c] += gxm[c] * e_im;
              gdi[c] += gdm[c] * e_im;
            }
          }
        if (gv)
          for (int64_t i = 0; i < I; ++i)
            for (int m = 0; m < 3; ++m) {
              const T *w = Wt + i * C, *dw = Dt + i * C, *gxm = gx.data() + m * C, *gdm = gd.data() + m * C;
              T s = 0;
              for (int64_t c = 0; c < C; ++c) s += w[c] * gxm[c] + dw[c] * gdm[c];
              gv[((b * I + i) * 3 + m) * NK + n * d.K + k] = s;
            }
      }
    }
  }
}

#define EQUIBENCH_CLONES __attribute__((target_clones("avx2", "default")))

EQUIBENCH_CLONES void forward_f32(const float* v, const float* W, const float* D, float* y, int64_t b0, int64_t b1,
                                  const Dims& d) {
  forward_batches<float>(v, W, D, y, b0, b1, d);
}
EQUIBENCH_CLONES void forward_f64(const double* v, const double* W, const double* D, double* y, int64_t b0,
                                  int64_t b1, const Dims& d) {
  forward_batches<double>(v, W, D, y, b0, b1, d);
}
EQUIBENCH_CLONES void backward_f32(const float* v, const float* W, const float* D, const float* g, float* gv,
                                   float* gW, float* gD, int64_t b0, int64_t b1, const Dims& d) {
  backward_batches<float>(v, W, D, g, gv, gW, gD, b0, b1, d);
}
EQUIBENCH_CLONES void backward_f64(const double* v, const double* W, const double* D, const double* g, double* gv,
                                   double* gW, double* gD, int64_t b0, int64_t b1, const Dims& d) {
  backward_batches<double>(v, W, D, g, gv, gW, gD, b0, b1, d);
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
        forward_f32(v.data_ptr<float>(), W.data_ptr<float>(), D.data_ptr<float>(), y.data_ptr<float>(), b0, b1, d);
      else
        forward_f64(v.data_ptr<double>(), W.data_ptr<double>(), D.data_ptr<double>(), y.data_ptr<double>(), b0, b1,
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
        backward_f32(v.data_ptr<float>(), W.data_ptr<float>(), D.data_ptr<float>(), g.data_ptr<float>(),
                     gv.defined() ? gv.data_ptr<float>() : nullptr, gW.data_ptr<float>(), gD.data_ptr<float>(), b0,
                     b1, d);
      else
        backward_f64(v.data_ptr<double>(), W.data_ptr<double>(), D.data_ptr<double>(), g.data_ptr<double>(),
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
