//! `[optim]` and `[optim.schedule]`: optimizer, epochs, batch size, accumulation, clipping and the learning-rate
//! schedule (the recipes of paper §IV-A; its optimiser, learning rate and milestones are in commented-out lines
//! of the paper's source, DESIGN.md "Choices").

use serde::{Deserialize, Serialize};

use crate::error::FieldError;

common::settings! {
/// `[optim]`.
pub struct OptimConfig {
    /// `adam` or `adamw`.
    pub optimizer: OptimizerKind = Default::default() => with_optimizer,
    /// Peak learning rate.
    pub lr: f64 => with_lr,
    /// Adam β₁.
    pub beta1: f32 = default_beta1() => with_beta1,
    /// Adam β₂.
    pub beta2: f32 = default_beta2() => with_beta2,
    /// Adam ε.
    pub epsilon: f32 = default_epsilon() => with_epsilon,
    /// Weight decay (L2 for Adam, decoupled for AdamW).
    pub weight_decay: f32 = Default::default() => with_weight_decay,
    /// Epochs over the training set.
    pub epochs: usize => with_epochs,
    /// Samples per optimizer step on each device, before accumulation.
    pub batch_size: usize => with_batch_size,
    /// Batches whose gradients are summed (and averaged) into one optimizer step.
    pub grad_accumulation: usize = one() => with_grad_accumulation,
    /// Clip the global L2 norm of all gradients to this value (PyTorch's `clip_grad_norm_`); absent = off.
    pub grad_clip_norm: Option<f64> = Default::default() => with_grad_clip_norm,
    /// Stop after this many optimizer steps even if epochs remain (short runs and tests); absent = no limit.
    pub max_steps: Option<u64> = Default::default() => with_max_steps,
    /// Learning-rate schedule.
    pub schedule: ScheduleConfig = Default::default() => with_schedule,
}
}

fn default_beta1() -> f32 {
    0.9
}
fn default_beta2() -> f32 {
    0.999
}
fn default_epsilon() -> f32 {
    1e-8
}
fn one() -> usize {
    1
}

/// Which optimizer.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OptimizerKind {
    /// Adam (the paper's recipe: a commented-out line of §IV-A in the paper's source).
    #[default]
    Adam,
    /// AdamW (decoupled weight decay).
    Adamw,
}

common::settings! {
/// `[optim.schedule]`: warm-up, then constant, multi-step decay at epoch milestones, or cosine.
pub struct ScheduleConfig {
    /// `constant`, `multistep` or `cosine`.
    pub kind: ScheduleKind = ScheduleKind::Constant => with_kind,
    /// Linear warm-up steps from `warmup_start_factor·lr` to `lr` (MonoMVSNet: 500); 0 = none.
    pub warmup_steps: u64 = Default::default() => with_warmup_steps,
    /// The warm-up's starting fraction of `lr`.
    pub warmup_start_factor: f64 = default_warmup_start() => with_warmup_start_factor,
    /// `multistep`: epochs at whose start the lr is multiplied by `gamma` (DTU 4, 6, 8: a commented-out line of the
    /// paper's source).
    pub milestones: Vec<usize> = Default::default() => with_milestones,
    /// `multistep`: the decay factor (0.5: a commented-out line of the paper's source).
    pub gamma: f64 = default_gamma() => with_gamma,
    /// `cosine`: the final learning rate.
    pub min_lr: f64 = Default::default() => with_min_lr,
}
}

fn default_warmup_start() -> f64 {
    0.001
}
fn default_gamma() -> f64 {
    0.5
}

/// The schedule after warm-up.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScheduleKind {
    /// Constant `lr`.
    #[default]
    Constant,
    /// `lr·gamma^(milestones passed)`.
    Multistep,
    /// Cosine annealing from `lr` to `min_lr` over the remaining steps.
    Cosine,
}

impl OptimConfig {
    /// Checks every number and the schedule's consistency; errors name the field as `optim.<field>`.
    pub fn validate(&self) -> Result<(), FieldError> {
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return Err(FieldError::new("optim.lr", format!("must be a finite number > 0, got {}", self.lr)));
        }
        for (name, b) in [("beta1", self.beta1), ("beta2", self.beta2)] {
            if !(0.0..1.0).contains(&b) {
                return Err(FieldError::new(format!("optim.{name}"), format!("must lie in [0, 1), got {b}")));
            }
        }
        if !(self.epsilon.is_finite() && self.epsilon > 0.0) {
            return Err(FieldError::new("optim.epsilon", format!("must be > 0, got {}", self.epsilon)));
        }
        if !(self.weight_decay.is_finite() && self.weight_decay >= 0.0) {
            return Err(FieldError::new("optim.weight_decay", format!("must be ≥ 0, got {}", self.weight_decay)));
        }
        if self.epochs == 0 {
            return Err(FieldError::new("optim.epochs", "must be ≥ 1"));
        }
        if self.batch_size == 0 {
            return Err(FieldError::new("optim.batch_size", "must be ≥ 1"));
        }
        if self.grad_accumulation == 0 {
            return Err(FieldError::new("optim.grad_accumulation", "must be ≥ 1"));
        }
        if let Some(c) = self.grad_clip_norm
            && !(c.is_finite() && c > 0.0)
        {
            return Err(FieldError::new(
                "optim.grad_clip_norm",
                format!("must be > 0 (remove the key to switch clipping off), got {c}"),
            ));
        }
        if self.max_steps == Some(0) {
            return Err(FieldError::new("optim.max_steps", "must be ≥ 1 (remove the key for no limit)"));
        }
        let s = &self.schedule;
        if !(s.warmup_start_factor > 0.0 && s.warmup_start_factor <= 1.0) {
            return Err(FieldError::new(
                "optim.schedule.warmup_start_factor",
                format!("must lie in (0, 1], got {}", s.warmup_start_factor),
            ));
        }
        match s.kind {
            ScheduleKind::Multistep => {
                if s.milestones.is_empty() {
                    return Err(FieldError::new(
                        "optim.schedule.milestones",
                        "must list at least one epoch for `multistep`",
                    ));
                }
                if s.milestones.windows(2).any(|w| w[0] >= w[1]) || s.milestones[0] == 0 {
                    return Err(FieldError::new(
                        "optim.schedule.milestones",
                        format!("must be increasing epochs ≥ 1, got {:?}", s.milestones),
                    ));
                }
                if !(s.gamma > 0.0 && s.gamma <= 1.0) {
                    return Err(FieldError::new(
                        "optim.schedule.gamma",
                        format!("must lie in (0, 1], got {}", s.gamma),
                    ));
                }
            }
            ScheduleKind::Cosine => {
                if !(s.min_lr >= 0.0 && s.min_lr < self.lr) {
                    return Err(FieldError::new(
                        "optim.schedule.min_lr",
                        format!("must lie in [0, optim.lr), got {}", s.min_lr),
                    ));
                }
            }
            ScheduleKind::Constant => {}
        }
        Ok(())
    }
}
