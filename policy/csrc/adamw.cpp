// One AdamW update of every parameter in one call (`policy::optim::AdamW::update`).
//
// The operator sequence it replaces, per parameter p with gradient g and moments m, v
// (all scalars cast to the tensor's kind first, as libtorch casts them):
//
//   p *= 1 − lr·wd;   m = lerp(m, g, 1 − β1);   v *= β2;   v += (g·g)·(1 − β2);
//   p −= m / (sqrt(v / bc2) + eps) · (lr / bc1)
//
// makes about twenty passes over each tensor and, at a network's hundreds of small
// parameters, costs more in calls than in arithmetic. Here two passes and libtorch's
// sqrt between them, with every operation rounded as the operators round it: separate
// multiplications and additions (this file is compiled without contraction), lerp as
// ATen's vectorised kernel computes it, one fused multiply-add `fma(w′, g − m, m′)`
// with (w′, m′) = (w, m) for a weight w < 0.5, else (w − 1, g), and the square root
// libtorch's own. A test holds the result to the operators' bits.
#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include "ffi.h"
#include <algorithm>
#include <cmath>
#include <vector>

namespace {

// `policy::optim::Coefficients`, field for field.
struct Coefficients {
  double decay, weight, beta2, one_minus_beta2, correction2, eps, step;
};

template <typename T>
struct Cast {
  T decay, weight, beta2, one_minus_beta2, correction2, eps, step;
  explicit Cast(const Coefficients& c)
      : decay(T(c.decay)), weight(T(c.weight)), beta2(T(c.beta2)), one_minus_beta2(T(c.one_minus_beta2)),
        correction2(T(c.correction2)), eps(T(c.eps)), step(T(c.step)) {}
};

// The update of elements [begin, end) up to the square root: p, m and v, and
// `root = v / bc2` for libtorch's sqrt to take in place (its f32 sqrt, MKL's, does not
// always round as the hardware's does). `fma` is the instruction where the caller's
// target has one (below), else libm's, which rounds the same.
template <typename T>
__attribute__((always_inline)) inline void moments(T* __restrict p, const T* __restrict g, T* __restrict m,
                                                   T* __restrict v, T* __restrict root, int64_t begin, int64_t end,
                                                   const Cast<T>& c) {
  const bool small = std::abs(c.weight) < T(0.5);
  const T coeff = small ? c.weight : c.weight - T(1);
#pragma GCC ivdep
  for (int64_t i = begin; i < end; ++i) {
    const T gi = g[i];
    p[i] = p[i] * c.decay;
    m[i] = std::fma(coeff, gi - m[i], small ? m[i] : gi);
    const T vi = v[i] * c.beta2 + (gi * gi) * c.one_minus_beta2;
    v[i] = vi;
    root[i] = vi / c.correction2;
  }
}

// The step of elements [begin, end) once `root` holds sqrt(v / bc2).
template <typename T>
__attribute__((always_inline)) inline void step(T* __restrict p, const T* __restrict m, const T* __restrict root,
                                                int64_t begin, int64_t end, const Cast<T>& c) {
#pragma GCC ivdep
  for (int64_t i = begin; i < end; ++i) p[i] = p[i] - (m[i] / (root[i] + c.eps)) * c.step;
}

template <typename T>
__attribute__((target("avx2,fma"))) void moments_avx2(T* p, const T* g, T* m, T* v, T* root, int64_t begin,
                                                      int64_t end, const Cast<T>& c) {
  moments(p, g, m, v, root, begin, end, c);
}

template <typename T>
void moments_portable(T* p, const T* g, T* m, T* v, T* root, int64_t begin, int64_t end, const Cast<T>& c) {
  moments(p, g, m, v, root, begin, end, c);
}

template <typename T>
__attribute__((target("avx2"))) void step_avx2(T* p, const T* m, const T* root, int64_t begin, int64_t end,
                                               const Cast<T>& c) {
  step(p, m, root, begin, end, c);
}

template <typename T>
void step_portable(T* p, const T* m, const T* root, int64_t begin, int64_t end, const Cast<T>& c) {
  step(p, m, root, begin, end, c);
}

// `scratch`: a tensor of p's kind with at least p's elements, whose first ones hold
// `root` (aligned as a new tensor is, as the operators' `v / bc2` is).
template <typename T>
void update_tensor(at::Tensor& p, const at::Tensor& g, at::Tensor& m, at::Tensor& v, at::Tensor& scratch,
                   const Coefficients& k) {
  const Cast<T> c(k);
  T* pp = p.data_ptr<T>();
  const T* gp = g.data_ptr<T>();
  T* mp = m.data_ptr<T>();
  T* vp = v.data_ptr<T>();
  at::Tensor root = scratch.narrow(0, 0, p.numel());
  T* rp = root.data_ptr<T>();
  static const bool avx2 = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
  const int64_t grain = 32768;
  at::parallel_for(0, p.numel(), grain, [&](int64_t begin, int64_t end) {
    avx2 ? moments_avx2(pp, gp, mp, vp, rp, begin, end, c) : moments_portable(pp, gp, mp, vp, rp, begin, end, c);
  });
  root.sqrt_();
  at::parallel_for(0, p.numel(), grain, [&](int64_t begin, int64_t end) {
    avx2 ? step_avx2(pp, mp, rp, begin, end, c) : step_portable(pp, mp, rp, begin, end, c);
  });
}

void check(const at::Tensor& t, const at::Tensor& p, const char* what, int64_t i) {
  TORCH_CHECK(t.device().is_cpu() && t.is_contiguous() && t.scalar_type() == p.scalar_type() &&
                  t.sizes() == p.sizes(),
              "adamw: parameter ", i, "'s ", what, " is not a contiguous CPU tensor of its kind and shape (",
              t.sizes(), " ", t.scalar_type(), " against ", p.sizes(), " ", p.scalar_type(), ")");
}

}  // namespace

