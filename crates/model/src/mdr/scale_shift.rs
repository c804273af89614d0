//! D_0^mono: the incoming prior with a global least-squares scale–shift fitted to D_mvs in inverse depth on the
//! most confident pixels (our choice after MonoMVSNet, DESIGN.md "Choices") — MVS-GA's coarse initialisation.

use burn::tensor::Tensor;
use kernels::readback::{Readback, sorted};

/// The aligned prior may leave the depth range by at most this factor (a guard against a fit that sends the
/// inverse depth of some pixels to 0 or below).
const RANGE_MARGIN: f64 = 2.0;
/// Variance floor of the fit (inverse depth squared, relative to 1/dmin²).
const MIN_VARIANCE: f64 = 1e-12;

/// The global scale s and shift t of 1/D_mvs ≈ s·(1/D_mono) + t, fitted by least squares over the pixels whose
/// confidence is among the top `fraction` of the image. Coefficients are detached (a fixed initialisation).
///
/// `mono [B, H, W]`, `mvs [B, H, W]` (depth units), `confidence [B, H, W]` -> (s `[B]`, t `[B]`).
pub fn fit_inverse_scale_shift(
    mono: Tensor<3>,
    mvs: Tensor<3>,
    confidence: Tensor<3>,
    fraction: f64,
) -> (Tensor<1>, Tensor<1>) {
    let [b, h, w] = mono.dims();
    let n = h * w;
    let x = mono.detach().reshape([b, n]).recip();
    let y = mvs.detach().reshape([b, n]).recip();
    let conf = confidence.detach().reshape([b, n]);
    // The (1 − fraction) quantile of the confidence; pixels at or above it enter the fit.
    let rank = (((1.0 - fraction.clamp(0.0, 1.0)) * n as f64).floor() as usize).min(n - 1);
    let threshold = sorted(conf.clone(), 1, Readback::ConfidenceRank).narrow(1, rank, 1);
    let weight = conf.greater_equal(threshold).float();
    let count = weight.clone().sum_dim(1);
    let mean = |v: Tensor<2>| (v * weight.clone()).sum_dim(1).div(count.clone());
    let (mx, my) = (mean(x.clone()), mean(y.clone()));
    let dx = x - mx.clone();
    let dy = y - my.clone();
    let cov = mean(dx.clone() * dy);
    let var = mean(dx.square());
    let floor = mx.clone().square().mul_scalar(MIN_VARIANCE);
    let s = cov.div(var.max_pair(floor));
    let t = my - s.clone() * mx;
    (s.reshape([b]), t.reshape([b]))
}

/// D_0^mono = 1/(s·(1/D_mono) + t), with the fit of [`fit_inverse_scale_shift`]; the inverse depth is kept
/// within a factor [`RANGE_MARGIN`] of [1/dmax, 1/dmin].
///
/// `mono`, `mvs`, `confidence [B, H, W]`, `depth_min`, `depth_max [B]` -> `[B, H, W]` (depth units).
pub fn align_inverse_scale_shift(
    mono: Tensor<3>,
    mvs: Tensor<3>,
    confidence: Tensor<3>,
    depth_min: Tensor<1>,
    depth_max: Tensor<1>,
    fraction: f64,
) -> Tensor<3> {
    let [b, h, w] = mono.dims();
    let (s, t) = fit_inverse_scale_shift(mono.clone(), mvs, confidence, fraction);
    let inv = mono.recip() * s.reshape([b, 1, 1]) + t.reshape([b, 1, 1]);
    let lo = depth_max.recip().div_scalar(RANGE_MARGIN).reshape([b, 1, 1]);
    let hi = depth_min.recip().mul_scalar(RANGE_MARGIN).reshape([b, 1, 1]);
    inv.max_pair(lo.expand([b, h, w])).min_pair(hi.expand([b, h, w])).recip()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::{Rng, devices, to_vec};
    use burn::tensor::TensorData;

    #[test]
    fn recovers_a_known_scale_and_shift_exactly_on_noiseless_data() {
        for device in devices() {
            let (b, h, w) = (2, 6, 7);
            let mut rng = Rng::new(1);
            let mvs = rng.uniform_vec(b * h * w, 500.0, 900.0);
            // 1/mvs = s·(1/mono) + t with (s, t) = (0.6, 4e-4) and (1.7, −2e-4): mono = s/(1/mvs − t).
            let st = [(0.6f32, 4e-4f32), (1.7, -2e-4)];
            let mono: Vec<f32> = mvs
                .iter()
                .enumerate()
                .map(|(i, d)| {
                    let (s, t) = st[i / (h * w)];
                    s / (1.0 / d - t)
                })
                .collect();
            // Corrupt one pixel in 7, the least confident (fewer than 20%): they must not enter the fit.
            let conf: Vec<f32> = (0..b * h * w).map(|i| if i % 7 == 0 { 0.1 } else { 0.9 }).collect();
            let mut mvs_seen = mvs.clone();
            for i in (0..b * h * w).step_by(7) {
                mvs_seen[i] *= 1.5;
            }
            let t3 = |v: Vec<f32>| Tensor::<3>::from_data(TensorData::new(v, [b, h, w]), &device);
            let (s, t) = fit_inverse_scale_shift(t3(mono.clone()), t3(mvs_seen.clone()), t3(conf.clone()), 0.8);
            let (s, t) = (to_vec(&s), to_vec(&t));
            for i in 0..b {
                assert!((s[i] - st[i].0).abs() < 1e-3 * st[i].0, "image {i}: s = {}", s[i]);
                assert!((t[i] - st[i].1).abs() < 2e-6, "image {i}: t = {}", t[i]);
            }
            let range = |v: f32| Tensor::<1>::from_data(TensorData::new(vec![v; b], [b]), &device);
            let aligned =
                to_vec(&align_inverse_scale_shift(t3(mono), t3(mvs_seen), t3(conf), range(400.0), range(1000.0), 0.8));
            for (a, d) in aligned.iter().zip(&mvs) {
                assert!((a - d).abs() < 1e-4 * d, "aligned {a} vs {d}");
            }
        }
    }
}
