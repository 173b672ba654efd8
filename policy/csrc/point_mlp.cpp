// The DP3 encoder's per-point MLP and its max over the points in one autograd function
// (`policy::nets::encoder`): per layer l = 1 … L,
//
//   Z_l = H_{l−1} W_lᵀ + b_l,   H_l = ReLU(LN(Z_l) γ_l + β_l),   out = max over points of H_L,
//
// for H_0 = x [G, N, C_0] (G clouds of N points) → out [G, C_L]. With libtorch's
// operators a layer is a product and three passes forward (LayerNorm, ReLU; the max),
// and as many backward, each over every point. Here LayerNorm and ReLU are one pass, the
// last layer's activations are never written (the max is taken as they are made), and
// backward runs only over the points the max picked for some channel: every other point's
// gradient is zero, so each layer's products shrink to those rows. The products are
// libtorch's (`at::addmm`, `at::mm`), the normalisation's moments two passes in T; the
// results equal the operators' to rounding (the tests: values and gradients in f64 to
// 1e-10).
#include <ATen/ATen.h>
#include <torch/csrc/autograd/custom_function.h>
#include "ffi.h"
#include "lane_sum.h"
#include <cmath>
#include <type_traits>
#include <vector>

namespace {

using torch::autograd::AutogradContext;
using equibench_lanes::lane_sum;
using torch::autograd::variable_list;

#define EQUIBENCH_CLONES __attribute__((target_clones("avx2", "default")))

// One row's moments: mean and 1/sqrt(var + eps), two passes.
template <typename T>
__attribute__((always_inline)) inline void moments(const T* z, int64_t C, double eps, T& mean, T& rstd) {
  mean = lane_sum<T>(C, [&](int64_t c) { return z[c]; }) / T(C);
  const T m = mean;
  const T v = lane_sum<T>(C, [&](int64_t c) { return (z[c] - m) * (z[c] - m); });
  rstd = T(1) / std::sqrt(v / T(C) + T(eps));
}

// Rows [0, R) of Z [R, C] → H = ReLU(LN(Z) γ + β), keeping each row's mean and rstd.
template <typename T>
__attribute__((always_inline)) inline void norm_relu(const T* z, const T* g, const T* b, T* h, T* mean, T* rstd,
                                                     int64_t R, int64_t C, double eps) {
  for (int64_t r = 0; r < R; ++r) {
    const T* zr = z + r * C;
    T* hr = h + r * C;
    moments(zr, C, eps, mean[r], rstd[r]);
    const T m = mean[r], s = rstd[r];
    for (int64_t c = 0; c < C; ++c) {
      const T y = (zr[c] - m) * s * g[c] + b[c];
      hr[c] = y > T(0) ? y : T(0);
    }
  }
}

// The index of a row in the max, as wide as T, so that the max's loop vectorises.
template <typename T>
using Index = std::conditional_t<sizeof(T) == 4, int32_t, int64_t>;

// The last layer: per cloud, the max over its N rows of ReLU(LN(Z) γ + β) and the first
// row that reaches it, without writing the activations. `y` is one row of scratch.
template <typename T>
__attribute__((always_inline)) inline void norm_relu_max(const T* z, const T* g, const T* b, T* out, Index<T>* arg,
                                                         T* mean, T* rstd, T* y, int64_t G, int64_t N, int64_t C,
                                                         double eps) {
  for (int64_t q = 0; q < G; ++q) {
    T* o = out + q * C;
    Index<T>* a = arg + q * C;
    for (int64_t n = 0; n < N; ++n) {
      const int64_t r = q * N + n;
      const T* zr = z + r * C;
      moments(zr, C, eps, mean[r], rstd[r]);
      const T m = mean[r], s = rstd[r];
      for (int64_t c = 0; c < C; ++c) {
        const T v = (zr[c] - m) * s * g[c] + b[c];
        y[c] = v > T(0) ? v : T(0);
      }
      if (n == 0) {
        for (int64_t c = 0; c < C; ++c) o[c] = y[c], a[c] = 0;
      } else {
        const Index<T> i = static_cast<Index<T>>(n);
        for (int64_t c = 0; c < C; ++c) {
          const bool above = y[c] > o[c];
          o[c] = above ? y[c] : o[c];
          a[c] = above ? i : a[c];
        }
      }
    }
  }
}

// LayerNorm's and ReLU's backward on the rows `rows` (A of them) of Z [R, C]: from the
// gradient dh [A, C] of H (masked in place by ReLU's mask, from `h` [A, C], H's rows),
// dz [A, C], and the sums into dγ and dβ.
// x̂ = (z − mean) rstd; u = dh γ; dz = rstd (u − mean(u) − x̂ mean(u x̂)).
// (The mask is applied in a loop of its own: see lane_sum.h.)
template <typename T>
__attribute__((always_inline)) inline void norm_relu_backward(const T* z, const T* mean, const T* rstd, const T* g,
                                                              const int64_t* rows, const T* h, T* dh, T* dz, T* dg,
                                                              T* db, int64_t A, int64_t C) {
  for (int64_t i = 0; i < A; ++i) {
    const int64_t r = rows[i];
    const T* zr = z + r * C;
    const T* hr = h + i * C;
    T *d = dh + i * C, *dzr = dz + i * C;
    const T m = mean[r], s = rstd[r];
    for (int64_t c = 0; c < C; ++c) d[c] = hr[c] > T(0) ? d[c] : T(0);
    for (int64_t c = 0; c < C; ++c) {
      dg[c] += d[c] * ((zr[c] - m) * s);
      db[c] += d[c];
    }
    const T mu = lane_sum<T>(C, [&](int64_t c) { return d[c] * g[c]; }) / T(C);
    const T mux = lane_sum<T>(C, [&](int64_t c) { return d[c] * g[c] * ((zr[c] - m) * s); }) / T(C);
    for (int64_t c = 0; c < C; ++c) dzr[c] = s * (d[c] * g[c] - mu - (zr[c] - m) * s * mux);
  }
}

EQUIBENCH_CLONES void norm_relu_f32(const float* z, const float* g, const float* b, float* h, float* mean, float* rstd,
                                    int64_t R, int64_t C, double eps) {
  norm_relu<float>(z, g, b, h, mean, rstd, R, C, eps);
}
EQUIBENCH_CLONES void norm_relu_f64(const double* z, const double* g, const double* b, double* h, double* mean,
                                    double* rstd, int64_t R, int64_t C, double eps) {
  norm_relu<double>(z, g, b, h, mean, rstd, R, C, eps);
}
EQUIBENCH_CLONES void norm_relu_max_f32(const float* z, const float* g, const float* b, float* out, int32_t* arg,
                                        float* mean, float* rstd, float* y, int64_t G, int64_t N, int64_t C,
                                        double eps) {
  norm_relu_max<float>(z, g, b, out, arg, mean, rstd, y, G, N, C, eps);
}
EQUIBENCH_CLONES void norm_relu_max_f64(const double* z, const double* g, const double* b, double* out, int64_t* arg,
                                        double* mean, double* rstd, double* y, int64_t G, int64_t N, int64_t C,
                                        double eps) {
  norm_relu_max<double>(z, g, b, out, arg, mean, rstd, y, G, N, C, eps);
}
EQUIBENCH_CLONES void norm_relu_backward_f32(const float* z, const float* mean, const float* rstd, const float* g,
                                             const int64_t* rows, const float* h, float* dh, float* dz,
                                             float* dg, float* db, int64_t A, int64_t C) {
  norm_relu_backward<float>(z, mean, rstd, g, rows, h, dh, dz, dg, db, A, C);
}
EQUIBENCH_CLONES void norm_relu_backward_f64(const double* z, const double* mean, const double* rstd, const double* g,
                                             const int64_t* rows, const double* h, double* dh, double* dz,
                                             double* dg, double* db, int64_t A, int64_t C) {
  norm_relu_backward<double>(z, mean, rstd, g, rows, h, dh, dz, dg, db, A, C);
}

// Layer l's tensors: weight [C_l, C_{l−1}], bias, γ, β [C_l].
struct Layer {
  at::Tensor w, b, g, beta;
};

std::vector<Layer> layers_of(const std::vector<at::Tensor>& p) {
  std::vector<Layer> layers;
  for (size_t i = 0; i + 3 < p.size(); i += 4) layers.push_back({p[i], p[i + 1], p[i + 2], p[i + 3]});
  return layers;
}

// The forward pass; with `keep`, what backward reads: per layer Z, mean, rstd and its
// input H_{l−1}, and the max's rows.
struct Forward {
  at::Tensor out, arg;
  std::vector<at::Tensor> z, mean, rstd, input;
};

Forward run(const at::Tensor& x, const std::vector<Layer>& layers, double eps, bool keep) {
  const int64_t G = x.size(0), N = x.size(1), R = G * N;
  Forward f;
  at::Tensor h = x.reshape({R, x.size(2)});
  for (size_t l = 0; l < layers.size(); ++l) {
    const Layer& L = layers[l];
    const int64_t C = L.w.size(0);
    const at::Tensor z = at::addmm(L.b, h, L.w.t());
    at::Tensor mean = at::empty({R}, z.options()), rstd = at::empty({R}, z.options());
    const bool last = l + 1 == layers.size();
    if (keep) f.input.push_back(h), f.z.push_back(z), f.mean.push_back(mean), f.rstd.push_back(rstd);
    if (!last) {
      at::Tensor next = at::empty_like(z);
      if (z.scalar_type() == at::kFloat)
        norm_relu_f32(z.data_ptr<float>(), L.g.data_ptr<float>(), L.beta.data_ptr<float>(), next.data_ptr<float>(),
                      mean.data_ptr<float>(), rstd.data_ptr<float>(), R, C, eps);
      else
        norm_relu_f64(z.data_ptr<double>(), L.g.data_ptr<double>(), L.beta.data_ptr<double>(),
                      next.data_ptr<double>(), mean.data_ptr<double>(), rstd.data_ptr<double>(), R, C, eps);
      h = next;
    } else {
      f.out = at::empty({G, C}, z.options());
      f.arg = at::empty({G, C}, z.options().dtype(z.scalar_type() == at::kFloat ? at::kInt : at::kLong));
      at::Tensor y = at::empty({C}, z.options());
      if (z.scalar_type() == at::kFloat)
        norm_relu_max_f32(z.data_ptr<float>(), L.g.data_ptr<float>(), L.beta.data_ptr<float>(),
                          f.out.data_ptr<float>(), f.arg.data_ptr<int32_t>(), mean.data_ptr<float>(),
                          rstd.data_ptr<float>(), y.data_ptr<float>(), G, N, C, eps);
      else
        norm_relu_max_f64(z.data_ptr<double>(), L.g.data_ptr<double>(), L.beta.data_ptr<double>(),
                          f.out.data_ptr<double>(), f.arg.data_ptr<int64_t>(), mean.data_ptr<double>(),
                          rstd.data_ptr<double>(), y.data_ptr<double>(), G, N, C, eps);
    }
  }
  return f;
}

struct PointMlpMax : public torch::autograd::Function<PointMlpMax> {
  // `p`: per layer its weight, bias, γ and β, in order.
  static at::Tensor forward(AutogradContext* ctx, const at::Tensor& x, at::TensorList p, double eps) {
    Forward f = run(x, layers_of(p.vec()), eps, true);
    std::vector<at::Tensor> saved{x, f.out, f.arg};
    for (size_t l = 0; l < f.z.size(); ++l) {
      saved.push_back(f.z[l]), saved.push_back(f.mean[l]), saved.push_back(f.rstd[l]);
      saved.push_back(f.input[l]);
    }
    saved.insert(saved.end(), p.begin(), p.end());
    ctx->save_for_backward(saved);
    ctx->saved_data["layers"] = static_cast<int64_t>(f.z.size());
    ctx->saved_data["x_grad"] = x.requires_grad();
    return f.out;
  }

