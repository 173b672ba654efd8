//! Euclidean diffusion: the squared-cosine noise schedule, DDPM (training and
//! sampling) and DDIM (sampling), with the formulas of the `diffusers` schedulers
//! that Diffusion Policy, DP3 and EquiBot call (`DDPMScheduler` with
//! `variance_type = fixed_small`, `DDIMScheduler` with `eta = 0`, "leading"
//! timestep spacing and `steps_offset = 0`).
//!
//! Tensors are `[B, ...]`; a timestep is one integer per batch element.

use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

/// What the network predicts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Prediction {
    /// The noise that was added (`epsilon`).
    Epsilon,
    /// The clean sample (`sample`; DP3's choice).
    Sample,
}

/// A DDPM/DDIM configuration; `deny_unknown_fields` so that a typo is an error.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DiffusionConfig {
    /// Training timesteps `K`.
    pub train_steps: usize,
    /// Denoising steps at inference (DDIM), at most `train_steps`.
    pub inference_steps: usize,
    pub prediction: Prediction,
    /// Clip the predicted clean sample to [−1, 1] (the normalised range).
    pub clip_sample: bool,
    /// DDIM's last step goes to ᾱ = 1 (else to ᾱ₀).
    pub set_alpha_to_one: bool,
}

/// The squared-cosine schedule (`squaredcos_cap_v2`):
/// ᾱ(t) = cos²((t/K + 0.008)/1.008 · π/2), βₖ = min(1 − ᾱ((k+1)/K)/ᾱ(k/K), 0.999),
/// and the products ᾱₖ = ∏ᵢ≤ₖ (1 − βᵢ) that the samplers use.
#[derive(Debug, Clone, PartialEq)]
pub struct Schedule {
    pub betas: Vec<f64>,
    pub alphas_cumprod: Vec<f64>,
}

impl Schedule {
    pub fn squared_cosine(steps: usize) -> Self {
        let abar = |t: f64| ((t + 0.008) / 1.008 * std::f64::consts::FRAC_PI_2).cos().powi(2);
        let k = steps as f64;
        let betas: Vec<f64> =
            (0..steps).map(|i| (1.0 - abar((i + 1) as f64 / k) / abar(i as f64 / k)).min(0.999)).collect();
        let alphas_cumprod = betas
            .iter()
            .scan(1.0, |acc, b| {
                *acc *= 1.0 - b;
                Some(*acc)
            })
            .collect();
        Self { betas, alphas_cumprod }
    }

    pub fn steps(&self) -> usize {
        self.betas.len()
    }
}

/// DDPM and DDIM over one schedule.
#[derive(Debug, Clone)]
pub struct Diffusion {
    pub config: DiffusionConfig,
    pub schedule: Schedule,
}

/// `v[t]` per batch element, shaped `[B, 1, …, 1]` to broadcast against `like`.
fn gather(v: &[f64], t: &Tensor, like: &Tensor) -> Tensor {
    let table = Tensor::from_slice(v).to_kind(like.kind()).to_device(like.device());
    let mut shape = vec![-1i64];
    shape.extend(std::iter::repeat_n(1, like.dim() - 1));
    table.index_select(0, &t.to_device(like.device())).reshape(shape)
}

impl Diffusion {
    pub fn new(config: DiffusionConfig) -> Self {
        Self { schedule: Schedule::squared_cosine(config.train_steps), config }
    }

    /// The forward process: √ᾱₜ·x₀ + √(1 − ᾱₜ)·ε.
    pub fn add_noise(&self, x0: &Tensor, noise: &Tensor, t: &Tensor) -> Tensor {
        let ab = gather(&self.schedule.alphas_cumprod, t, x0);
        x0 * ab.sqrt() + noise * (1f64 - &ab).sqrt()
    }

    /// What the network is trained to output for (x₀, ε).
    pub fn target(&self, x0: &Tensor, noise: &Tensor) -> Tensor {
        match self.config.prediction {
            Prediction::Epsilon => noise.shallow_clone(),
            Prediction::Sample => x0.shallow_clone(),
        }
    }

    /// The clean sample and the noise implied by a network output at ᾱₜ (x₀ clipped if configured).
    fn split(&self, output: &Tensor, x: &Tensor, abar_t: f64) -> (Tensor, Tensor) {
        let (x0, eps) = self.split_unclipped(output, x, abar_t);
        (self.clip(x0), eps)
    }

