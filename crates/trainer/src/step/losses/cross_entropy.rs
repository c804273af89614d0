//! Cross-entropy on the probability volume (paper §III-C), with the MVSFormer++ target:
//! the ground truth picks the hypothesis whose half-gap cell contains it.

use burn::tensor::activation::log_softmax;
use burn::tensor::{Bool, Int, Tensor};

/// The per-pixel CE target of one stage.
#[derive(Clone, Debug)]
pub struct CeTarget {
    /// `[B, 1, H_l, W_l]`: index of the target hypothesis along the ascending-sorted D axis.
    pub index: Tensor<4, Int>,
    /// `[B, H_l, W_l]`: mask ∧ GT inside `[d_0 − h_0, d_{D−1} + h_{D−1}]`.
    pub valid: Tensor<3, Bool>,
}

/// The MVSFormer++ target (paper §III-C): with hypotheses `d_0 < … < d_{D−1}` and half-gaps
/// `h_k = |d_{k+1} − d_k| / 2` (the last repeats `h_{D−2}`), the target bin is `#{k : d_k + h_k ≤ gt}` clamped to
/// `D − 1`; a pixel counts when its mask is set and `d_0 − h_0 ≤ gt ≤ d_{D−1} + h_{D−1}`.
///
/// `hypotheses` `[B, D, H_l, W_l]` ascending along D, `depth_gt` and `mask` `[B, H_l, W_l]` (mask 0/1).
pub fn ce_target(hypotheses: Tensor<4>, depth_gt: Tensor<3>, mask: Tensor<3>) -> CeTarget {
    let [b, d, h, w] = hypotheses.dims();
    let hyp = hypotheses.detach();
    let gt = depth_gt.detach().unsqueeze_dim::<4>(1);
    let half_gaps = if d >= 2 {
        let gaps = (hyp.clone().narrow(1, 1, d - 1) - hyp.clone().narrow(1, 0, d - 1)).abs() / 2.0;
        let last = gaps.clone().narrow(1, d - 2, 1);
        Tensor::cat(vec![gaps, last], 1)
    } else {
        // One hypothesis has no cell to speak of: every in-mask pixel at exactly that depth would be a target,
        // so a zero half-gap makes the in-range test strict.
        hyp.zeros_like()
    };
    let lo = hyp.clone().narrow(1, 0, 1) - half_gaps.clone().narrow(1, 0, 1);
    let hi = hyp.clone().narrow(1, d - 1, 1) + half_gaps.clone().narrow(1, d - 1, 1);
    let in_range = gt.clone().greater_equal(lo).bool_and(gt.clone().lower_equal(hi)).reshape([b, h, w]);
    let valid = mask.greater_elem(0.5).bool_and(in_range);
    let right_edges = hyp + half_gaps;
    let index = right_edges.lower_equal(gt.expand([b, d, h, w])).int().sum_dim(1).clamp_max((d - 1) as i64);
    CeTarget { index, valid }
}

