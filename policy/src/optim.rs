//! AdamW, the cosine schedule with warm-up and the EMA of the weights, written
//! here rather than taken from libtorch's C++ optimiser so that their state (the
//! moments) can be saved in a checkpoint and a resumed run continues exactly.

use crate::schedule::{EmaConfig, TrainConfig};
use tch::Tensor;
use torch_sys::C_tensor;

/// Decoupled weight decay Adam (Loshchilov & Hutter), PyTorch's `AdamW` update.
#[derive(Debug)]
pub struct AdamW {
    /// First and second moments, one per parameter in the network's name order.
    pub m: Vec<Tensor>,
    pub v: Vec<Tensor>,
    /// Updates done so far.
    pub step: usize,
    betas: (f64, f64),
    weight_decay: f64,
}

const EPS: f64 = 1e-8;

impl AdamW {
    pub fn new(params: &[(String, Tensor)], cfg: &TrainConfig) -> Self {
        Self {
            m: params.iter().map(|(_, p)| p.zeros_like()).collect(),
            v: params.iter().map(|(_, p)| p.zeros_like()).collect(),
            step: 0,
            betas: cfg.betas,
            weight_decay: cfg.weight_decay,
        }
    }

    /// The moments as named tensors, `m.<name>` and `v.<name>` (what a checkpoint stores).
    pub fn named_moments(&self, params: &[(String, Tensor)]) -> Vec<(String, Tensor)> {
        params
            .iter()
            .enumerate()
            .flat_map(|(i, (n, _))| {
                [(format!("m.{n}"), self.m[i].shallow_clone()), (format!("v.{n}"), self.v[i].shallow_clone())]
            })
            .collect()
    }

    /// One update of `params` from their gradients at learning rate `lr`: on a CPU one
    /// call (`csrc/adamw.cpp`, two passes per tensor), the same bits as
    /// [`AdamW::update_with_operators`], which runs elsewhere. A refused update (a
    /// moment of another shape) panics with nothing written, the step count included.
    pub fn update(&mut self, params: &[(String, Tensor)], lr: f64) {
        if params.iter().any(|(_, p)| p.device() != tch::Device::Cpu) {
            return self.update_with_operators(params, lr);
        }
        let c = self.coefficients(lr, self.step + 1);
        let (p, m, v) = (raw(params.iter().map(|(_, p)| p)), raw(&self.m), raw(&self.v));
        assert!(p.len() == m.len() && p.len() == v.len(), "AdamW: {} parameters, {} moments", p.len(), m.len());
        // SAFETY: live tensors for the call, which writes them in place and keeps none.
        let status = unsafe { equibench_adamw(p.as_ptr(), m.as_ptr(), v.as_ptr(), p.len() as i64, &c) };
        if status != 0 {
            panic!("{}", crate::nets::fused::last_error());
        }
        self.step += 1;
    }

    /// [`AdamW::update`] with libtorch's operators (about twenty passes per tensor).
    pub fn update_with_operators(&mut self, params: &[(String, Tensor)], lr: f64) {
        self.step += 1;
        let c = self.coefficients(lr, self.step);
        tch::no_grad(|| {
            for (i, (_, p)) in params.iter().enumerate() {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let mut p = p.shallow_clone();
                let _ = p.g_mul_scalar_(c.decay);
                let _ = self.m[i].lerp_(&g, c.weight);
                let _ = self.v[i].g_mul_scalar_(c.beta2);
                let _ = self.v[i].g_add_(&(&g * &g * c.one_minus_beta2));
                let denom = (&self.v[i] / c.correction2).sqrt() + c.eps;
                let _ = p.g_sub_(&(&self.m[i] / denom * c.step));
            }
        });
    }

    /// The scalars of update number `step` (1-based), computed in f64 (the operators
    /// and the kernel cast them to the tensors' kind alike).
    fn coefficients(&self, lr: f64, step: usize) -> Coefficients {
        let (b1, b2) = self.betas;
        Coefficients {
            decay: 1.0 - lr * self.weight_decay,
            weight: 1.0 - b1,
            beta2: b2,
            one_minus_beta2: 1.0 - b2,
            correction2: 1.0 - b2.powi(step as i32),
            eps: EPS,
            step: lr / (1.0 - b1.powi(step as i32)),
        }
    }
}

/// One AdamW update's scalars: `p ← p·decay`, `m ← lerp(m, g, weight)`,
/// `v ← v·beta2 + g²·one_minus_beta2`, `p ← p − m / (sqrt(v / correction2) + eps) · step`;
/// the kernel reads them as its `Coefficients`.
#[repr(C)]
struct Coefficients {
    decay: f64,
    weight: f64,
    beta2: f64,
    one_minus_beta2: f64,
    correction2: f64,
    eps: f64,
    step: f64,
}

