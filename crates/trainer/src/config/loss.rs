//! `[loss]`: the weights and forms of the training losses (paper §III-C); the losses themselves are in
//! `step/losses/`.

use serde::{Deserialize, Serialize};

use crate::error::FieldError;

common::settings! {
/// Loss weights and forms (config section `[loss]`).
pub struct LossConfig {
    /// λ_mut, the weight of the mutual refinement loss (paper: 0.02).
    pub lambda_mut: f64 = 0.02 => with_lambda_mut,
    /// λ_ord, the weight of the order-preserving loss (paper: 0.02; 0 switches it off).
    pub lambda_ord: f64 = 0.02 => with_lambda_ord,
    /// λ_mono, the weight of an auxiliary L1 on MDR's D_k^mono iterates (not in the paper: §III-C's losses have no
    /// such term; 0 = off, the paper's losses; DESIGN.md "Choices").
    pub lambda_mono: f64 = 0.0 => with_lambda_mono,
    /// r, the per-iterate decay of L_mut (paper: 0.9).
    pub mutual_decay: f64 = 0.9 => with_mutual_decay,
    /// `decayed` (the paper) or `final_iterate` (the ablation's "Mut off").
    pub mutual_form: MutualForm = MutualForm::Decayed => with_mutual_form,
    /// N_pair, the pixel pairs sampled per image for L_ord (§III-C names N_pair without a value; 4096 is our
    /// choice, DESIGN.md "Choices").
    pub ordinal_pairs: usize = 4096 => with_ordinal_pairs,
    /// Per-stage weights w_l of the four stages' sums (the paper: all 1).
    pub stage_weights: [f64; 4] = [1.0; 4] => with_stage_weights,
}
}

impl LossConfig {
    /// Checks every number; errors name the field as `loss.<field>`.
    pub fn validate(&self) -> Result<(), FieldError> {
        for (name, v) in
            [("lambda_mut", self.lambda_mut), ("lambda_ord", self.lambda_ord), ("lambda_mono", self.lambda_mono)]
        {
            if !(v.is_finite() && v >= 0.0) {
                return Err(FieldError::new(format!("loss.{name}"), format!("must be a finite number ≥ 0, got {v}")));
            }
        }
        if !(self.mutual_decay > 0.0 && self.mutual_decay <= 1.0) {
            return Err(FieldError::new("loss.mutual_decay", format!("must lie in (0, 1], got {}", self.mutual_decay)));
        }
        if self.lambda_ord > 0.0 && self.ordinal_pairs == 0 {
            return Err(FieldError::new("loss.ordinal_pairs", "must be ≥ 1 while loss.lambda_ord > 0"));
        }
        if let Some(w) = self.stage_weights.iter().find(|w| !(w.is_finite() && **w >= 0.0)) {
            return Err(FieldError::new("loss.stage_weights", format!("must be finite numbers ≥ 0, got {w}")));
        }
        Ok(())
    }
}

/// Which form of `L_mut` supervises the MDR iterates.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum MutualForm {
    /// `(1/K) Σ_k r^(K−k) ‖D_k − D_gt‖₁` over all K iterates (the paper's loss).
    #[default]
    Decayed,
    /// `‖D_K − D_gt‖₁` on the final iterate only: the ablation's "Mut off" (our choice: MDR would get no
    /// gradient at all otherwise, since CE acts before it).
    FinalIterate,
}
