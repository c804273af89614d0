//! The mutual refinement loss `L_mut` (paper §III-C, the equation of L_mut): a decayed L1 over the K MDR iterates,
//! and its ablation form "Mut off" = an L1 on the final iterate only.

use crate::config::MutualForm;
use crate::step::losses::l1::masked_l1;
use burn::tensor::Tensor;

/// `L_mut` of one stage, in dataset units.
///
/// `iterates`: K × `[B, H_l, W_l]` (D_1 … D_K), `depth_gt`/`mask` `[B, H_l, W_l]`, `decay` = r; `-> [1]`.
/// Each iterate's L1 is the mean over valid pixels (0 without one). Panics on an empty `iterates`.
pub fn mutual_loss(
    iterates: &[Tensor<3>],
    depth_gt: Tensor<3>,
    mask: Tensor<3>,
    decay: f64,
    form: MutualForm,
) -> Tensor<1> {
    let k = iterates.len();
    assert!(k > 0, "mutual_loss needs at least one iterate");
    match form {
        MutualForm::FinalIterate => masked_l1(iterates[k - 1].clone(), depth_gt, mask),
        MutualForm::Decayed => {
            let mut total: Option<Tensor<1>> = None;
            for (i, d) in iterates.iter().enumerate() {
                // Iterate k = i + 1 gets r^(K − k).
                let weight = decay.powi((k - 1 - i) as i32);
                let term = masked_l1(d.clone(), depth_gt.clone(), mask.clone()) * weight;
                total = Some(match total {
                    Some(t) => t + term,
                    None => term,
                });
            }
            total.expect("k > 0") / k as f64
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::devices;
    use burn::tensor::{Device, TensorData};

    fn t3(v: Vec<f32>, device: &Device) -> Tensor<3> {
        let n = v.len();
        Tensor::from_data(TensorData::new(v, [1, 1, n]), device)
    }

    #[test]
    fn decayed_l1_matches_hand_computation() {
        for device in devices() {
            // gt (10, 20, masked); iterates with per-pixel errors: D1 (2, 4) → 3, D2 (1, 1) → 1, D3 (0, 2) → 1.
            // K = 3, r = 0.9: (0.81·3 + 0.9·1 + 1·1) / 3 = 4.33 / 3.
            let gt = t3(vec![10.0, 20.0, 0.0], &device);
            let mask = t3(vec![1.0, 1.0, 0.0], &device);
            let its = vec![
                t3(vec![12.0, 16.0, 1e6], &device),
                t3(vec![9.0, 21.0, -5.0], &device),
                t3(vec![10.0, 22.0, 7.0], &device),
            ];
            let loss: f32 = mutual_loss(&its, gt.clone(), mask.clone(), 0.9, MutualForm::Decayed).into_scalar();
            assert!((loss - 4.33 / 3.0).abs() < 1e-5, "{loss}");
            let last: f32 = mutual_loss(&its, gt, mask, 0.9, MutualForm::FinalIterate).into_scalar();
            assert!((last - 1.0).abs() < 1e-6, "{last}");
        }
    }

    #[test]
    fn empty_mask_gives_zero_without_nan_even_with_nan_outside() {
        for device in devices() {
            let device = device.autodiff();
            let d = t3(vec![f32::NAN, 3.0], &device).require_grad();
            let gt = t3(vec![0.0, 0.0], &device);
            let mask = t3(vec![0.0, 0.0], &device);
            let loss = mutual_loss(&[d.clone(), d.clone()], gt, mask, 0.9, MutualForm::Decayed);
            let value: f32 = loss.clone().into_scalar();
            assert_eq!(value, 0.0);
            let g: Vec<f32> = d.grad(&loss.backward()).unwrap().to_data().try_to_vec::<f32>().unwrap();
            assert!(g.iter().all(|v| v.is_finite()), "{g:?}");
        }
    }

    #[test]
    fn gradient_weights_each_iterate_by_its_decay() {
        for device in devices() {
            let device = device.autodiff();
            // One valid pixel, D below gt in both iterates: dL/dD_k = −r^(K−k)/K.
            let d1 = t3(vec![1.0], &device).require_grad();
            let d2 = t3(vec![1.0], &device).require_grad();
            let gt = t3(vec![5.0], &device);
            let mask = t3(vec![1.0], &device);
            let grads = mutual_loss(&[d1.clone(), d2.clone()], gt, mask, 0.5, MutualForm::Decayed).backward();
            let g1: f32 = d1.grad(&grads).unwrap().into_scalar();
            let g2: f32 = d2.grad(&grads).unwrap().into_scalar();
            assert!((g1 + 0.25).abs() < 1e-6 && (g2 + 0.5).abs() < 1e-6, "{g1} {g2}");
        }
    }
}