  // First-order only. The rows the max picked (a row for every (cloud, channel) whose
  // maximum is positive: ReLU passes no gradient to a zero) carry every gradient.
  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    const auto s = ctx->get_saved_variables();
    const int64_t L = ctx->saved_data["layers"].toInt();
    const bool x_grad = ctx->saved_data["x_grad"].toBool();
    const at::Tensor &x = s[0], &out = s[1], &arg = s[2];
    std::vector<Layer> layers;
    for (int64_t l = 0; l < L; ++l) layers.push_back({s[3 + 4 * L + 4 * l], s[4 + 4 * L + 4 * l],
                                                      s[5 + 4 * L + 4 * l], s[6 + 4 * L + 4 * l]});
    auto z = [&](int64_t l) { return s[3 + 4 * l]; };
    auto mean = [&](int64_t l) { return s[4 + 4 * l]; };
    auto rstd = [&](int64_t l) { return s[5 + 4 * l]; };
    auto input = [&](int64_t l) { return s[6 + 4 * l]; };
    const int64_t G = x.size(0), N = x.size(1), C = out.size(1);
    const at::Tensor dout = grads[0].contiguous().to(out.scalar_type());

    // The picked rows, in order: a row is picked by a channel whose maximum it holds, if
    // that maximum is positive (ReLU passes nothing to a zero).
    const at::Tensor arg64 = arg.to(at::kLong);
    const int64_t* a = arg64.data_ptr<int64_t>();
    const at::Tensor positive = (out > 0).contiguous();
    const bool* pos = positive.data_ptr<bool>();
    std::vector<int64_t> slot(G * N, -1), rows;
    for (int64_t q = 0; q < G; ++q)
      for (int64_t c = 0; c < C; ++c)
        if (pos[q * C + c]) slot[q * N + a[q * C + c]] = 0;
    for (int64_t r = 0; r < G * N; ++r)
      if (slot[r] == 0) slot[r] = static_cast<int64_t>(rows.size()), rows.push_back(r);
    const int64_t A = static_cast<int64_t>(rows.size());
    const at::Tensor index = at::from_blob(rows.data(), {A}, at::kLong).clone();
    // The last layer's gradient on the picked rows, and its activations where that is
    // nonzero (ReLU's mask; elsewhere the gradient is zero, which no mask changes).
    at::Tensor dh = at::zeros({A, C}, out.options());
    at::Tensor h = at::zeros({A, C}, out.options());
    AT_DISPATCH_FLOATING_TYPES(out.scalar_type(), "point_mlp_max_backward", [&] {
      const scalar_t *d = dout.data_ptr<scalar_t>(), *o = out.data_ptr<scalar_t>();
      scalar_t *dhp = dh.data_ptr<scalar_t>(), *hp = h.data_ptr<scalar_t>();
      for (int64_t q = 0; q < G; ++q)
        for (int64_t c = 0; c < C; ++c) {
          if (!pos[q * C + c]) continue;
          const int64_t i = slot[q * N + a[q * C + c]];
          dhp[i * C + c] = d[q * C + c];
          hp[i * C + c] = o[q * C + c];
        }
    });

