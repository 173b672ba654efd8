//! ET-SEED's diffusion on SE(3) (paper §3.3 and appendix; built on [`crate::lie`]).
//!
//! Steps are numbered as in the paper, `k = 1 ..= K`; step `k` uses the squared-cosine
//! schedule's entry `k − 1` (ᾱ_k = `alphas_cumprod[k − 1]`), so `k = 1` is the least
//! noisy. Poses are `[..., 4, 4]`, twists `(u, ω)` as everywhere in the crate.
//!
//! - Noising: `H^k = Exp(γ ⊙ √(1 − ᾱ_k) ε) · F(√ᾱ_k; H⁰, I)`, with
//!   `F(s; H⁰, I) = Exp((1 − s)·Log(H⁰⁻¹))·H⁰` (which is `Exp(s·Log H⁰)`) and
//!   `γ = (σ_t, σ_t, σ_t, σ_r, σ_r, σ_r)`, the official 0.03 m and 0.05 rad.
//! - The network predicts the relative transform `Ĥ^{k→0} ≈ H⁰ (H^k)⁻¹`; the loss is
//!   the mean rotation angle plus the mean translation error (L2, not squared) of
//!   the prediction against that target, weighted 1:1, as the official code.
//! - Sampling (Algorithm 2): from `H^K = I`, for `k = K … 2`,
//!   `H^{k−1} = Exp(λ₀ Log(Ĥ^{k→0} H^k) + λ₁ Log(H^k))`; the last step is `H⁰ = Ĥ^{1→0} H¹`.
//!   λ₀, λ₁ are the DDPM posterior-mean coefficients (Ho et al., eq. 7) that the paper
//!   cites: `λ₀ = β_k √ᾱ_{k−1} / (1 − ᾱ_k)`, `λ₁ = √α_k (1 − ᾱ_{k−1}) / (1 − ᾱ_k)`.
//!   The official code writes `√ᾱ_k` for `√α_k` in λ₁; we follow the paper and the
//!   posterior it derives from (with `√ᾱ_k` the update shrinks `H^k` toward the identity
//!   at every step, far more than the forward process put in).

use crate::diffusion::Schedule;
use crate::lie;
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Se3DiffusionConfig {
    /// K.
    pub steps: usize,
    /// γ on the rotation part (rad) and on the translation part (m).
    pub rotation_scale: f64,
    pub translation_scale: f64,
}

#[derive(Debug, Clone)]
pub struct Se3Diffusion {
    pub config: Se3DiffusionConfig,
    pub schedule: Schedule,
}

impl Se3Diffusion {
    pub fn new(config: Se3DiffusionConfig) -> Self {
        Self { schedule: Schedule::squared_cosine(config.steps), config }
    }

    /// ᾱ_k for `k = 1 ..= K`; ᾱ₀ = 1.
    pub fn alpha_bar(&self, k: usize) -> f64 {
        if k == 0 { 1.0 } else { self.schedule.alphas_cumprod[k - 1] }
    }

    /// γ as a `[6]` twist scale, in `like`'s dtype and device.
    fn gamma(&self, like: &Tensor) -> Tensor {
        let (t, r) = (self.config.translation_scale, self.config.rotation_scale);
        Tensor::from_slice(&[t, t, t, r, r, r]).to_kind(like.kind()).to_device(like.device())
    }

    /// `H^k` of clean poses `h0 [B, ..., 4, 4]` with standard-normal `eps [B, ..., 6]`,
    /// at steps `k [B]` (one per batch element, each in 1 ..= K).
    pub fn add_noise(&self, h0: &Tensor, eps: &Tensor, k: &[usize]) -> Tensor {
        let b = k.len() as i64;
        let extra = h0.dim() - 3; // axes between the batch and the 4 × 4
        let per = |f: &dyn Fn(f64) -> f64| {
            let v: Vec<f64> = k.iter().map(|&k| f(self.alpha_bar(k))).collect();
            let mut shape = vec![b];
            shape.extend(std::iter::repeat_n(1, extra));
            Tensor::from_slice(&v).to_kind(h0.kind()).to_device(h0.device()).reshape(shape)
        };
        let s = per(&|a| a.sqrt());
        let identity = lie::identity(&h0.size()[..h0.dim() - 2], (h0.kind(), h0.device()));
        let interpolated = lie::interpolate(&(1.0 - s), h0, &identity);
        let spread = per(&|a| (1.0 - a).sqrt()).unsqueeze(-1);
        lie::compose(&lie::exp(&(eps * self.gamma(eps) * spread)), &interpolated)
    }

