// GroupNorm followed by Mish, the conv block of Diffusion Policy's UNet
// (`policy::nets::unet`), forward and backward each in one call: for x [B, C, L] in G
// groups of C/G channels,
//
//   y = mish((x − mean) rstd γ_c + β_c),   mean, rstd over each (sample, group),
//
// whose elements lie next to each other in x. At DP3's `small` sizes (B = 32, C/G·L of
// 64 to 128 elements a group) libtorch's two operators each way cost more in calls and
// in Mish's three transcendental functions than in arithmetic. Forward keeps x, mean
// and rstd; backward recomputes the normalised input. The moments are two passes
// (`lane_sum`), Mish the closed form of mish.h; the results equal the operators' to
// rounding (the tests: values and gradients in f64 to 1e-10).
#include <ATen/ATen.h>
#include <torch/csrc/autograd/custom_function.h>
#include "ffi.h"
#include "lane_sum.h"
#include "mish.h"
#include <cmath>

namespace {

using equibench_lanes::lane_sum;
using equibench_mish::mish_of;
using torch::autograd::AutogradContext;
using torch::autograd::variable_list;

#define EQUIBENCH_CLONES __attribute__((target_clones("avx2", "default")))

// Groups [0, BG) of x: Cg channels of L elements each; channel of group q's k-th: (q mod
// G)·Cg + k.
template <typename T>
__attribute__((always_inline)) inline void forward_groups(const T* x, const T* g, const T* b, T* y, T* mean, T* rstd,
                                                          int64_t BG, int64_t G, int64_t Cg, int64_t L, double eps) {
  const int64_t M = Cg * L;
  for (int64_t q = 0; q < BG; ++q) {
    const T* xq = x + q * M;
    T* yq = y + q * M;
    const T m = lane_sum<T>(M, [&](int64_t i) { return xq[i]; }) / T(M);
    const T v = lane_sum<T>(M, [&](int64_t i) { return (xq[i] - m) * (xq[i] - m); }) / T(M);
    const T s = T(1) / std::sqrt(v + T(eps));
    mean[q] = m, rstd[q] = s;
    const int64_t c0 = (q % G) * Cg;
    for (int64_t k = 0; k < Cg; ++k) {
      const T gc = g[c0 + k], bc = b[c0 + k];
      const T* xr = xq + k * L;
      T* yr = yq + k * L;
      for (int64_t l = 0; l < L; ++l) {
        T out, d;
        mish_of((xr[l] - m) * s * gc + bc, out, d);
        yr[l] = out;
      }
    }
  }
}

// du = dy mish'(z) into dx's place, then per group
// dx = rstd (u − mean(u) − x̂ mean(u x̂)), u = du γ_c; dγ_c += Σ du x̂, dβ_c += Σ du.
template <typename T>
__attribute__((always_inline)) inline void backward_groups(const T* x, const T* g, const T* b, const T* mean,
                                                           const T* rstd, const T* dy, T* dx, T* dg, T* db,
                                                           int64_t BG, int64_t G, int64_t Cg, int64_t L) {
  const int64_t M = Cg * L;
  for (int64_t q = 0; q < BG; ++q) {
    const T *xq = x + q * M, *dyq = dy + q * M;
    T* dxq = dx + q * M;
    const T m = mean[q], s = rstd[q];
    const int64_t c0 = (q % G) * Cg;
    for (int64_t k = 0; k < Cg; ++k) {
      const T gc = g[c0 + k], bc = b[c0 + k];
      const T *xr = xq + k * L, *dyr = dyq + k * L;
      T* u = dxq + k * L;
      for (int64_t l = 0; l < L; ++l) {
        T out, d;
        mish_of((xr[l] - m) * s * gc + bc, out, d);
        u[l] = dyr[l] * d;
      }
      dg[c0 + k] += lane_sum<T>(L, [&](int64_t l) { return u[l] * ((xr[l] - m) * s); });
      db[c0 + k] += lane_sum<T>(L, [&](int64_t l) { return u[l]; });
      for (int64_t l = 0; l < L; ++l) u[l] *= gc;
    }
    const T mu = lane_sum<T>(M, [&](int64_t i) { return dxq[i]; }) / T(M);
    const T mux = lane_sum<T>(M, [&](int64_t i) { return dxq[i] * ((xq[i] - m) * s); }) / T(M);
    for (int64_t i = 0; i < M; ++i) dxq[i] = s * (dxq[i] - mu - (xq[i] - m) * s * mux);
  }
}

EQUIBENCH_CLONES void forward_f32(const float* x, const float* g, const float* b, float* y, float* mean, float* rstd,
                                  int64_t BG, int64_t G, int64_t Cg, int64_t L, double eps) {
  forward_groups<float>(x, g, b, y, mean, rstd, BG, G, Cg, L, eps);
}
EQUIBENCH_CLONES void forward_f64(const double* x, const double* g, const double* b, double* y, double* mean,
                                  double* rstd, int64_t BG, int64_t G, int64_t Cg, int64_t L, double eps) {
  forward_groups<double>(x, g, b, y, mean, rstd, BG, G, Cg, L, eps);
}
EQUIBENCH_CLONES void backward_f32(const float* x, const float* g, const float* b, const float* mean,
                                   const float* rstd, const float* dy, float* dx, float* dg, float* db, int64_t BG,
                                   int64_t G, int64_t Cg, int64_t L) {
  backward_groups<float>(x, g, b, mean, rstd, dy, dx, dg, db, BG, G, Cg, L);
}
EQUIBENCH_CLONES void backward_f64(const double* x, const double* g, const double* b, const double* mean,
                                   const double* rstd, const double* dy, double* dx, double* dg, double* db,
                                   int64_t BG, int64_t G, int64_t Cg, int64_t L) {
  backward_groups<double>(x, g, b, mean, rstd, dy, dx, dg, db, BG, G, Cg, L);
}

struct Shape {
  int64_t B, C, L, G;
};

at::Tensor forward_into(const at::Tensor& x, const at::Tensor& g, const at::Tensor& b, const Shape& s, double eps,
                        at::Tensor& mean, at::Tensor& rstd) {
  at::Tensor y = at::empty_like(x);
  mean = at::empty({s.B * s.G}, x.options());
  rstd = at::empty({s.B * s.G}, x.options());
  if (x.scalar_type() == at::kFloat)
    forward_f32(x.data_ptr<float>(), g.data_ptr<float>(), b.data_ptr<float>(), y.data_ptr<float>(),
                mean.data_ptr<float>(), rstd.data_ptr<float>(), s.B * s.G, s.G, s.C / s.G, s.L, eps);
  else
    forward_f64(x.data_ptr<double>(), g.data_ptr<double>(), b.data_ptr<double>(), y.data_ptr<double>(),
                mean.data_ptr<double>(), rstd.data_ptr<double>(), s.B * s.G, s.G, s.C / s.G, s.L, eps);
  return y;
}

struct GroupNormMish : public torch::autograd::Function<GroupNormMish> {
  static at::Tensor forward(AutogradContext* ctx, const at::Tensor& x, const at::Tensor& g, const at::Tensor& b,
                            int64_t groups, double eps) {
    const Shape s{x.size(0), x.size(1), x.size(2), groups};
    at::Tensor mean, rstd;
    at::Tensor y = forward_into(x, g, b, s, eps, mean, rstd);
    ctx->save_for_backward({x, g, b, mean, rstd});
    ctx->saved_data["groups"] = groups;
    return y;
  }