    // x, the 4 L parameters, eps.
    variable_list result(2 + 4 * L);
    for (int64_t l = L - 1; l >= 0; --l) {
      const Layer& P = layers[l];
      const int64_t Cl = P.w.size(0);
      at::Tensor dz = at::empty({A, Cl}, out.options());
      at::Tensor dg = at::zeros({Cl}, out.options()), db = at::zeros({Cl}, out.options());
      if (out.scalar_type() == at::kFloat)
        norm_relu_backward_f32(z(l).data_ptr<float>(), mean(l).data_ptr<float>(), rstd(l).data_ptr<float>(),
                               P.g.data_ptr<float>(), index.data_ptr<int64_t>(), h.data_ptr<float>(),
                               dh.data_ptr<float>(), dz.data_ptr<float>(), dg.data_ptr<float>(), db.data_ptr<float>(),
                               A, Cl);
      else
        norm_relu_backward_f64(z(l).data_ptr<double>(), mean(l).data_ptr<double>(), rstd(l).data_ptr<double>(),
                               P.g.data_ptr<double>(), index.data_ptr<int64_t>(), h.data_ptr<double>(),
                               dh.data_ptr<double>(), dz.data_ptr<double>(), dg.data_ptr<double>(),
                               db.data_ptr<double>(), A, Cl);
      const at::Tensor in = input(l).index_select(0, index);  // [A, C_{l−1}]
      result[1 + 4 * l] = at::mm(dz.t(), in);
      result[2 + 4 * l] = dz.sum(0);
      result[3 + 4 * l] = dg;
      result[4 + 4 * l] = db;
      if (l > 0 || x_grad) {
        dh = at::mm(dz, P.w);  // [A, C_{l−1}]
        h = in;
      }
    }
    if (x_grad) {
      at::Tensor dx = at::zeros({G * N, x.size(2)}, out.options());
      dx.index_copy_(0, index, dh);
      result[0] = dx.reshape(x.sizes());
    }
    return result;
  }
};

}  // namespace

