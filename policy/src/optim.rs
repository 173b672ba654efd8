//! AdamW, the cosine schedule with warm-up and the EMA of the weights, written
//! here rather than taken from libtorch's C++ optimiser so that their state (the
//! moments) can be saved in a checkpoint and a resumed run continues exactly.

use crate::schedule::{EmaConfig, TrainConfig};
use tch::Tensor;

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

    /// One update of `params` from their gradients at learning rate `lr`.
    pub fn update(&mut self, params: &[(String, Tensor)], lr: f64) {
        self.step += 1;
        let (b1, b2) = self.betas;
        let bc1 = 1.0 - b1.powi(self.step as i32);
        let bc2 = 1.0 - b2.powi(self.step as i32);
        tch::no_grad(|| {
            for (i, (_, p)) in params.iter().enumerate() {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let mut p = p.shallow_clone();
                let _ = p.g_mul_scalar_(1.0 - lr * self.weight_decay);
                let _ = self.m[i].lerp_(&g, 1.0 - b1);
                let _ = self.v[i].g_mul_scalar_(b2);
                let _ = self.v[i].g_add_(&(&g * &g * (1.0 - b2)));
                let denom = (&self.v[i] / bc2).sqrt() + EPS;
                let _ = p.g_sub_(&(&self.m[i] / denom * (lr / bc1)));
            }
        });
    }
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
