// The vector-neuron activation along learned directions (`policy::nets::vn::act_along`),
// forward and backward each in one pass: per vector x and direction k (3 components,
// M elements apart),
//
//   y = x + k · h(a) / |k|,   a = x·k / |k|,   |k| = sqrt(max(k·k, 1e-24)),
//   h(a) = act(a) − a  (act: ReLU or Mish),
//
// for x, k [R, 3, M]. With libtorch's operators the layer makes about twelve passes
// over tensors of x's size forward and twice as many backward, and keeps their
// intermediates; here it reads x and k (and the upstream gradient) once, keeping x
// and k only.
#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/csrc/autograd/custom_function.h>
#include "ffi.h"
#include "mish.h"
#include <cmath>
#include <cstring>

namespace {

using torch::autograd::AutogradContext;
using torch::autograd::variable_list;
using equibench_mish::mish_of;

// h(a) = act(a) − a and h'(a), ReLU's derivative 0 at 0 as libtorch's (Mish: mish.h).
template <typename T, bool Mish>
__attribute__((always_inline)) inline void h_of(T a, T& h, T& dh) {
  if (Mish) {
    T m, dm;
    mish_of(a, m, dm);
    h = m - a;
    dh = dm - T(1);
  } else {
    h = a > T(0) ? T(0) : -a;
    dh = a > T(0) ? T(0) : T(-1);
  }
}

// Rows [r0, r1) of y.
template <typename T, bool Mish>
__attribute__((always_inline)) inline void forward_rows(const T* x, const T* k, T* y, int64_t r0, int64_t r1, int64_t M) {
  for (int64_t r = r0; r < r1; ++r) {
    const int64_t o = r * 3 * M;
    const T *x0 = x + o, *x1 = x0 + M, *x2 = x1 + M, *k0 = k + o, *k1 = k0 + M, *k2 = k1 + M;
    T *y0 = y + o, *y1 = y0 + M, *y2 = y1 + M;
    // The components never alias; without this GCC gives up on checking the nine (in
    // backward fifteen) pointers at run time and leaves the loop scalar.
#pragma GCC ivdep
    for (int64_t m = 0; m < M; ++m) {
      const T s = k0[m] * k0[m] + k1[m] * k1[m] + k2[m] * k2[m];
      const T inv = T(1) / std::sqrt(s < T(1e-24) ? T(1e-24) : s);
      const T a = (x0[m] * k0[m] + x1[m] * k1[m] + x2[m] * k2[m]) * inv;
      T h, dh;
      h_of<T, Mish>(a, h, dh);
      const T q = h * inv;
      y0[m] = x0[m] + q * k0[m];
      y1[m] = x1[m] + q * k1[m];
      y2[m] = x2[m] + q * k2[m];
    }
  }
}

// With G = g·k and q = h(a) / |k|:
//   gx = g + c1 k,   gk = q g + c1 x + c2 k,
//   c1 = G h'(a) / |k|²,   c2 = −G (h'(a) a + h(a)) / |k|³  (0 where the max took 1e-24).
template <typename T, bool Mish>
__attribute__((always_inline)) inline void backward_rows(const T* x, const T* k, const T* g, T* gx, T* gk, int64_t r0,
                                                         int64_t r1, int64_t M) {
  for (int64_t r = r0; r < r1; ++r) {
    const int64_t o = r * 3 * M;
    const T *x0 = x + o, *x1 = x0 + M, *x2 = x1 + M, *k0 = k + o, *k1 = k0 + M, *k2 = k1 + M;
    const T *g0 = g + o, *g1 = g0 + M, *g2 = g1 + M;
    T *gx0 = gx + o, *gx1 = gx0 + M, *gx2 = gx1 + M, *gk0 = gk + o, *gk1 = gk0 + M, *gk2 = gk1 + M;
    // As forward's: no aliasing, so that the loop vectorises.
#pragma GCC ivdep
    for (int64_t m = 0; m < M; ++m) {
      const T s = k0[m] * k0[m] + k1[m] * k1[m] + k2[m] * k2[m];
      const bool clamped = s < T(1e-24);
      const T inv = T(1) / std::sqrt(clamped ? T(1e-24) : s);
      const T a = (x0[m] * k0[m] + x1[m] * k1[m] + x2[m] * k2[m]) * inv;
      T h, dh;
      h_of<T, Mish>(a, h, dh);
      const T q = h * inv;
      const T G = g0[m] * k0[m] + g1[m] * k1[m] + g2[m] * k2[m];
      const T c1 = G * dh * inv * inv;
      const T c2 = clamped ? T(0) : -G * (dh * a + h) * inv * inv * inv;
      gx0[m] = g0[m] + c1 * k0[m];
      gx1[m] = g1[m] + c1 * k1[m];
      gx2[m] = g2[m] + c1 * k2[m];
      gk0[m] = q * g0[m] + c1 * x0[m] + c2 * k0[m];
      gk1[m] = q * g1[m] + c1 * x1[m] + c2 * k1[m];
      gk2[m] = q * g2[m] + c1 * x2[m] + c2 * k2[m];
    }
  }
}

#define EQUIBENCH_CLONES __attribute__((target_clones("avx2", "default")))

template <typename T>
__attribute__((always_inline)) inline void forward_any(const T* x, const T* k, T* y, int64_t r0, int64_t r1, int64_t M,
                                                       bool mish) {
  if (mish)
    forward_rows<T, true>(x, k, y, r0, r1, M);
  else
    forward_rows<T, false>(x, k, y, r0, r1, M);
}

template <typename T>
__attribute__((always_inline)) inline void backward_any(const T* x, const T* k, const T* g, T* gx, T* gk, int64_t r0,
                                                        int64_t r1, int64_t M, bool mish) {
  if (mish)
    backward_rows<T, true>(x, k, g, gx, gk, r0, r1, M);
  else
    backward_rows<T, false>(x, k, g, gx, gk, r0, r1, M);
}

EQUIBENCH_CLONES void forward_f32(const float* x, const float* k, float* y, int64_t r0, int64_t r1, int64_t M,
                                  bool mish) {
  forward_any<float>(x, k, y, r0, r1, M, mish);
}
EQUIBENCH_CLONES void forward_f64(const double* x, const double* k, double* y, int64_t r0, int64_t r1, int64_t M,
                                  bool mish) {
  forward_any<double>(x, k, y, r0, r1, M, mish);
}
EQUIBENCH_CLONES void backward_f32(const float* x, const float* k, const float* g, float* gx, float* gk, int64_t r0,
                                   int64_t r1, int64_t M, bool mish) {
  backward_any<float>(x, k, g, gx, gk, r0, r1, M, mish);
}
EQUIBENCH_CLONES void backward_f64(const double* x, const double* k, const double* g, double* gx, double* gk,
                                   int64_t r0, int64_t r1, int64_t M, bool mish) {
  backward_any<double>(x, k, g, gx, gk, r0, r1, M, mish);
}

// Rows and the elements between a vector's components, for x [R, 3, …].
std::pair<int64_t, int64_t> rows_of(const at::Tensor& x) {
  const int64_t R = x.size(0);
  return {R, R == 0 ? 0 : x.numel() / (3 * R)};
}

struct VnActAlong : public torch::autograd::Function<VnActAlong> {
  static at::Tensor forward(AutogradContext* ctx, const at::Tensor& x_in, const at::Tensor& k_in, bool mish) {
    TORCH_CHECK(x_in.dim() >= 2 && x_in.size(1) == 3, "vn_act_along: vectors must be [R, 3, …], got ",
                x_in.sizes());
    TORCH_CHECK(k_in.sizes() == x_in.sizes(), "vn_act_along: the directions must be ", x_in.sizes(), ", got ",
                k_in.sizes());
    TORCH_CHECK(x_in.device().is_cpu() && k_in.device().is_cpu(), "vn_act_along: CPU tensors only");
    TORCH_CHECK((x_in.scalar_type() == at::kFloat || x_in.scalar_type() == at::kDouble) &&
                    k_in.scalar_type() == x_in.scalar_type(),
                "vn_act_along: f32 or f64 tensors of one kind only, got ", x_in.scalar_type(), " and ",
                k_in.scalar_type());
    const at::Tensor x = x_in.contiguous(), k = k_in.contiguous();
    const auto [R, M] = rows_of(x);
    at::Tensor y = at::empty_like(x);
    at::parallel_for(0, R, 1, [&](int64_t r0, int64_t r1) {
      if (x.scalar_type() == at::kFloat)
        forward_f32(x.data_ptr<float>(), k.data_ptr<float>(), y.data_ptr<float>(), r0, r1, M, mish);
      else
        forward_f64(x.data_ptr<double>(), k.data_ptr<double>(), y.data_ptr<double>(), r0, r1, M, mish);
    });
    ctx->save_for_backward({x, k});
    ctx->saved_data["mish"] = mish;
    return y;
  }

