//! What every method's preset shares: the size presets, the training schedule
//! (optimiser, EMA, DP3+Aug's augmentation) and the schedules of the sizes. It sits
//! below the methods, which build their presets from it, and below the registry
//! (`config`), which names the methods.

use crate::horizons::Horizons;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// Network and training sizes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Size {
    /// Trains in minutes on a 2-core CPU.
    Small,
    /// `small`'s schedule with networks between `small`'s and the official ones (each
    /// method's widths and points doubled, capped at the official): the size axis of a
    /// task's budget, one change from `small`.
    Medium,
    /// The official code's sizes and schedule (for a GPU).
    Paper,
}

impl Size {
    pub const ALL: [Size; 3] = [Size::Small, Size::Medium, Size::Paper];

    pub fn as_str(self) -> &'static str {
        match self {
            Size::Small => "small",
            Size::Medium => "medium",
            Size::Paper => "paper",
        }
    }
}

impl fmt::Display for Size {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.pad(self.as_str())
    }
}

impl FromStr for Size {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Size::ALL
            .into_iter()
            .find(|m| m.as_str() == s)
            .ok_or_else(|| format!("unknown size '{s}' (expected small, medium or paper)"))
    }
}

/// DP3+Aug's augmentation: each training sample is turned about x, y and z by
/// angles uniform in [0, `max_angle`] (about the world origin, where task frames
/// are centred) and shifted by a Gaussian offset — applied alike to the cloud,
/// the state and the actions. The offset's scale, the training clouds' extent, is
/// fitted on the data (`data::Fitted::workspace_size`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AugmentConfig {
    /// Radians (the paper: 90°).
    pub max_angle: f64,
    /// Offset standard deviation as a fraction of the workspace size (the paper: 10%).
    pub offset_fraction: f64,
}

/// Exponential moving average of the weights, as Diffusion Policy's `EMAModel`:
/// decay = min(max_decay, 1 − (1 + step)^−power).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EmaConfig {
    pub power: f64,
    pub max_decay: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    pub steps: usize,
    pub batch: usize,
    pub lr: f64,
    pub betas: (f64, f64),
    pub weight_decay: f64,
    /// Linear warm-up steps before the cosine decay.
    pub warmup: usize,
    /// Gradient clipping by global norm; `None` trains unclipped (the official DP3).
    pub grad_clip: Option<f64>,
    /// `None` evaluates the trained weights themselves.
    pub ema: Option<EmaConfig>,
    pub augment: Option<AugmentConfig>,
    /// A checkpoint every this many steps (and at the end).
    pub checkpoint_every: usize,
}

impl TrainConfig {
    /// The official codes' schedule: 30 000 steps of AdamW (betas 0.95/0.999, weight
    /// decay 1e-6) with 500 warm-up steps, unclipped, with or without Diffusion
    /// Policy's EMA (power 0.75, up to 0.9999).
    pub fn paper(batch: usize, lr: f64, ema: bool) -> Self {
        Self {
            steps: 30_000,
            batch,
            lr,
            betas: (0.95, 0.999),
            weight_decay: 1e-6,
            warmup: 500,
            grad_clip: None,
            ema: ema.then_some(EmaConfig { power: 0.75, max_decay: 0.9999 }),
            augment: None,
            checkpoint_every: 2_000,
        }
    }

    /// What `small` trains every method with: 6000 steps of batch 32 at a learning
    /// rate raised for the short run, clipped gradients, a shorter EMA.
    pub fn small() -> Self {
        Self {
            steps: 6_000,
            batch: 32,
            lr: 3e-4,
            betas: (0.95, 0.999),
            weight_decay: 1e-6,
            warmup: 200,
            grad_clip: Some(1.0),
            ema: Some(EmaConfig { power: 0.75, max_decay: 0.999 }),
            augment: None,
            checkpoint_every: 500,
        }
    }
}

/// A method's preset at one size: its horizons, its network `M`, its schedule.
#[derive(Debug, Clone, PartialEq)]
pub struct Preset<M> {
    pub horizons: Horizons,
    pub model: M,
    pub train: TrainConfig,
}
