// The shifted inputs of a temporal convolution with channels last (`policy::nets::vn::VecConv1d`),
//
//   cols[r, o, c, j] = x[r, o·stride + j − padding, c]   (0 outside [0, L)),
//
// for x [R, L, C] → cols [R, L', C, K], L' = (L + 2·padding − K) / stride + 1, so that the
// convolution is one product of cols [R·L', C·K] with the weight [C_out, C·K]ᵀ. With
// libtorch's operators that is a padded copy and K strided slices stacked (a second copy);
// backward, K zero-filled tensors of the padded size, a copy into each, K − 1 additions and
// a slice, which at EquiBot's lengths (4 to 16) cost a third as much as the product. Here
// it is one pass each way. Backward adds each input's taps in the order autograd adds the
// slices' gradients (the last tap's first, i.e. windows in increasing o), so that the
// gradient is the operators' bit for bit.
#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/csrc/autograd/custom_function.h>
#include "ffi.h"
#include <algorithm>

namespace {

using torch::autograd::AutogradContext;
using torch::autograd::variable_list;

struct Taps {
  int64_t L, C, K, stride, padding, L_out;
};

// Rows [r0, r1) of cols [R, L', C, K] from contiguous x [R, L, C].
template <typename T>
void forward_rows(const T* x, T* cols, int64_t r0, int64_t r1, const Taps& t) {
  const int64_t C = t.C, K = t.K;
  for (int64_t r = r0; r < r1; ++r)
    for (int64_t o = 0; o < t.L_out; ++o) {
      T* out = cols + (r * t.L_out + o) * C * K;
      for (int64_t j = 0; j < K; ++j) {
        const int64_t l = o * t.stride + j - t.padding;
        if (l < 0 || l >= t.L) {
          for (int64_t c = 0; c < C; ++c) out[c * K + j] = T(0);
        } else {
          const T* in = x + (r * t.L + l) * C;
          for (int64_t c = 0; c < C; ++c) out[c * K + j] = in[c];
        }
      }
    }
}

// Rows [r0, r1) of gx [R, L, C] from contiguous g [R, L', C, K]: per input position, the
// windows that read it in increasing o, summed from 0 in place.
template <typename T>
void backward_rows(const T* g, T* gx, int64_t r0, int64_t r1, const Taps& t) {
  const int64_t C = t.C, K = t.K;
  for (int64_t r = r0; r < r1; ++r)
    for (int64_t l = 0; l < t.L; ++l) {
      T* out = gx + (r * t.L + l) * C;
      std::fill(out, out + C, T(0));
      // Windows o with 0 ≤ l + padding − o·stride < K.
      const int64_t p = l + t.padding;
      const int64_t first = p - K + 1 <= 0 ? 0 : (p - K + 1 + t.stride - 1) / t.stride;
      const int64_t last = std::min(p / t.stride, t.L_out - 1);
      for (int64_t o = first; o <= last; ++o) {
        const T* in = g + (r * t.L_out + o) * C * K + (p - o * t.stride);
        for (int64_t c = 0; c < C; ++c) out[c] += in[c * K];
      }
    }
}

struct ConvTaps : public torch::autograd::Function<ConvTaps> {
  static at::Tensor forward(AutogradContext* ctx, const at::Tensor& x_in, int64_t K, int64_t stride, int64_t padding) {
    TORCH_CHECK(x_in.dim() == 3, "conv_taps: inputs must be [R, L, C], got ", x_in.sizes());
    TORCH_CHECK(K >= 1 && stride >= 1 && padding >= 0 && x_in.size(1) + 2 * padding >= K,
                "conv_taps: kernel ", K, ", stride ", stride, " and padding ", padding, " do not fit length ",
                x_in.size(1));
    TORCH_CHECK(x_in.device().is_cpu(), "conv_taps: CPU tensors only");
    TORCH_CHECK(x_in.scalar_type() == at::kFloat || x_in.scalar_type() == at::kDouble,
                "conv_taps: f32 or f64 tensors only, got ", x_in.scalar_type());
    const at::Tensor x = x_in.contiguous();
    const int64_t R = x.size(0), L = x.size(1);
    const Taps t{L, x.size(2), K, stride, padding, (L + 2 * padding - K) / stride + 1};
    at::Tensor cols = at::empty({R, t.L_out, t.C, K}, x.options());
    at::parallel_for(0, R, 1, [&](int64_t r0, int64_t r1) {
      AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "conv_taps",
                                 [&] { forward_rows<scalar_t>(x.data_ptr<scalar_t>(), cols.data_ptr<scalar_t>(), r0, r1, t); });
    });
    ctx->saved_data["L"] = L;
    ctx->saved_data["stride"] = stride;
    ctx->saved_data["padding"] = padding;
    return cols;
  }

  // First-order only: the gradient comes from a kernel, not from traced operators.
  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    const at::Tensor g = grads[0].contiguous();
    const int64_t R = g.size(0);
    const Taps t{ctx->saved_data["L"].toInt(), g.size(2),  g.size(3), ctx->saved_data["stride"].toInt(),
                 ctx->saved_data["padding"].toInt(), g.size(1)};
    at::Tensor gx = at::empty({R, t.L, t.C}, g.options());
    at::parallel_for(0, R, 1, [&](int64_t r0, int64_t r1) {
      AT_DISPATCH_FLOATING_TYPES(g.scalar_type(), "conv_taps_backward",
                                 [&] { backward_rows<scalar_t>(g.data_ptr<scalar_t>(), gx.data_ptr<scalar_t>(), r0, r1, t); });
    });
    return {gx, at::Tensor(), at::Tensor(), at::Tensor()};
  }
};

}  // namespace

// A new tensor, or null with the message in `equibench_last_error` (ffi.h).
extern "C" at::Tensor* equibench_conv_taps(at::Tensor* x, int64_t k, int64_t stride, int64_t padding) {
  return guarded([&] { return ConvTaps::apply(*x, k, stride, padding); });
}