  // First-order only: the gradients come from a kernel, not from traced operators.
  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    const auto saved = ctx->get_saved_variables();
    const at::Tensor &x = saved[0], &k = saved[1];
    const bool mish = ctx->saved_data["mish"].toBool();
    const at::Tensor g = grads[0].contiguous();
    const auto [R, M] = rows_of(x);
    at::Tensor gx = at::empty_like(x), gk = at::empty_like(k);
    at::parallel_for(0, R, 1, [&](int64_t r0, int64_t r1) {
      if (x.scalar_type() == at::kFloat)
        backward_f32(x.data_ptr<float>(), k.data_ptr<float>(), g.data_ptr<float>(), gx.data_ptr<float>(),
                            gk.data_ptr<float>(), r0, r1, M, mish);
      else
        backward_f64(x.data_ptr<double>(), k.data_ptr<double>(), g.data_ptr<double>(),
                             gx.data_ptr<double>(), gk.data_ptr<double>(), r0, r1, M, mish);
    });
    return {gx, gk, at::Tensor()};
  }
};

}  // namespace

// A new tensor, or null with the message in `equibench_last_error` (ffi.h).
extern "C" at::Tensor* equibench_vn_act_along(at::Tensor* x, at::Tensor* k, int64_t mish) {
  return guarded([&] { return VnActAlong::apply(*x, *k, mish != 0); });
}
