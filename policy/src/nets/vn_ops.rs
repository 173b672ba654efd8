//! The vector-neuron operators in libtorch's own operations: norms, normalisation and
//! the activation along a direction. The layers (`vn`) build on them, and the fused
//! kernels (`fused`) are tested against them and fall back to them off the CPU, so
//! both modules read them here rather than one another.

use tch::{Kind, Tensor};

/// `|x|` along `dim`, kept; as `√max(Σx², 1e-24)`, so the gradient at zero is
/// zero rather than NaN. (libtorch's `norm` over a short middle axis is ~50×
/// slower than this at the encoder's shapes.)
pub fn vector_norm(x: &Tensor, dim: i64) -> Tensor {
    x.square().sum_dim_intlist(dim, true, None::<Kind>).clamp_min(1e-24).sqrt()
}

/// `x / max(|x|, 1e-12)` along `dim` (PyTorch's `F.normalize`).
pub fn normalize(x: &Tensor, dim: i64) -> Tensor {
    x * x.square().sum_dim_intlist(dim, true, None::<Kind>).clamp_min(1e-24).rsqrt()
}

/// The activation applied along the learned direction.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Act {
    /// The encoder's (EquiBot: LeakyReLU with slope 0).
    Relu,
    /// The noise head's.
    Mish,
}

impl Act {
    fn apply(self, x: &Tensor) -> Tensor {
        match self {
            Act::Relu => x.relu(),
            Act::Mish => x.mish(),
        }
    }
}

/// The activation of `x` along directions `k` (same shape, vectors on axis `dim`), per
/// channel: `x + k̂·(act(a) − a)` with `a = x·k̂`, `k̂ = k / max(|k|, 1e-12)`, in
/// libtorch's operators (on a CPU the layers run it as one kernel,
/// `fused::vn_act_along`).
pub fn act_along(x: &Tensor, k: &Tensor, dim: i64, act: Act) -> Tensor {
    let inv_norm = (k * k).sum_dim_intlist(dim, true, None::<Kind>).clamp_min(1e-24).rsqrt();
    let along = (x * k).sum_dim_intlist(dim, true, None::<Kind>) * &inv_norm;
    x + k * ((act.apply(&along) - &along) * inv_norm)
}