// out [G, C_L] for x [G, N, C_0] and `count` = 4 L parameters (per layer weight, bias,
// γ, β); a new tensor, or null with the message in `equibench_last_error` (ffi.h).
// Where autograd is off (a plan) nothing is kept.
extern "C" at::Tensor* equibench_point_mlp_max(at::Tensor* x_in, at::Tensor** p_in, int64_t count, double eps) {
  return guarded([&] {
    const at::Tensor& x = *x_in;
    TORCH_CHECK(x.dim() == 3, "point_mlp_max: points must be [G, N, C], got ", x.sizes());
    TORCH_CHECK(count > 0 && count % 4 == 0, "point_mlp_max: 4 parameters per layer, got ", count);
    TORCH_CHECK(x.device().is_cpu(), "point_mlp_max: CPU tensors only");
    TORCH_CHECK(x.scalar_type() == at::kFloat || x.scalar_type() == at::kDouble,
                "point_mlp_max: f32 or f64 points, got ", x.scalar_type());
    TORCH_CHECK(x.size(1) > 0, "point_mlp_max: no points");
    std::vector<at::Tensor> p;
    int64_t width = x.size(2);
    for (int64_t i = 0; i < count; ++i) {
      const at::Tensor& t = *p_in[i];
      TORCH_CHECK(t.defined(), "point_mlp_max: parameter ", i, " is undefined (a layer without bias or affine?)");
      TORCH_CHECK(t.scalar_type() == x.scalar_type() && t.device().is_cpu(), "point_mlp_max: parameter ", i,
                  " is ", t.scalar_type(), " on ", t.device(), ", the points ", x.scalar_type(), " on the CPU");
      if (i % 4 == 0) {
        TORCH_CHECK(t.dim() == 2 && t.size(1) == width, "point_mlp_max: layer ", i / 4, "'s weight must be [C, ",
                    width, "], got ", t.sizes());
        width = t.size(0);
      } else {
        TORCH_CHECK(t.dim() == 1 && t.size(0) == width, "point_mlp_max: layer ", i / 4, "'s parameter ", i % 4,
                    " must be [", width, "], got ", t.sizes());
      }
      p.push_back(t.contiguous());
    }
    const at::Tensor xc = x.contiguous();
    if (!at::GradMode::is_enabled()) return run(xc, layers_of(p), eps, false).out;
    return PointMlpMax::apply(xc, at::TensorList(p), eps);
  });
}
