//! The two prior-derived inputs of Cost-Crafter (paper §III-A): the monocular cost volume CV_mono, a
//! Gaussian soft one-hot of D_mono over the stage's hypotheses, and the depth-bin mask M_bin.

use burn::tensor::activation::softmax;
use burn::tensor::{Int, Tensor};

/// In what the M bins of M_bin are uniform (our choice: depth, DESIGN.md "Choices").
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BinSpacing {
    /// Uniform in depth over the image's D_mono range.
    #[serde(alias = "Depth")]
    Depth,
    /// Uniform in inverse depth over the same range (finer bins near the camera, as the stage-1 hypotheses).
    #[serde(alias = "InverseDepth")]
    InverseDepth,
}

/// Smallest σ (in depth units): keeps the Gaussian finite if all hypotheses of a pixel coincide.
const MIN_SIGMA: f64 = 1e-6;
/// Smallest D_mono range of an image for the bin mask: a constant prior puts every pixel in bin 0.
const MIN_RANGE: f64 = 1e-12;

/// CV_mono = exp(−(D_mono − d_i)²/2σ²)/Z over the hypotheses d_i (§III-A's soft one-hot, written out in App. A-2),
/// σ = `sigma_scale` × the mean adjacent hypothesis interval of the pixel (by default half of it, as App. A-2:
/// `sigma_scale = 0.5`).
///
/// Computed as a softmax over D (log-sum-exp), so a prior far outside the hypotheses gives a one-hot at the
/// nearest end, never 0/0.
///
/// `hypotheses [B, D, H1, W1]`, `d_mono [B, H1, W1]` (depth units) -> `[B, 1, D, H1, W1]`, summing to 1 over D.
pub fn mono_cost_volume(hypotheses: Tensor<4>, d_mono: Tensor<3>, sigma_scale: f64) -> Tensor<5> {
    let [_, d, _, _] = hypotheses.dims();
    let mono = d_mono.unsqueeze_dim::<4>(1);
    let sigma = if d > 1 {
        // Mean adjacent interval = |d_{D−1} − d_0| / (D − 1) for ordered hypotheses.
        (hypotheses.clone().narrow(1, d - 1, 1) - hypotheses.clone().narrow(1, 0, 1))
            .abs()
            .div_scalar((d - 1) as f64)
            .mul_scalar(sigma_scale)
            .clamp_min(MIN_SIGMA)
    } else {
        mono.ones_like()
    };
    // [B, D, H1, W1]: −(D_mono − d_i)² / 2σ².
    let scores = (mono - hypotheses).square().div(sigma.square().mul_scalar(2.0)).neg();
    softmax(scores, 1).unsqueeze_dim::<5>(1)
}

