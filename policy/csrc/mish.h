// Mish, mish(a) = a tanh(softplus(a)), and its derivative, as the fused kernels compute
// them (vn_act.cpp, group_norm_mish.cpp): tanh(softplus(a)) is n(n + 2) / (n(n + 2) + 2)
// with n = e^a (1 in f64 past a = 20), one exponential instead of libtorch's three
// transcendental calls, in a form whose loops vectorise.
#pragma once
#include <cmath>
#include <cstring>

namespace equibench_mish {

// e^a for a ≤ 20: libm's in f64 (the tests' reference precision); in f32 Cephes' expf
// (2^k times a degree-6 polynomial of the remainder, relative error about 1e-7, as
// libm's within rounding), written without a library call so that the Mish loops
// vectorise. Below −87 it returns e^−87 (1.6e-38), which leaves Mish's t at 0 to f32.
template <typename T>
__attribute__((always_inline)) inline T exp_upto20(T a);
template <>
__attribute__((always_inline)) inline double exp_upto20(double a) {
  return std::exp(a);
}
template <>
__attribute__((always_inline)) inline float exp_upto20(float a) {
  const float x = a < -87.0f ? -87.0f : a;
  const float l = x * 1.44269504088896341f;
  const int k = static_cast<int>(l < 0.0f ? l - 0.5f : l + 0.5f);
  const float kf = static_cast<float>(k);
  const float r = (x - kf * 0.693359375f) + kf * 2.12194440e-4f;
  float p = 1.9875691500e-4f;
  p = p * r + 1.3981999507e-3f;
  p = p * r + 8.3334519073e-3f;
  p = p * r + 4.1665795894e-2f;
  p = p * r + 1.6666665459e-1f;
  p = p * r + 5.0000001201e-1f;
  p = p * (r * r) + r + 1.0f;
  const int bits = (k + 127) << 23;
  float scale;
  std::memcpy(&scale, &bits, sizeof scale);
  return p * scale;
}

// mish(a) and mish'(a) = t + a σ(a) (1 − t²), t = tanh(softplus(a)), σ(a) = n / (1 + n).
template <typename T>
__attribute__((always_inline)) inline void mish_of(T a, T& m, T& dm) {
  const T n = exp_upto20(a < T(20) ? a : T(20));
  const T nn = n * (n + T(2));
  const T t = nn / (nn + T(2));
  m = a * t;
  dm = t + a * (n / (T(1) + n)) * (T(1) - t * t);
}

}  // namespace equibench_mish