// Updates `count` parameters in place from their gradients (those without one are
// left alone): 0, or −1 with the message for `equibench_last_error`, before any
// tensor is written. Every tensor is a contiguous CPU f32 or f64 tensor.
extern "C" int64_t equibench_adamw(at::Tensor** params, at::Tensor** m, at::Tensor** v, int64_t count,
                                   const Coefficients* coefficients) {
  const Coefficients& k = *coefficients;
  try {
    std::vector<at::Tensor> grads(count);
    int64_t largest = 0;
    for (int64_t i = 0; i < count; ++i) {
      const at::Tensor& p = *params[i];
      TORCH_CHECK(p.scalar_type() == at::kFloat || p.scalar_type() == at::kDouble, "adamw: parameter ", i,
                  " is ", p.scalar_type(), ", not f32 or f64");
      grads[i] = p.grad();
      if (!grads[i].defined()) continue;
      check(p, p, "value", i);
      check(grads[i], p, "gradient", i);
      check(*m[i], p, "first moment", i);
      check(*v[i], p, "second moment", i);
      largest = std::max(largest, p.numel());
    }
    at::Tensor scratch_f32, scratch_f64;
    for (int64_t i = 0; i < count; ++i) {
      if (!grads[i].defined()) continue;
      at::Tensor& p = *params[i];
      at::Tensor& scratch = p.scalar_type() == at::kFloat ? scratch_f32 : scratch_f64;
      if (!scratch.defined() || scratch.numel() < p.numel()) {
        scratch = at::empty({largest}, p.options().requires_grad(false));
      }
      if (p.scalar_type() == at::kFloat) {
        update_tensor<float>(p, grads[i], *m[i], *v[i], scratch, k);
      } else {
        update_tensor<double>(p, grads[i], *m[i], *v[i], scratch, k);
      }
      // Written in place, as an in-place operator would: a graph that saved one of
      // them then refuses its backward.
      for (at::Tensor* t : {params[i], m[i], v[i]}) t->unsafeGetTensorImpl()->bump_version();
    }
    return 0;
  } catch (const std::exception& e) {
    equibench_error() = e.what();
    return -1;
  }
}