    /// What the network is trained to predict: `H⁰ (H^k)⁻¹`.
    pub fn target(h0: &Tensor, hk: &Tensor) -> Tensor {
        lie::compose(h0, &lie::inverse(hk))
    }

    /// Mean rotation angle + mean translation error of `predicted` against `target`
    /// (both `[..., 4, 4]`); a scalar.
    pub fn loss(predicted: &Tensor, target: &Tensor) -> Tensor {
        let (angle, shift) = Self::errors(predicted, target);
        angle.mean(angle.kind()) + shift.mean(shift.kind())
    }

    /// Per pose `[...]`, the rotation angle and the translation error of `predicted`
    /// against `target` (each norm floored at 1e-15, so that its gradient stays finite).
    pub fn errors(predicted: &Tensor, target: &Tensor) -> (Tensor, Tensor) {
        let (rp, tp) = lie::to_rt(predicted);
        let (rt, tt) = lie::to_rt(target);
        let w = lie::so3_log(&rt.transpose(-1, -2).matmul(&rp));
        let angle = w.square().sum_dim_intlist(-1, false, None::<Kind>).clamp_min(1e-30).sqrt();
        let shift = (tp - tt).square().sum_dim_intlist(-1, false, None::<Kind>).clamp_min(1e-30).sqrt();
        (angle, shift)
    }

    /// `(λ₀, λ₁)` of step `k` (2 ..= K).
    pub fn coefficients(&self, k: usize) -> (f64, f64) {
        assert!((2..=self.config.steps).contains(&k), "invariant steps are 2 ..= K, not {k}");
        let (abar, abar_prev) = (self.alpha_bar(k), self.alpha_bar(k - 1));
        let beta = self.schedule.betas[k - 1];
        let l0 = beta * abar_prev.sqrt() / (1.0 - abar);
        let l1 = (1.0 - beta).sqrt() * (1.0 - abar_prev) / (1.0 - abar);
        (l0, l1)
    }

    /// One invariant denoising step `k → k − 1` of poses `hk [..., 4, 4]` given the
    /// network's relative prediction `relative [..., 4, 4]` (Algorithm 2).
    pub fn step(&self, relative: &Tensor, hk: &Tensor, k: usize) -> Tensor {
        let (l0, l1) = self.coefficients(k);
        let h0 = lie::compose(relative, hk);
        lie::exp(&(lie::log(&h0) * l0 + lie::log(hk) * l1))
    }

    /// Algorithm 2 from `h` = H^K `[..., 4, 4]`: `predict(k, H^k)` gives Ĥ^{k→0} for
    /// k = K … 2 (the invariant steps) and, at k = 1, Ĥ^{1→0} with the grippers (the
    /// equivariant step); returns H⁰ and those grippers.
    pub fn sample(
        &self,
        mut h: Tensor,
        mut predict: impl FnMut(usize, &Tensor) -> (Tensor, Option<Tensor>),
    ) -> (Tensor, Tensor) {
        for k in (2..=self.config.steps).rev() {
            let (relative, _) = predict(k, &h);
            h = self.step(&relative, &h, k);
        }
        let (relative, grippers) = predict(1, &h);
        (Self::last_step(&relative, &h), grippers.expect("the last step gives the grippers"))
    }

