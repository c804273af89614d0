//! The training losses of paper §III-C, all in dataset units:
//! `L_total = Σ_l w_l (L_CE + λ_mut·L_mut + λ_ord·L_ord [+ λ_mono·L_mono])`.

pub mod cross_entropy;
pub mod l1;
pub mod mutual;
pub mod ordinal;

use burn::tensor::Tensor;
use model::{CascadeOutput, StageOutput};
use rand::Rng;
use serde::{Deserialize, Serialize};

pub use cross_entropy::cross_entropy_loss;
pub use l1::masked_l1;
pub use mutual::mutual_loss;
pub use ordinal::{PixelPairs, ordinal_loss, sample_pairs};

use crate::config::LossConfig;

/// One stage's loss terms, each `[1]` (unweighted; the total applies λ and w_l).
#[derive(Clone, Debug)]
pub struct StageLosses {
    /// L_CE on the probability volume.
    pub ce: Tensor<1>,
    /// L_mut on the MDR iterates (on the stage's final depth when MDR is off).
    pub mutual: Tensor<1>,
    /// L_ord on the stage's final D_mvs.
    pub ordinal: Tensor<1>,
    /// The auxiliary L1 on D_k^mono (decayed like L_mut); zero without MDR iterates.
    pub mono: Tensor<1>,
}

/// All loss terms of a forward pass.
#[derive(Clone, Debug)]
pub struct LossBreakdown {
    /// Stages 1..4.
    pub stages: Vec<StageLosses>,
    /// `[1]`, L_total.
    pub total: Tensor<1>,
}

/// Host copy of a [`LossBreakdown`] for logging.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LossValues {
    /// L_total.
    pub total: f32,
    /// Per stage: (ce, mutual, ordinal, mono).
    pub stages: Vec<[f32; 4]>,
}

impl LossBreakdown {
    /// Reads every term back in one transfer.
    pub fn values(&self) -> LossValues {
        let mut all = vec![self.total.clone()];
        for s in &self.stages {
            all.extend([s.ce.clone(), s.mutual.clone(), s.ordinal.clone(), s.mono.clone()]);
        }
        let v: Vec<f32> = Tensor::cat(all, 0).to_data().try_to_vec_as::<f32>().unwrap_or_default();
        let stages = v[1..].chunks(4).map(|c| [c[0], c[1], c[2], c[3]]).collect();
        LossValues { total: v[0], stages }
    }
}

/// The four stages' losses and their weighted sum.
///
/// `depth_gt[l]`, `mask[l]`: `[B, H_l, W_l]` per stage (nearest-downsampled GT, mask 0/1). `rng` draws the L_ord
/// pairs (only when λ_ord > 0).
pub fn cascade_loss(
    output: &CascadeOutput,
    depth_gt: &[Tensor<3>],
    mask: &[Tensor<3>],
    config: &LossConfig,
    rng: &mut impl Rng,
) -> LossBreakdown {
    let mut stages = Vec::with_capacity(output.stages.len());
    let mut total: Option<Tensor<1>> = None;
    for (l, stage) in output.stages.iter().enumerate() {
        let losses = stage_loss(stage, depth_gt[l].clone(), mask[l].clone(), config, rng);
        let mut sum = losses.ce.clone() + losses.mutual.clone() * config.lambda_mut;
        if config.lambda_ord > 0.0 {
            sum = sum + losses.ordinal.clone() * config.lambda_ord;
        }
        if config.lambda_mono > 0.0 {
            sum = sum + losses.mono.clone() * config.lambda_mono;
        }
        let sum = sum * config.stage_weights[l];
        total = Some(match total {
            Some(t) => t + sum,
            None => sum,
        });
        stages.push(losses);
    }
    LossBreakdown { stages, total: total.expect("the cascade has stages") }
}

/// The loss terms of one stage (unweighted).
pub fn stage_loss(
    stage: &StageOutput,
    depth_gt: Tensor<3>,
    mask: Tensor<3>,
    config: &LossConfig,
    rng: &mut impl Rng,
) -> StageLosses {
    let ce = cross_entropy_loss(stage.logits.clone(), stage.hypotheses.clone(), depth_gt.clone(), mask.clone());
    let (mutual, mono) = match &stage.mdr {
        Some(trace) if !trace.mvs.is_empty() => {
            let mutual =
                mutual_loss(&trace.mvs, depth_gt.clone(), mask.clone(), config.mutual_decay, config.mutual_form);
            let mono = if trace.mono.is_empty() {
                zeros_like_loss(&ce)
            } else {
                mutual_loss(&trace.mono, depth_gt.clone(), mask.clone(), config.mutual_decay, config.mutual_form)
            };
            (mutual, mono)
        }
        // Without MDR the final iterate is the stage's own depth (its read-out).
        _ => (masked_l1(stage.depth.clone(), depth_gt.clone(), mask.clone()), zeros_like_loss(&ce)),
    };
    let ordinal = if config.lambda_ord > 0.0 {
        let [b, _, _] = depth_gt.dims();
        let gt_host: Vec<f32> = depth_gt.to_data().try_to_vec_as::<f32>().unwrap_or_default();
        let mask_host: Vec<f32> = mask.to_data().try_to_vec_as::<f32>().unwrap_or_default();
        let pairs = sample_pairs(&gt_host, &mask_host, b, config.ordinal_pairs, rng);
        ordinal_loss(stage.depth.clone(), &pairs)
    } else {
        zeros_like_loss(&ce)
    };
    StageLosses { ce, mutual, ordinal, mono }
}

fn zeros_like_loss(like: &Tensor<1>) -> Tensor<1> {
    Tensor::zeros([1], &like.device())
}

#[cfg(test)]
mod tests;
