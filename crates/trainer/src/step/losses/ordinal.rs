//! The order-preserving loss `L_ord` (paper §III-C): random pixel pairs from valid pixels, a hinge on
//! depth-order violations, in dataset units.

use burn::tensor::activation::relu;
use burn::tensor::{Int, Tensor, TensorData};
use rand::{Rng, RngExt};

/// Sampled pixel pairs of a batch: flat indices into `[B·H_l·W_l]` and the GT order sign per pair.
#[derive(Clone, Debug, PartialEq)]
pub struct PixelPairs {
    /// Flat index of p.
    pub p: Vec<i64>,
    /// Flat index of q.
    pub q: Vec<i64>,
    /// `sign(gt(q) − gt(p))` ∈ {−1, 0, +1} (0 for equal GT depths: such a pair never contributes).
    pub sign: Vec<f32>,
}

/// Samples `pairs_per_image` pairs (p, q) per image, each end uniform over that image's valid pixels (with
/// replacement); images without a valid pixel get none.
///
/// `depth_gt` and `mask` are host copies of `[B, H_l, W_l]` in row-major order (mask > 0.5 is valid).
pub fn sample_pairs(
    depth_gt: &[f32],
    mask: &[f32],
    batch: usize,
    pairs_per_image: usize,
    rng: &mut impl Rng,
) -> PixelPairs {
    let per_image = depth_gt.len() / batch.max(1);
    let mut pairs = PixelPairs { p: Vec::new(), q: Vec::new(), sign: Vec::new() };
    for b in 0..batch {
        let offset = b * per_image;
        let valid: Vec<usize> = (0..per_image).filter(|&i| mask[offset + i] > 0.5).map(|i| offset + i).collect();
        if valid.is_empty() {
            continue;
        }
        for _ in 0..pairs_per_image {
            let p = valid[rng.random_range(0..valid.len())];
            let q = valid[rng.random_range(0..valid.len())];
            let diff = depth_gt[q] - depth_gt[p];
            let sign = if diff > 0.0 {
                1.0
            } else if diff < 0.0 {
                -1.0
            } else {
                0.0
            };
            pairs.p.push(p as i64);
            pairs.q.push(q as i64);
            pairs.sign.push(sign);
        }
    }
    pairs
}

/// `L_ord = (1/N) Σ max(0, (D(p) − D(q))·sign(gt(q) − gt(p)))` over the sampled pairs; 0 without a pair.
///
/// `depth` `[B, H_l, W_l]` (the stage's final D_mvs) `-> [1]`.
pub fn ordinal_loss(depth: Tensor<3>, pairs: &PixelPairs) -> Tensor<1> {
    let device = depth.device();
    let n = pairs.p.len();
    if n == 0 {
        // Not connected to `depth`: a constant, so a NaN elsewhere in the map cannot leak in through 0·x.
        return Tensor::zeros([1], &device);
    }
    let flat = depth.flatten::<1>(0, 2);
    let p = Tensor::<1, Int>::from_data(TensorData::new(pairs.p.clone(), [n]), &device);
    let q = Tensor::<1, Int>::from_data(TensorData::new(pairs.q.clone(), [n]), &device);
    let sign = Tensor::<1>::from_data(TensorData::new(pairs.sign.clone(), [n]), &device);
    let violation = (flat.clone().select(0, p) - flat.select(0, q)) * sign;
    relu(violation).mean()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::devices;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn hinge_counts_only_violations() {
        for device in devices() {
            // Pixels with D = (1, 5, 3). Pairs: (0,1) gt says q farther (+1): D(p)−D(q) = −4 → 0;
            // (1,2) gt says q farther (+1): 5 − 3 = 2 → 2; (2,0) gt says q nearer (−1): (3 − 1)·(−1) → 0;
            // (0,2) gt equal (0) → 0. Mean = 2/4.
            let d = Tensor::<3>::from_data(TensorData::new(vec![1.0f32, 5.0, 3.0], [1, 1, 3]), &device);
            let pairs = PixelPairs { p: vec![0, 1, 2, 0], q: vec![1, 2, 0, 2], sign: vec![1.0, 1.0, -1.0, 0.0] };
            let loss: f32 = ordinal_loss(d, &pairs).into_scalar();
            assert!((loss - 0.5).abs() < 1e-6, "{loss}");
        }
    }

    #[test]
    fn pairs_come_from_valid_pixels_of_their_own_image() {
        // Four pixels per image. Image 0: valid pixels 1, 3; image 1: none; image 2: valid pixel 8 only.
        let gt = vec![0.0, 2.0, 0.0, 4.0, 0.0, 0.0, 0.0, 0.0, 7.0, 0.0, 0.0, 0.0];
        let mask = vec![0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0];
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let pairs = sample_pairs(&gt, &mask, 3, 50, &mut rng);
        assert_eq!(pairs.p.len(), 100);
        for i in 0..50 {
            assert!([1, 3].contains(&pairs.p[i]) && [1, 3].contains(&pairs.q[i]));
            let expect = (gt[pairs.q[i] as usize] - gt[pairs.p[i] as usize]).signum();
            let expect = if pairs.p[i] == pairs.q[i] { 0.0 } else { expect };
            assert_eq!(pairs.sign[i], expect);
        }
        assert!(pairs.p[50..].iter().chain(&pairs.q[50..]).all(|&i| i == 8));
        assert!(pairs.sign[50..].iter().all(|&s| s == 0.0));
        // Same seed, same pairs.
        let again = sample_pairs(&gt, &mask, 3, 50, &mut ChaCha8Rng::seed_from_u64(3));
        assert_eq!(again, pairs);
    }

    #[test]
    fn no_pair_gives_zero_even_with_nan_depths() {
        for device in devices() {
            let d = Tensor::<3>::from_data(TensorData::new(vec![f32::NAN, 2.0], [1, 1, 2]), &device);
            let pairs = sample_pairs(&[0.0, 0.0], &[0.0, 0.0], 1, 16, &mut ChaCha8Rng::seed_from_u64(0));
            assert!(pairs.p.is_empty());
            let value: f32 = ordinal_loss(d, &pairs).into_scalar();
            assert_eq!(value, 0.0);
        }
    }

    #[test]
    fn gradient_pushes_violating_pairs_apart() {
        for device in devices() {
            let device = device.autodiff();
            // D(p) = 5 > D(q) = 3 while gt says q is farther: dL/dD(p) = +1, dL/dD(q) = −1 (one pair).
            let d = Tensor::<3>::from_data(TensorData::new(vec![5.0f32, 3.0], [1, 1, 2]), &device).require_grad();
            let pairs = PixelPairs { p: vec![0], q: vec![1], sign: vec![1.0] };
            let g: Vec<f32> =
                d.grad(&ordinal_loss(d.clone(), &pairs).backward()).unwrap().to_data().try_to_vec::<f32>().unwrap();
            assert_eq!(g, vec![1.0, -1.0]);
        }
    }
}