/// M_bin: D_mono quantised into `num_bins` bins uniform in depth (or inverse depth) over the image's own D_mono
/// range (our choice). Bin ids are 0-based (the paper's 1..M minus one) and grow with depth; the prior is
/// detached (the mask is discrete).
///
/// `d_mono [B, H1, W1]` -> `[B, H1, W1]` with values in `0..num_bins`.
pub fn bin_mask(d_mono: Tensor<3>, num_bins: usize, spacing: BinSpacing) -> Tensor<3, Int> {
    let [b, h, w] = d_mono.dims();
    let flat = d_mono.detach().reshape([b, h * w]);
    // −1/d grows with d, so inverse-depth bins keep the depth order.
    let flat = match spacing {
        BinSpacing::Depth => flat,
        BinSpacing::InverseDepth => flat.clamp_min(MIN_RANGE).recip().neg(),
    };
    let lo = flat.clone().min_dim(1);
    let hi = flat.clone().max_dim(1);
    let t = (flat - lo.clone()).div((hi - lo).clamp_min(MIN_RANGE));
    t.mul_scalar(num_bins as f64).floor().clamp(0.0, (num_bins - 1) as f64).int().reshape([b, h, w])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::{devices, to_ints, to_vec};
    use burn::tensor::{Device, TensorData};

    /// Uniform hypotheses 100, 110, …, 170 (D = 8) at every pixel of a 1 × 2 × 2 map.
    fn hypotheses(device: &Device) -> Tensor<4> {
        let vals: Vec<f32> = (0..8).flat_map(|i| [100.0 + 10.0 * i as f32; 4]).collect();
        Tensor::from_data(TensorData::new(vals, [1, 8, 2, 2]), device)
    }

    #[test]
    fn soft_one_hot_sums_to_one_and_peaks_at_the_nearest_hypothesis() {
        for device in devices() {
            // Priors 123 (nearest 120, index 2), 168 (index 7), 101 (index 0), and 5000, far beyond the last.
            let mono =
                Tensor::<3>::from_data(TensorData::new(vec![123.0f32, 168.0, 101.0, 5000.0], [1, 2, 2]), &device);
            let cv = mono_cost_volume(hypotheses(&device), mono, 0.5);
            assert_eq!(cv.dims(), [1, 1, 8, 2, 2]);
            let v = to_vec(&cv);
            let at = |d: usize, p: usize| v[d * 4 + p];
            for (p, nearest) in [(0, 2), (1, 7), (2, 0), (3, 7)] {
                let sum: f32 = (0..8).map(|d| at(d, p)).sum();
                assert!((sum - 1.0).abs() < 1e-5, "pixel {p}: sum {sum}");
                let argmax = (0..8).max_by(|a, b| at(*a, p).total_cmp(&at(*b, p))).unwrap();
                assert_eq!(argmax, nearest, "pixel {p}");
                assert!((0..8).all(|d| at(d, p).is_finite()));
            }
            // σ = 5: at 123 the weights of 120 and 130 are exp(−9/50) and exp(−49/50) up to the same Z.
            let ratio = at(3, 0) / at(2, 0);
            assert!((ratio - (-(49.0f32 - 9.0) / 50.0).exp()).abs() < 1e-5, "ratio {ratio}");
            // The far prior is a one-hot at the last hypothesis, not NaN.
            assert!((at(7, 3) - 1.0).abs() < 1e-6);
        }
    }

    #[test]
    fn bin_mask_is_uniform_in_depth_over_the_image_range() {
        for device in devices() {
            // Both images span [10, 30]; M = 4 gives bins of width 5, and the maximum lands in the last bin.
            let mono = Tensor::<3>::from_data(
                TensorData::new(vec![10.0f32, 14.9, 15.1, 30.0, 22.0, 26.0, 29.0, 10.0], [2, 2, 2]),
                &device,
            );
            let bins = to_ints(&bin_mask(mono, 4, BinSpacing::Depth));
            assert_eq!(bins, vec![0, 0, 1, 3, 2, 3, 3, 0]);
            // The range is per image: [10, 20] puts 15.5 in bin 2 of 4, where [10, 30] would put it in bin 1.
            let narrow = Tensor::<3>::from_data(TensorData::new(vec![10.0f32, 15.5, 20.0, 12.0], [1, 2, 2]), &device);
            let bins = to_ints(&bin_mask(narrow, 4, BinSpacing::Depth));
            assert_eq!(bins, vec![0, 2, 3, 0]);
            let constant = Tensor::<3>::from_data(TensorData::new(vec![7.0f32; 4], [1, 2, 2]), &device);
            let bins = to_ints(&bin_mask(constant, 10, BinSpacing::Depth));
            assert_eq!(bins, vec![0, 0, 0, 0]);
            // Inverse depth on [1, 4]: 1/d spans [0.25, 1], bins of 0.1875: d = 1.2 (1/d = 0.833) → bin 0,
            // d = 2 (0.5) → bin 2, d = 3.9 (0.256) → bin 3, d = 4 → bin 3.
            let inverse = Tensor::<3>::from_data(TensorData::new(vec![1.2f32, 2.0, 3.9, 4.0, 1.0], [1, 1, 5]), &device);
            let bins = to_ints(&bin_mask(inverse, 4, BinSpacing::InverseDepth));
            assert_eq!(bins, vec![0, 2, 3, 3, 0]);
        }
    }
}