    fn split_unclipped(&self, output: &Tensor, x: &Tensor, abar_t: f64) -> (Tensor, Tensor) {
        let (a, b) = (abar_t.sqrt(), (1.0 - abar_t).sqrt());
        match self.config.prediction {
            Prediction::Epsilon => ((x - output * b) / a, output.shallow_clone()),
            Prediction::Sample => (output.shallow_clone(), (x - output * a) / b),
        }
    }

    /// `clip_sample`: x₀ clamped to [−1, 1] element-wise.
    fn clip(&self, x0: Tensor) -> Tensor {
        if self.config.clip_sample { x0.clamp(-1.0, 1.0) } else { x0 }
    }

    /// DDIM's timesteps, descending: `k·(K / S)` for `k = S−1 … 0`.
    pub fn ddim_timesteps(&self) -> Vec<usize> {
        let ratio = self.config.train_steps / self.config.inference_steps;
        (0..self.config.inference_steps).rev().map(|k| k * ratio).collect()
    }

    /// One deterministic DDIM step (η = 0) from timestep `t` to `t − K/S`:
    /// x' = √ᾱ' · x̂₀ + √(1 − ᾱ') · ε̂.
    pub fn ddim_step(&self, output: &Tensor, t: usize, x: &Tensor) -> Tensor {
        let ac = &self.schedule.alphas_cumprod;
        let ratio = self.config.train_steps / self.config.inference_steps;
        let prev = if t >= ratio {
            ac[t - ratio]
        } else if self.config.set_alpha_to_one {
            1.0
        } else {
            ac[0]
        };
        let (x0, eps) = self.split(output, x, ac[t]);
        x0 * prev.sqrt() + eps * (1.0 - prev).sqrt()
    }

    /// One DDPM step from `t` to `t − 1` (posterior mean, plus `noise` scaled by the
    /// `fixed_small` standard deviation when `t > 0`).
    pub fn ddpm_step(&self, output: &Tensor, t: usize, x: &Tensor, noise: &Tensor) -> Tensor {
        self.ddpm_step_clipped(output, t, x, noise, |x0| self.clip(x0))
    }

    /// [`Self::ddpm_step`] with the predicted x̂₀ passed through `clip` instead of
    /// the configured element-wise clamp (EquiBot bounds vector norms, which keeps
    /// the step equivariant).
    pub fn ddpm_step_clipped(
        &self,
        output: &Tensor,
        t: usize,
        x: &Tensor,
        noise: &Tensor,
        clip: impl FnOnce(Tensor) -> Tensor,
    ) -> Tensor {
        let ac = &self.schedule.alphas_cumprod;
        let (abar, abar_prev) = (ac[t], if t > 0 { ac[t - 1] } else { 1.0 });
        let (alpha, beta_prod, beta_prod_prev) = (abar / abar_prev, 1.0 - abar, 1.0 - abar_prev);
        let x0 = clip(self.split_unclipped(output, x, abar).0);
        let mean =
            x0 * (abar_prev.sqrt() * (1.0 - alpha) / beta_prod) + x * (alpha.sqrt() * beta_prod_prev / beta_prod);
        if t == 0 {
            return mean;
        }
        let variance = (beta_prod_prev / beta_prod * (1.0 - alpha)).max(1e-20);
        mean + noise * variance.sqrt()
    }

