//! The masked L1 that `L_mut`, the mono auxiliary and the MDR-less read-out share.

use burn::tensor::Tensor;

/// Mean of `|pred − gt|` over pixels with mask > 0.5; 0 without one. Masked pixels contribute neither value nor
/// gradient, whatever `pred` holds there (NaN included).
///
/// `pred`, `depth_gt`, `mask`: `[B, H, W]` `-> [1]`.
pub fn masked_l1(pred: Tensor<3>, depth_gt: Tensor<3>, mask: Tensor<3>) -> Tensor<1> {
    let valid = mask.greater_elem(0.5);
    let count = valid.clone().float().sum().clamp_min(1.0);
    let invalid = valid.bool_not();
    // Fill before and after the abs: a NaN prediction at a masked pixel must not reach the sum or the gradient.
    let diff = (pred.mask_fill(invalid.clone(), 0.0) - depth_gt.detach().mask_fill(invalid.clone(), 0.0)).abs();
    diff.mask_fill(invalid, 0.0).sum() / count
}