/// `L_CE` of one stage: the mean over valid pixels of `−log softmax_D(logits)[target]`; 0 without a valid pixel.
///
/// `logits` `[B, D, H_l, W_l]` (pre-softmax), `hypotheses` `[B, D, H_l, W_l]`, `depth_gt`/`mask` `[B, H_l, W_l]`
/// `-> [1]`. Hypotheses are sorted ascending first (the logits follow the same permutation), so either order of
/// the D axis gives the same loss.
pub fn cross_entropy_loss(logits: Tensor<4>, hypotheses: Tensor<4>, depth_gt: Tensor<3>, mask: Tensor<3>) -> Tensor<1> {
    let (hypotheses, order) = hypotheses.detach().sort_with_indices(1);
    let logits = logits.gather(1, order);
    let target = ce_target(hypotheses, depth_gt, mask);
    let log_p = log_softmax(logits, 1).gather(1, target.index).squeeze_dim::<3>(1);
    let invalid = target.valid.clone().bool_not();
    let count = target.valid.float().sum().clamp_min(1.0);
    (-log_p).mask_fill(invalid, 0.0).sum() / count
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::devices;
    use burn::tensor::{Device, TensorData};

    fn t4(v: Vec<f32>, shape: [usize; 4], device: &Device) -> Tensor<4> {
        Tensor::from_data(TensorData::new(v, shape), device)
    }

    fn t3(v: Vec<f32>, shape: [usize; 3], device: &Device) -> Tensor<3> {
        Tensor::from_data(TensorData::new(v, shape), device)
    }

    /// Hypotheses 10, 20, 40 at every pixel: half-gaps 5, 10, 10; cells [5,15), [15,30), [30,50].
    fn hyps(pixels: usize, device: &Device) -> Tensor<4> {
        let v: Vec<f32> = [10.0, 20.0, 40.0].iter().flat_map(|d| std::iter::repeat_n(*d, pixels)).collect();
        t4(v, [1, 3, 1, pixels], device)
    }

    #[test]
    fn target_bins_follow_the_half_gap_cells() {
        for device in devices() {
            // gt: 4 (below d0−h0 = 5: invalid), 5 (edge: bin 0), 14.9 (bin 0), 15 (bin 1), 29 (bin 1), 30 (bin 2),
            // 50 (top edge: bin 2, valid), 51 (above: invalid).
            let gt = t3(vec![4.0, 5.0, 14.9, 15.0, 29.0, 30.0, 50.0, 51.0], [1, 1, 8], &device);
            let mask = t3(vec![1.0; 8], [1, 1, 8], &device);
            let target = ce_target(hyps(8, &device), gt, mask);
            let index: Vec<i64> = target.index.to_data().try_to_vec_as::<i64>().unwrap();
            let valid: Vec<bool> = target.valid.to_data().try_to_vec::<bool>().unwrap();
            assert_eq!(&index[1..7], &[0, 0, 1, 1, 2, 2]);
            assert_eq!(valid, vec![false, true, true, true, true, true, true, false]);
        }
    }

    #[test]
    fn loss_matches_hand_computed_log_softmax() {
        for device in devices() {
            // Two pixels, logits (0, ln 2, 0) and (1, 1, 1); targets bin 1 (gt 22) and bin 2 (gt 35).
            // −log p: pixel 0: −log(2/4) = ln 2; pixel 1: ln 3. Mean = (ln 2 + ln 3) / 2.
            let ln2 = 2f32.ln();
            let logits = t4(vec![0.0, 1.0, ln2, 1.0, 0.0, 1.0], [1, 3, 1, 2], &device);
            let gt = t3(vec![22.0, 35.0], [1, 1, 2], &device);
            let mask = t3(vec![1.0, 1.0], [1, 1, 2], &device);
            let loss: f32 = cross_entropy_loss(logits, hyps(2, &device), gt, mask).into_scalar();
            let expect = (2f32.ln() + 3f32.ln()) / 2.0;
            assert!((loss - expect).abs() < 1e-5, "{loss} vs {expect}");
        }
    }

    #[test]
    fn descending_hypotheses_give_the_same_loss() {
        for device in devices() {
            let logits = t4(vec![0.3, -1.0, 2.0, 0.5, 1.5, 0.0], [1, 3, 1, 2], &device);
            let gt = t3(vec![22.0, 12.0], [1, 1, 2], &device);
            let mask = t3(vec![1.0, 1.0], [1, 1, 2], &device);
            let up: f32 = cross_entropy_loss(logits.clone(), hyps(2, &device), gt.clone(), mask.clone()).into_scalar();
            let down: f32 = cross_entropy_loss(logits.flip([1]), hyps(2, &device).flip([1]), gt, mask).into_scalar();
            assert!((up - down).abs() < 1e-6, "{up} vs {down}");
        }
    }

    #[test]
    fn masked_and_out_of_range_pixels_do_not_count() {
        for device in devices() {
            let ln2 = 2f32.ln();
            // Pixel 1 masked out, pixel 2 out of range: only pixel 0 (ln 2) counts.
            let logits = t4(vec![0.0, 5.0, 5.0, ln2, -3.0, -3.0, 0.0, 9.0, 9.0], [1, 3, 1, 3], &device);
            let gt = t3(vec![22.0, 22.0, 99.0], [1, 1, 3], &device);
            let mask = t3(vec![1.0, 0.0, 1.0], [1, 1, 3], &device);
            let loss: f32 = cross_entropy_loss(logits, hyps(3, &device), gt, mask).into_scalar();
            assert!((loss - ln2).abs() < 1e-5, "{loss}");
        }
    }

    #[test]
    fn no_valid_pixel_gives_zero_loss_and_finite_zero_gradients() {
        for device in devices() {
            let device = device.autodiff();
            let logits = t4(vec![0.3, -1.0, 2.0, 0.5, 1.5, 0.0], [1, 3, 1, 2], &device).require_grad();
            let gt = t3(vec![0.0, 0.0], [1, 1, 2], &device);
            let mask = t3(vec![0.0, 0.0], [1, 1, 2], &device);
            let loss = cross_entropy_loss(logits.clone(), hyps(2, &device), gt, mask);
            let value: f32 = loss.clone().into_scalar();
            assert_eq!(value, 0.0);
            let grads = loss.backward();
            let g: Vec<f32> = logits.grad(&grads).unwrap().to_data().try_to_vec::<f32>().unwrap();
            assert!(g.iter().all(|v| *v == 0.0), "{g:?}");
        }
    }

    #[test]
    fn gradient_is_softmax_minus_one_hot() {
        for device in devices() {
            let device = device.autodiff();
            // One pixel, logits 0: p = 1/3 each; target bin 1 → dL/dlogits = (1/3, −2/3, 1/3).
            let logits = t4(vec![0.0, 0.0, 0.0], [1, 3, 1, 1], &device).require_grad();
            let gt = t3(vec![22.0], [1, 1, 1], &device);
            let mask = t3(vec![1.0], [1, 1, 1], &device);
            let grads = cross_entropy_loss(logits.clone(), hyps(1, &device), gt, mask).backward();
            let g: Vec<f32> = logits.grad(&grads).unwrap().to_data().try_to_vec::<f32>().unwrap();
            for (got, expect) in g.iter().zip([1.0 / 3.0, -2.0 / 3.0, 1.0 / 3.0]) {
                assert!((got - expect).abs() < 1e-5, "{g:?}");
            }
        }
    }
}