  // First-order only: the gradients come from a kernel, not from traced operators.
  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    const auto v = ctx->get_saved_variables();
    const at::Tensor &x = v[0], &g = v[1], &b = v[2], &mean = v[3], &rstd = v[4];
    const Shape s{x.size(0), x.size(1), x.size(2), ctx->saved_data["groups"].toInt()};
    const at::Tensor dy = grads[0].contiguous();
    at::Tensor dx = at::empty_like(x), dg = at::zeros_like(g), db = at::zeros_like(b);
    if (x.scalar_type() == at::kFloat)
      backward_f32(x.data_ptr<float>(), g.data_ptr<float>(), b.data_ptr<float>(), mean.data_ptr<float>(),
                   rstd.data_ptr<float>(), dy.data_ptr<float>(), dx.data_ptr<float>(), dg.data_ptr<float>(),
                   db.data_ptr<float>(), s.B * s.G, s.G, s.C / s.G, s.L);
    else
      backward_f64(x.data_ptr<double>(), g.data_ptr<double>(), b.data_ptr<double>(), mean.data_ptr<double>(),
                   rstd.data_ptr<double>(), dy.data_ptr<double>(), dx.data_ptr<double>(), dg.data_ptr<double>(),
                   db.data_ptr<double>(), s.B * s.G, s.G, s.C / s.G, s.L);
    return {dx, dg, db, at::Tensor(), at::Tensor()};
  }
};

}  // namespace

// y [B, C, L] for x [B, C, L] in `groups` groups with per-channel γ and β [C]; a new
// tensor, or null with the message in `equibench_last_error` (ffi.h). Where autograd is
// off (a plan) nothing is kept.
extern "C" at::Tensor* equibench_group_norm_mish(at::Tensor* x_in, at::Tensor* g_in, at::Tensor* b_in, int64_t groups,
                                                 double eps) {
  return guarded([&] {
    TORCH_CHECK(x_in->dim() == 3, "group_norm_mish: input must be [B, C, L], got ", x_in->sizes());
    const int64_t C = x_in->size(1);
    TORCH_CHECK(groups > 0 && C % groups == 0, "group_norm_mish: ", C, " channels do not divide into ", groups,
                " groups");
    for (const at::Tensor* t : {g_in, b_in})
      TORCH_CHECK(t->defined() && t->dim() == 1 && t->size(0) == C, "group_norm_mish: γ and β must be [", C,
                  "], got ", t->defined() ? t->sizes() : at::IntArrayRef{});
    TORCH_CHECK(x_in->device().is_cpu() && g_in->device().is_cpu() && b_in->device().is_cpu(),
                "group_norm_mish: CPU tensors only");
    const auto kind = x_in->scalar_type();
    TORCH_CHECK((kind == at::kFloat || kind == at::kDouble) && g_in->scalar_type() == kind &&
                    b_in->scalar_type() == kind,
                "group_norm_mish: f32 or f64 tensors of one kind only, got ", kind, ", ", g_in->scalar_type(),
                " and ", b_in->scalar_type());
    const at::Tensor x = x_in->contiguous(), g = g_in->contiguous(), b = b_in->contiguous();
    if (!at::GradMode::is_enabled()) {
      at::Tensor mean, rstd;
      return forward_into(x, g, b, Shape{x.size(0), C, x.size(2), groups}, eps, mean, rstd);
    }
    return GroupNormMish::apply(x, g, b, groups, eps);
  });
}