unsafe extern "C" {
    fn equibench_adamw(
        params: *const *mut C_tensor,
        m: *const *mut C_tensor,
        v: *const *mut C_tensor,
        count: i64,
        coefficients: *const Coefficients,
    ) -> i64;
}

/// The tensors' handles, for a kernel's call.
fn raw<'a>(tensors: impl IntoIterator<Item = &'a Tensor>) -> Vec<*mut C_tensor> {
    tensors.into_iter().map(|t| t.as_ptr() as *mut C_tensor).collect()
}

/// Scales the gradients of `params` so that their global L2 norm is at most
/// `max`; returns the norm before clipping.
pub fn clip_grad_norm(params: &[(String, Tensor)], max: f64) -> f64 {
    tch::no_grad(|| {
        let grads: Vec<Tensor> = params.iter().map(|(_, p)| p.grad()).filter(|g| g.defined()).collect();
        let norm = grads.iter().map(|g| g.square().sum(tch::Kind::Double).double_value(&[])).sum::<f64>().sqrt();
        let coef = max / (norm + 1e-6);
        if coef < 1.0 {
            for mut g in grads {
                let _ = g.g_mul_scalar_(coef);
            }
        }
        norm
    })
}

/// The learning rate at step `step` (0-based): linear warm-up to `lr`, then a
/// half cosine down to 0 at `steps` (diffusers' `get_cosine_schedule_with_warmup`).
pub fn learning_rate(cfg: &TrainConfig, step: usize) -> f64 {
    if step < cfg.warmup {
        return cfg.lr * step as f64 / cfg.warmup.max(1) as f64;
    }
    let progress = (step - cfg.warmup) as f64 / (cfg.steps.saturating_sub(cfg.warmup)).max(1) as f64;
    cfg.lr * (0.5 * (1.0 + (std::f64::consts::PI * progress).cos())).max(0.0)
}

/// The EMA decay at update `update` (0-based), as Diffusion Policy's `EMAModel`:
/// 0 for the first two updates (the average starts as a copy), then
/// min(max_decay, 1 − (1 + (update − 1))^−power).
pub fn ema_decay(cfg: &EmaConfig, update: usize) -> f64 {
    let step = update.saturating_sub(1);
    if step == 0 {
        return 0.0;
    }
    (1.0 - (1.0 + step as f64).powf(-cfg.power)).clamp(0.0, cfg.max_decay)
}

