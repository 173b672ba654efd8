// The radial network of an SE(3)-Transformer convolution that keeps only its input
// and parameters for backward and runs itself again there: on a graph of half a
// million edges (ET-SEED's `paper` network at its batch of 32) the four hidden
// activations of each of a network's radial nets are most of what a training step
// would keep (see `policy::nets::se3t::Graph::recompute_radial`).
//
//   w = Linear₂(ReLU(LN₁(Linear₁(ReLU(LN₀(Linear₀(|x|)))))))
//
// with the operators `tch::nn` runs for the same layers, so that both ways give the
// same numbers.
#include <ATen/ATen.h>
#include <torch/csrc/autograd/autograd.h>
#include <torch/csrc/autograd/custom_function.h>
#include "ffi.h"

namespace {

using torch::autograd::AutogradContext;
using torch::autograd::variable_list;

// p = (Linear₀ weight, bias, LN₀ weight, bias, Linear₁ …, LN₁ …, Linear₂ weight, bias).
at::Tensor radial(const at::Tensor& length, const std::vector<at::Tensor>& p) {
  const int64_t hidden = p[0].size(0);
  at::Tensor h = at::relu(at::layer_norm(at::linear(length, p[0], p[1]), {hidden}, p[2], p[3], 1e-5));
  h = at::relu(at::layer_norm(at::linear(h, p[4], p[5]), {hidden}, p[6], p[7], 1e-5));
  return at::linear(h, p[8], p[9]);
}

constexpr size_t kParameters = 10;

struct RecomputedRadial : public torch::autograd::Function<RecomputedRadial> {
  static at::Tensor forward(AutogradContext* ctx, const at::Tensor& length, const at::Tensor& p0,
                            const at::Tensor& p1, const at::Tensor& p2, const at::Tensor& p3, const at::Tensor& p4,
                            const at::Tensor& p5, const at::Tensor& p6, const at::Tensor& p7, const at::Tensor& p8,
                            const at::Tensor& p9) {
    ctx->save_for_backward({length, p0, p1, p2, p3, p4, p5, p6, p7, p8, p9});
    return radial(length, {p0, p1, p2, p3, p4, p5, p6, p7, p8, p9});
  }

  // The network again, on detached copies of its parameters, with autograd on; its
  // gradients are theirs. First-order only, as the contraction's.
  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    const auto saved = ctx->get_saved_variables();
    std::vector<at::Tensor> p;
    for (size_t i = 1; i <= kParameters; ++i) p.push_back(saved[i].detach().requires_grad_(true));
    at::Tensor w;
    {
      at::AutoGradMode on(true);
      w = radial(saved[0].detach(), p);
    }
    const variable_list g = torch::autograd::grad({w}, p, {grads[0]});
    variable_list out{at::Tensor()};
    out.insert(out.end(), g.begin(), g.end());
    return out;
  }
};

}  // namespace

// A new tensor, or null with the message in `equibench_last_error` (ffi.h). Where
// autograd is off (a plan) there is nothing to keep, and the network just runs.
extern "C" at::Tensor* equibench_recomputed_radial(at::Tensor* length, at::Tensor** p, int64_t count) {
  return guarded([&] {
    TORCH_CHECK(count == static_cast<int64_t>(kParameters), "recomputed_radial: ", kParameters,
                " parameters, got ", count);
    std::vector<at::Tensor> ps;
    for (int64_t i = 0; i < count; ++i) {
      TORCH_CHECK(p[i]->defined(), "recomputed_radial: parameter ", i, " is undefined (a layer without bias?)");
      ps.push_back(*p[i]);
    }
    if (!at::GradMode::is_enabled()) return radial(*length, ps);
    return RecomputedRadial::apply(*length, ps[0], ps[1], ps[2], ps[3], ps[4], ps[5], ps[6], ps[7], ps[8], ps[9]);
  });
}