    /// The last (equivariant) step: `H⁰ = Ĥ^{1→0} H¹`.
    pub fn last_step(relative: &Tensor, h1: &Tensor) -> Tensor {
        lie::compose(relative, h1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    const F64: (Kind, Device) = (Kind::Double, Device::Cpu);

    fn diffusion() -> Se3Diffusion {
        Se3Diffusion::new(Se3DiffusionConfig { steps: 100, rotation_scale: 0.05, translation_scale: 0.03 })
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> f64 {
        (a - b).abs().max().double_value(&[])
    }

    #[test]
    fn noising_interpolates_toward_the_identity_then_perturbs() {
        let d = diffusion();
        let xi = crate::random::TestDraws::new(0).randn(&[3, 5, 6]) * 0.5;
        let h0 = lie::exp(&xi);
        let k = [1usize, 40, 100];
        // Without noise, H^k = Exp(√ᾱ_k · Log H⁰).
        let clean = d.add_noise(&h0, &Tensor::zeros([3, 5, 6], F64), &k);
        for (i, &k) in k.iter().enumerate() {
            let want = lie::exp(&(xi.get(i as i64) * d.alpha_bar(k).sqrt()));
            assert!(max_diff(&clean.get(i as i64), &want) < 1e-10, "k = {k}");
        }
        // The noise enters on the left, scaled by γ √(1 − ᾱ_k).
        let eps = Tensor::randn([3, 5, 6], F64);
        let noisy = d.add_noise(&h0, &eps, &k);
        let applied = lie::log(&lie::compose(&noisy, &lie::inverse(&clean)));
        for (i, &k) in k.iter().enumerate() {
            let g = Tensor::from_slice(&[0.03, 0.03, 0.03, 0.05, 0.05, 0.05]) * (1.0 - d.alpha_bar(k)).sqrt();
            assert!(max_diff(&applied.get(i as i64), &(eps.get(i as i64) * g)) < 1e-9);
        }
        // The target undoes the noise exactly.
        let target = Se3Diffusion::target(&h0, &noisy);
        assert!(max_diff(&Se3Diffusion::last_step(&target, &noisy), &h0) < 1e-10);
        assert!(Se3Diffusion::loss(&target, &target).double_value(&[]) < 1e-12);
    }

    #[test]
    fn on_translations_the_step_is_the_ddpm_posterior_mean() {
        // Translations commute: Log is the translation itself, and the update must be
        // c₀ x̂₀ + c₁ x_k with Ho et al.'s eq. 7 coefficients.
        let d = diffusion();
        let pose = |t: [f64; 3]| lie::from_rt(&Tensor::eye(3, F64), &Tensor::from_slice(&t));
        let (x0, xk) = ([0.2, -0.1, 0.4], [0.05, 0.3, -0.2]);
        let k = 37;
        let relative = Se3Diffusion::target(&pose(x0), &pose(xk));
        let next = d.step(&relative, &pose(xk), k);
        let (ab, abp, b) = (d.alpha_bar(k), d.alpha_bar(k - 1), d.schedule.betas[k - 1]);
        let (c0, c1) = (abp.sqrt() * b / (1.0 - ab), (1.0 - b).sqrt() * (1.0 - abp) / (1.0 - ab));
        let want: Vec<f64> = (0..3).map(|i| c0 * x0[i] + c1 * xk[i]).collect();
        assert!(max_diff(&lie::to_rt(&next).1, &Tensor::from_slice(&want)) < 1e-12);
        // Loss of a known error: 0.1 rad about z and 2 cm.
        let off = lie::exp(&Tensor::from_slice(&[0.02, 0.0, 0.0, 0.0, 0.0, 0.1]));
        let l = Se3Diffusion::loss(&lie::compose(&off, &pose(x0)), &pose(x0)).double_value(&[]);
        let shift = lie::to_rt(&lie::compose(&off, &pose(x0))).1 - Tensor::from_slice(&x0);
        let want = 0.1 + shift.square().sum(Kind::Double).sqrt().double_value(&[]);
        assert!((l - want).abs() < 1e-6, "{l} vs {want}");
    }
}