    /// Uniform training timesteps `[B]` from `uniform` draws in [0, 1).
    pub fn timesteps_from_uniform(&self, uniform: &[f64]) -> Tensor {
        let k = self.config.train_steps;
        let t: Vec<i64> = uniform.iter().map(|u| ((u * k as f64) as usize).min(k - 1) as i64).collect();
        Tensor::from_slice(&t).to_kind(Kind::Int64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn diffusion(prediction: Prediction) -> Diffusion {
        Diffusion::new(DiffusionConfig {
            train_steps: 100,
            inference_steps: 10,
            prediction,
            clip_sample: true,
            set_alpha_to_one: true,
        })
    }

    #[test]
    fn squared_cosine_schedule_equals_its_closed_form() {
        let s = Schedule::squared_cosine(100);
        let f = |t: f64| ((t + 0.008) / 1.008 * std::f64::consts::FRAC_PI_2).cos().powi(2);
        // β₀ = 1 − f(0.01)/f(0), and ᾱₖ telescopes to f((k+1)/K)/f(0) while no β is capped.
        assert!((s.betas[0] - (1.0 - f(0.01) / f(0.0))).abs() < 1e-15);
        for k in [0, 10, 50, 98] {
            assert!((s.alphas_cumprod[k] - f((k + 1) as f64 / 100.0) / f(0.0)).abs() < 1e-12, "k = {k}");
        }
        // The last β is capped at 0.999 (f(1) = cos²(π/2) ≈ 0).
        assert_eq!(s.betas[99], 0.999);
        assert!(s.betas.windows(2).all(|w| w[0] < w[1]));
    }

    #[test]
    fn ddim_steps_equal_closed_form_values() {
        let d = diffusion(Prediction::Epsilon);
        assert_eq!(d.ddim_timesteps(), vec![90, 80, 70, 60, 50, 40, 30, 20, 10, 0]);
        let ac = &d.schedule.alphas_cumprod;
        let x = Tensor::from_slice(&[0.3f64, -0.2]);
        let eps = Tensor::from_slice(&[0.1f64, 0.4]);
        // Epsilon prediction at t = 50 → 40.
        let got = Vec::<f64>::try_from(d.ddim_step(&eps, 50, &x)).unwrap();
        for (i, (xi, ei)) in [(0.3, 0.1), (-0.2, 0.4)].into_iter().enumerate() {
            let x0 = ((xi - (1.0 - ac[50]).sqrt() * ei) / ac[50].sqrt()).clamp(-1.0, 1.0);
            let want = ac[40].sqrt() * x0 + (1.0 - ac[40]).sqrt() * ei;
            assert!((got[i] - want).abs() < 1e-12);
        }
        // The last step goes to ᾱ = 1: it returns the clipped x̂₀.
        let s = diffusion(Prediction::Sample);
        let out = Tensor::from_slice(&[1.7f64, -0.5]);
        assert_eq!(Vec::<f64>::try_from(s.ddim_step(&out, 0, &x)).unwrap(), vec![1.0, -0.5]);
        // Sample prediction at t = 90 → 80: ε̂ is implied by the unclipped output.
        let got = Vec::<f64>::try_from(s.ddim_step(&out, 90, &x)).unwrap();
        let eps0 = (0.3 - ac[90].sqrt() * 1.7) / (1.0 - ac[90]).sqrt();
        assert!((got[0] - (ac[80].sqrt() * 1.0 + (1.0 - ac[80]).sqrt() * eps0)).abs() < 1e-12);
    }

    #[test]
    fn ddpm_step_equals_the_posterior_mean_and_variance() {
        let d = diffusion(Prediction::Epsilon);
        let (ac, b) = (&d.schedule.alphas_cumprod, &d.schedule.betas);
        let x = Tensor::from_slice(&[0.3f64]);
        let eps = Tensor::from_slice(&[0.1f64]);
        let z = Tensor::from_slice(&[0.7f64]);
        let t = 30;
        let got = d.ddpm_step(&eps, t, &x, &z).double_value(&[0]);
        let x0 = (0.3 - (1.0 - ac[t]).sqrt() * 0.1) / ac[t].sqrt();
        // Ho et al. (2020), eq. 7, with 1 − αₜ = βₜ.
        let mean = ac[t - 1].sqrt() * b[t] / (1.0 - ac[t]) * x0
            + (1.0 - b[t]).sqrt() * (1.0 - ac[t - 1]) / (1.0 - ac[t]) * 0.3;
        let var = (1.0 - ac[t - 1]) / (1.0 - ac[t]) * b[t];
        assert!((got - (mean + var.sqrt() * 0.7)).abs() < 1e-12, "{got}");
        // At t = 0 no noise is added.
        let last = d.ddpm_step(&eps, 0, &x, &z).double_value(&[0]);
        assert!((last - ((0.3 - (1.0 - ac[0]).sqrt() * 0.1) / ac[0].sqrt())).abs() < 1e-12);
    }

    #[test]
    fn forward_process_and_timesteps() {
        let d = diffusion(Prediction::Sample);
        let x0 = Tensor::from_slice(&[1.0f64, 1.0]).reshape([2, 1]);
        let n = Tensor::from_slice(&[0.0f64, 1.0]).reshape([2, 1]);
        let t = Tensor::from_slice(&[0i64, 99]);
        let y = Vec::<f64>::try_from(d.add_noise(&x0, &n, &t).reshape([-1])).unwrap();
        let ac = &d.schedule.alphas_cumprod;
        assert!((y[0] - ac[0].sqrt()).abs() < 1e-12 && (y[1] - (ac[99].sqrt() + (1.0 - ac[99]).sqrt())).abs() < 1e-12);
        assert_eq!(Vec::<i64>::try_from(d.timesteps_from_uniform(&[0.0, 0.999_99, 0.5])).unwrap(), vec![0, 99, 50]);
    }
}