/// `ema ← decay·ema + (1 − decay)·params`, parameter by parameter (same name order).
pub fn ema_update(ema: &[(String, Tensor)], params: &[(String, Tensor)], decay: f64) {
    tch::no_grad(|| {
        for ((ne, e), (np, p)) in ema.iter().zip(params) {
            debug_assert_eq!(ne, np);
            let _ = e.shallow_clone().lerp_(p, 1.0 - decay);
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Method, RunConfig, Size};
    use tch::Kind;

    #[test]
    fn adamw_matches_its_closed_form_on_a_quadratic() {
        let mut cfg = RunConfig::preset(Method::Dp3, Size::Small).train;
        cfg.weight_decay = 0.1;
        let x = Tensor::from_slice(&[1.0f64, -2.0]).set_requires_grad(true);
        let params = vec![("x".to_string(), x.shallow_clone())];
        let mut opt = AdamW::new(&params, &cfg);
        // Loss = ½|x|², gradient = x. Step 1 of Adam moves each coordinate by lr·sign(g)
        // (m̂ = g, v̂ = g²), after the decoupled decay.
        let loss = (&x * &x).sum(Kind::Double) * 0.5;
        loss.backward();
        opt.update(&params, 0.01);
        let got = Vec::<f64>::try_from(x.detach()).unwrap();
        let want =
            [1.0 * (1.0 - 0.01 * 0.1) - 0.01 / (1.0 + EPS), -2.0 * (1.0 - 0.01 * 0.1) + 0.01 * 2.0 / (2.0 + EPS)];
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-12, "{got:?} vs {want:?}");
        }
    }

    /// Parameters of many sizes (lengths not multiples of a vector register, so that
    /// loop tails run too); [`set_gradients`] leaves the last without a gradient.
    fn parameters(kind: Kind) -> Vec<(String, Tensor)> {
        [1i64, 3, 7, 8, 9, 16, 17, 31, 33, 100, 1027, 40_000]
            .iter()
            .map(|&n| (format!("p{n}"), Tensor::randn([n], (kind, tch::Device::Cpu)).set_requires_grad(true)))
            .collect()
    }

    /// The same fresh random gradient for parameter i of every set (each set a copy of
    /// one network's parameters), the last parameter left without one. One draw for all
    /// sets: other tests draw from libtorch's global generator on other threads.
    fn set_gradients(sets: &[&[(String, Tensor)]]) {
        for i in 0..sets[0].len() - 1 {
            let g = Tensor::randn_like(&sets[0][i].1) * 3.0;
            for set in sets {
                let p = &set[i].1;
                let mut old = p.grad();
                if old.defined() {
                    let _ = old.zero_();
                }
                (p * &g).sum(p.kind()).backward();
            }
        }
    }

    #[test]
    fn the_kernel_updates_to_the_operators_bits() {
        for (kind, b1) in [(Kind::Float, 0.95), (Kind::Float, 0.3), (Kind::Double, 0.9)] {
            let mut cfg = RunConfig::preset(Method::Dp3, Size::Small).train;
            (cfg.weight_decay, cfg.betas.0) = (0.1, b1);
            let fused = parameters(kind);
            let operators: Vec<(String, Tensor)> =
                fused.iter().map(|(n, p)| (n.clone(), p.detach().copy().set_requires_grad(true))).collect();
            let (mut a, mut b) = (AdamW::new(&fused, &cfg), AdamW::new(&operators, &cfg));
            let initial = fused[1].1.detach().copy();
            for step in 0..4 {
                set_gradients(&[&fused, &operators]);
                let lr = 1e-3 * (step + 1) as f64;
                a.update(&fused, lr);
                b.update_with_operators(&operators, lr);
            }
            assert!(!fused.last().unwrap().1.grad().defined(), "the last parameter has no gradient");
            for (i, ((n, p), (_, q))) in fused.iter().zip(&operators).enumerate() {
                for (x, y, what) in [(p, q, "value"), (&a.m[i], &b.m[i], "m"), (&a.v[i], &b.v[i], "v")] {
                    assert!(x.equal(y), "{kind:?} β1 {b1}: {n}'s {what} differs by {}", (x - y).abs().max());
                }
            }
            assert!(!fused[1].1.equal(&initial), "the updates moved the parameters");
        }
    }

    #[test]
    fn the_kernel_refuses_a_moment_of_another_shape() {
        let cfg = RunConfig::preset(Method::Dp3, Size::Small).train;
        let params = parameters(Kind::Float);
        set_gradients(&[&params]);
        let mut opt = AdamW::new(&params, &cfg);
        opt.m[2] = Tensor::zeros([5], (Kind::Float, tch::Device::Cpu));
        let before = params[0].1.detach().copy();
        let message = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| opt.update(&params, 1e-3)))
            .expect_err("refused")
            .downcast_ref::<String>()
            .cloned()
            .expect("a message");
        assert!(message.contains("parameter 2's first moment"), "{message}");
        assert!(params[0].1.equal(&before), "nothing written before the refusal");
        assert_eq!(opt.step, 0, "a refused update is not counted");
    }

    #[test]
    fn schedule_and_ema_decay_follow_the_reference_formulas() {
        let mut cfg = RunConfig::preset(Method::Dp3, Size::Small).train;
        (cfg.lr, cfg.warmup, cfg.steps) = (1.0, 10, 110);
        assert_eq!(learning_rate(&cfg, 0), 0.0);
        assert!((learning_rate(&cfg, 5) - 0.5).abs() < 1e-12);
        assert!((learning_rate(&cfg, 10) - 1.0).abs() < 1e-12);
        assert!((learning_rate(&cfg, 60) - 0.5).abs() < 1e-12);
        assert!(learning_rate(&cfg, 110).abs() < 1e-12);
        let ema = EmaConfig { power: 0.75, max_decay: 0.9999 };
        assert_eq!((ema_decay(&ema, 0), ema_decay(&ema, 1)), (0.0, 0.0));
        assert!((ema_decay(&ema, 2) - (1.0 - 2f64.powf(-0.75))).abs() < 1e-15);
        assert_eq!(ema_decay(&ema, 10_000_000), 0.9999);
    }

    #[test]
    fn clipping_bounds_the_global_norm() {
        let a = Tensor::from_slice(&[3.0f32]).set_requires_grad(true);
        let b = Tensor::from_slice(&[4.0f32]).set_requires_grad(true);
        ((&a * &a + &b * &b).sum(Kind::Float) * 0.5).backward();
        let params = vec![("a".into(), a.shallow_clone()), ("b".into(), b.shallow_clone())];
        assert!((clip_grad_norm(&params, 1.0) - 5.0).abs() < 1e-6);
        assert!((a.grad().double_value(&[0]) - 0.6).abs() < 1e-6 && (b.grad().double_value(&[0]) - 0.8).abs() < 1e-6);
    }
}
