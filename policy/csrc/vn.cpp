// The vector-neuron ReLU of EquiBot's edge layer, averaged over each point's
// neighbours, fused into one pass with its backward (see `policy::nets::vn`).
//
//   y[b, c, :, n] = mean_k  x − u · min(x·u, 0),   u = d / max(|d|, 1e-12)
//
// for xd = [B, 2C, 3, N, K]: each edge's features x (channels 0..C) and learned
// directions d (channels C..2C), as one linear map of the edges produces them. With
// libtorch's operators the same layer makes a dozen passes over tensors of
// B·C·3·N·K elements forward and twice as many backward; this reads each once.
#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/csrc/autograd/custom_function.h>
#include "ffi.h"
#include <cmath>

namespace {

using torch::autograd::AutogradContext;
using torch::autograd::variable_list;

// One edge-channel: its feature x, its unit direction u = d · inv with
// inv = rsqrt(max(Σd², 1e-24)) (`clamped` when the max took 1e-24), and a = x·u.
template <typename T>
struct Edge {
  T x[3], u[3], inv, along;
  bool clamped;
  // Component m of edge t lies at [m·NK + t] of its plane.
  __attribute__((always_inline)) Edge(const T* x0, const T* d0, int64_t t, int64_t NK) {
    T s = 0;
    for (int m = 0; m < 3; ++m) {
      x[m] = x0[m * NK + t];
      u[m] = d0[m * NK + t];
      s += u[m] * u[m];
    }
    clamped = s < T(1e-24);
    inv = T(1) / std::sqrt(clamped ? T(1e-24) : s);
    along = 0;
    for (int m = 0; m < 3; ++m) {
      u[m] *= inv;
      along += x[m] * u[m];
    }
  }
};

// Output planes [begin, end) of the B·C, each [3, N, K] contiguous; plane p = b·C + c
// reads x's plane b·2C + c and d's b·2C + C + c.
inline int64_t x_plane(int64_t p, int64_t C) { return (p / C) * 2 * C + p % C; }

template <typename T>
void forward_planes(const T* xd, T* y, int64_t begin, int64_t end, int64_t C, int64_t N, int64_t K) {
  const int64_t NK = N * K;
  const T scale = T(1) / T(K);
  for (int64_t p = begin; p < end; ++p) {
    const T *x0 = xd + x_plane(p, C) * 3 * NK, *d0 = x0 + C * 3 * NK;
    T* y0 = y + p * 3 * N;
    for (int64_t n = 0; n < N; ++n) {
      T sum[3] = {0, 0, 0};
      for (int64_t k = 0; k < K; ++k) {
        const Edge<T> e(x0, d0, n * K + k, NK);
        const T below = e.along > T(0) ? T(0) : e.along;
        for (int m = 0; m < 3; ++m) sum[m] += e.x[m] - below * e.u[m];
      }
      for (int m = 0; m < 3; ++m) y0[m * N + n] = sum[m] * scale;
    }
  }
}

// Given g [B, C, 3, N]: per edge, with o = g / K and a = x·u,
//   a > 0:  gx = o, gd = 0;
//   else:   gx = o − (o·u) u,  gd = −inv · P [(o·u) x + a o],  P = I − u uᵀ (I when clamped).
template <typename T>
void backward_planes(const T* xd, const T* g, T* gxd, int64_t begin, int64_t end, int64_t C, int64_t N, int64_t K) {
  const int64_t NK = N * K;
  const T scale = T(1) / T(K);
  for (int64_t p = begin; p < end; ++p) {
    const T *x0 = xd + x_plane(p, C) * 3 * NK, *d0 = x0 + C * 3 * NK, *g0 = g + p * 3 * N;
    T *gx0 = gxd + x_plane(p, C) * 3 * NK, *gd0 = gx0 + C * 3 * NK;
    for (int64_t n = 0; n < N; ++n) {
      T o[3];
      for (int m = 0; m < 3; ++m) o[m] = g0[m * N + n] * scale;
      for (int64_t k = 0; k < K; ++k) {
        const int64_t t = n * K + k;
        const Edge<T> e(x0, d0, t, NK);
        if (e.along > T(0)) {
          for (int m = 0; m < 3; ++m) gx0[m * NK + t] = o[m], gd0[m * NK + t] = 0;
          continue;
        }
        T ou = 0;
        for (int m = 0; m < 3; ++m) ou += o[m] * e.u[m];
        T v[3], vu = 0;
        for (int m = 0; m < 3; ++m) {
          gx0[m * NK + t] = o[m] - ou * e.u[m];
          v[m] = ou * e.x[m] + e.along * o[m];
          vu += v[m] * e.u[m];
        }
        if (e.clamped) vu = 0;
        for (int m = 0; m < 3; ++m) gd0[m * NK + t] = -e.inv * (v[m] - vu * e.u[m]);
      }
    }
  }
}

#define EQUIBENCH_CLONES __attribute__((target_clones("avx2", "default")))

EQUIBENCH_CLONES void forward_f32(const float* xd, float* y, int64_t b, int64_t e, int64_t c, int64_t n, int64_t k) {
  forward_planes<float>(xd, y, b, e, c, n, k);
}
EQUIBENCH_CLONES void forward_f64(const double* xd, double* y, int64_t b, int64_t e, int64_t c, int64_t n,
                                  int64_t k) {
  forward_planes<double>(xd, y, b, e, c, n, k);
}
EQUIBENCH_CLONES void backward_f32(const float* xd, const float* g, float* gxd, int64_t b, int64_t e, int64_t c,
                                   int64_t n, int64_t k) {
  backward_planes<float>(xd, g, gxd, b, e, c, n, k);
}
EQUIBENCH_CLONES void backward_f64(const double* xd, const double* g, double* gxd, int64_t b, int64_t e, int64_t c,
                                   int64_t n, int64_t k) {
  backward_planes<double>(xd, g, gxd, b, e, c, n, k);
}

struct VnReluMean : public torch::autograd::Function<VnReluMean> {
  static at::Tensor forward(AutogradContext* ctx, const at::Tensor& xd_in) {
    TORCH_CHECK(xd_in.dim() == 5 && xd_in.size(1) % 2 == 0 && xd_in.size(2) == 3,
                "vn_relu_mean: features and directions must be [B, 2C, 3, N, K], got ", xd_in.sizes());
    TORCH_CHECK(xd_in.device().is_cpu(), "vn_relu_mean: CPU tensors only");
    TORCH_CHECK(xd_in.scalar_type() == at::kFloat || xd_in.scalar_type() == at::kDouble,
                "vn_relu_mean: f32 or f64 tensors only, got ", xd_in.scalar_type());
    const at::Tensor xd = xd_in.contiguous();
    const int64_t B = xd.size(0), C = xd.size(1) / 2, N = xd.size(3), K = xd.size(4);
    at::Tensor y = at::empty({B, C, 3, N}, xd.options());
    at::parallel_for(0, B * C, 1, [&](int64_t begin, int64_t end) {
      if (xd.scalar_type() == at::kFloat)
        forward_f32(xd.data_ptr<float>(), y.data_ptr<float>(), begin, end, C, N, K);
      else
        forward_f64(xd.data_ptr<double>(), y.data_ptr<double>(), begin, end, C, N, K);
    });
    ctx->save_for_backward({xd});
    return y;
  }

  // First-order only: the gradients come from a kernel, not from traced operators.
  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    const at::Tensor xd = ctx->get_saved_variables()[0];
    const at::Tensor g = grads[0].contiguous();
    const int64_t B = xd.size(0), C = xd.size(1) / 2, N = xd.size(3), K = xd.size(4);
    at::Tensor gxd = at::empty_like(xd);
    at::parallel_for(0, B * C, 1, [&](int64_t begin, int64_t end) {
      if (xd.scalar_type() == at::kFloat)
        backward_f32(xd.data_ptr<float>(), g.data_ptr<float>(), gxd.data_ptr<float>(), begin, end, C, N, K);
      else
        backward_f64(xd.data_ptr<double>(), g.data_ptr<double>(), gxd.data_ptr<double>(), begin, end, C, N, K);
    });
    return {gxd};
  }
};

}  // namespace

// A new tensor, or null with the message in `equibench_last_error` (ffi.h).
extern "C" at::Tensor* equibench_vn_relu_mean(at::Tensor* xd) {
  return guarded([&] { return VnReluMean::apply(*xd); });
}
