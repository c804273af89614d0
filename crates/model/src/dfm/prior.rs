//! The monocular prior D_mono at 1/8 of the input (paper §III; formed as App. A-2 says), from the DFM or precomputed.
//!
//! From the DFM: relative inverse depth → bilinear resize to H/8 × W/8 → asymmetric MAD clamp → min–max
//! normalise → map into the scene range: in inverse depth, 1/D = 1/dmax + (1/dmin − 1/dmax)·m̂ (our choice,
//! `PriorRange::InverseDepth`), or linearly in depth, D = dmax − (dmax − dmin)·m̂, as the paper's text reads
//! (App. A-2: "normalized to the range [0, 1] and linearly rescaled" to [d_min, d_max]; `PriorRange::Depth`).
//! Precomputed (PFM files from any external DFM, in depth units): resized to H/8 × W/8 and validated.
//! The prior is a fixed input (no gradient flows into it), so the order statistics run on the host.

use burn::tensor::{Tensor, TensorData};

use super::error::DfmError;
use kernels::readback::{Readback, read_f32, read_f32_together};
use kernels::resize::bilinear_resize;

/// Where D_mono comes from (the paper's is the DFM, §III; precomputed maps are ours). The network uses a batch's
/// precomputed prior whenever it brings one and runs the DFM otherwise; this says which one a recipe feeds (the
/// trainer loads the data accordingly).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PriorSource {
    /// The frozen DFM (DAv2-Small) on the reference image.
    #[default]
    Dfm,
    /// Prior maps stored with the dataset (depth units).
    Precomputed,
}

/// How the DFM's normalised relative inverse depth m̂ ∈ [0, 1] (1 = nearest) is mapped into [dmin, dmax].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PriorRange {
    /// 1/D = 1/dmax + (1/dmin − 1/dmax)·m̂: m̂ stays an inverse depth (our choice, DESIGN.md "Choices").
    #[default]
    InverseDepth,
    /// D = dmax − (dmax − dmin)·m̂: linear in depth, as the paper's text reads (App. A-2).
    Depth,
}

common::settings! {
/// How the prior is formed (paper App. A-2).
pub struct MonoPriorConfig {
    /// Where D_mono comes from: `dfm` or `precomputed`.
    pub source: PriorSource = PriorSource::Dfm => with_source,
    /// How the normalised DFM output is mapped into the scene range (a precomputed prior is used as given).
    pub range: PriorRange = PriorRange::InverseDepth => with_range,
    /// k of the asymmetric MAD clamp [m − k·MAD_lo, m + k·MAD_hi].
    pub mad_k: f64 = 3.0 => with_mad_k,
    /// Input size / prior size (stage 1 is at 1/8).
    pub downsample: usize = 8 => with_downsample,
    /// align_corners of the bilinear resize to 1/8 (MonoMVSNet resizes the DAv2 output with true).
    pub align_corners: bool = true => with_align_corners,
}
}

/// The lower median (the ⌈n/2⌉-th smallest value, as `torch.median`); `None` for no values.
pub fn lower_median(values: &[f32]) -> Option<f32> {
    if values.is_empty() {
        return None;
    }
    let mut v = values.to_vec();
    let k = (v.len() - 1) / 2;
    let (_, m, _) = v.select_nth_unstable_by(k, f32::total_cmp);
    Some(*m)
}

/// The asymmetric MAD clamp (paper App. A-2, which gives no k): m = median(x), MAD_lo = median(m − x | x < m),
/// MAD_hi = median(x − m | x > m); x is clamped to [m − k·MAD_lo, m + k·MAD_hi]. A side without values
/// (e.g. a constant map) has MAD 0 and clamps to m.
pub fn asymmetric_mad_clamp(values: &mut [f32], k: f32) {
    let Some(m) = lower_median(values) else { return };
    let below: Vec<f32> = values.iter().filter(|&&x| x < m).map(|&x| m - x).collect();
    let above: Vec<f32> = values.iter().filter(|&&x| x > m).map(|&x| x - m).collect();
    let lo = m - k * lower_median(&below).unwrap_or(0.0);
    let hi = m + k * lower_median(&above).unwrap_or(0.0);
    for x in values.iter_mut() {
        *x = x.clamp(lo, hi);
    }
}

/// m̂ ∈ [0, 1] (1 = nearest) → depth D = dmax − (dmax − dmin)·m̂ (the paper's linear reading).
pub fn linear_depth_to_range(m_hat: f32, depth_min: f32, depth_max: f32) -> f32 {
    depth_max - (depth_max - depth_min) * m_hat
}

/// Min–max normalisation to [0, 1]; a constant map becomes ½ (no ordering information: the middle of the range).
pub fn normalise_min_max(values: &mut [f32]) {
    let (lo, hi) = values.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
    let range = hi - lo;
    for x in values.iter_mut() {
        *x = if range > 0.0 { (*x - lo) / range } else { 0.5 };
    }
}

/// m̂ ∈ [0, 1] (1 = nearest) → depth with 1/D = 1/dmax + (1/dmin − 1/dmax)·m̂ (our choice).
pub fn inverse_depth_to_range(m_hat: f32, depth_min: f32, depth_max: f32) -> f32 {
    1.0 / (1.0 / depth_max + (1.0 / depth_min - 1.0 / depth_max) * m_hat)
}

fn check_range(batch: usize, dmin: f32, dmax: f32) -> Result<(), DfmError> {
    if dmin.is_finite() && dmax.is_finite() && 0.0 < dmin && dmin < dmax {
        Ok(())
    } else {
        Err(DfmError::Prior {
            field: "depth_min/depth_max",
            batch,
            reason: format!("range ({dmin}, {dmax}) must satisfy 0 < min < max, finite"),
        })
    }
}

impl MonoPriorConfig {
    /// The prior's size for an H×W input.
    pub fn prior_size(&self, input_hw: (usize, usize)) -> (usize, usize) {
        (input_hw.0 / self.downsample, input_hw.1 / self.downsample)
    }

    /// D_mono from the DFM output (paper App. A-2). `inv_depth [B, 1, h, w]` relative inverse depth,
    /// `depth_min`, `depth_max` `[B]`, input size H×W `-> [B, 1, H/8, W/8]` in depth units, within [dmin, dmax].
    pub fn from_dfm(
        &self,
        inv_depth: Tensor<4>,
        input_hw: (usize, usize),
        depth_min: Tensor<1>,
        depth_max: Tensor<1>,
    ) -> Result<Tensor<4>, DfmError> {
        self.from_dfm_at(inv_depth, self.prior_size(input_hw), depth_min, depth_max)
    }

    /// [`Self::from_dfm`] at any size `(ph, pw)`, `-> [B, 1, ph, pw]`: the same steps on the DFM output resized to
    /// it (at H × W for a cascade that reads the prior at every stage's pixels, [`crate::mdr::MonoUpsampling`]).
    pub fn from_dfm_at(
        &self,
        inv_depth: Tensor<4>,
        (ph, pw): (usize, usize),
        depth_min: Tensor<1>,
        depth_max: Tensor<1>,
    ) -> Result<Tensor<4>, DfmError> {
        let [b, _, _, _] = inv_depth.dims();
        let device = inv_depth.device();
        let resized = bilinear_resize(inv_depth.detach(), ph, pw, self.align_corners);
        let [mut values, dmin, dmax] =
            read_f32_together([resized.reshape([b * ph * pw]), depth_min, depth_max], Readback::PriorFromDfm);
        for (i, image) in values.chunks_exact_mut(ph * pw).enumerate() {
            check_range(i, dmin[i], dmax[i])?;
            if let Some(bad) = image.iter().position(|x| !x.is_finite()) {
                return Err(DfmError::Prior {
                    field: "DFM inverse depth",
                    batch: i,
                    reason: format!("non-finite value at pixel {bad} of the {ph}×{pw} map"),
                });
            }
            asymmetric_mad_clamp(image, self.mad_k as f32);
            normalise_min_max(image);
            let map = match self.range {
                PriorRange::InverseDepth => inverse_depth_to_range,
                PriorRange::Depth => linear_depth_to_range,
            };
            for x in image.iter_mut() {
                *x = map(*x, dmin[i], dmax[i]);
            }
        }
        Ok(Tensor::from_data(TensorData::new(values, [b, 1, ph, pw]), &device))
    }

    /// The `precomputed` source (ours; the paper runs the DFM): a prior in depth units, `[B, 1, h, w]` at any size.
    /// At the input size H × W it is kept as it is (the cascade reads it at each stage's pixels, as the data loader
    /// samples it); any other size becomes `[B, 1, H/8, W/8]` (bilinear, as `from_dfm`). Every value must be finite
    /// and positive.
    pub fn precomputed(&self, depth: Tensor<4>, input_hw: (usize, usize)) -> Result<Tensor<4>, DfmError> {
        let [_, _, h, w] = depth.dims();
        let (ph, pw) = if (h, w) == input_hw { input_hw } else { self.prior_size(input_hw) };
        let resized = if (h, w) == (ph, pw) {
            depth.detach()
        } else {
            bilinear_resize(depth.detach(), ph, pw, self.align_corners)
        };
        let values = read_f32(resized.clone(), Readback::PriorCheck);
        for (i, image) in values.chunks_exact(ph * pw).enumerate() {
            if let Some(bad) = image.iter().position(|x| !(x.is_finite() && *x > 0.0)) {
                return Err(DfmError::Prior {
                    field: "mono_prior",
                    batch: i,
                    reason: format!(
                        "value {} at pixel {bad} of the {ph}×{pw} prior is not a positive depth",
                        image[bad]
                    ),
                });
            }
        }
        Ok(resized)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lower_median_is_torch_median() {
        assert_eq!(lower_median(&[3.0, 1.0, 2.0]), Some(2.0));
        // Even count: torch.median([1, 2, 3, 4]) = 2 (the lower of the two middle values).
        assert_eq!(lower_median(&[4.0, 1.0, 3.0, 2.0]), Some(2.0));
        assert_eq!(lower_median(&[]), None);
    }

    #[test]
    fn mad_clamp_is_asymmetric() {
        // m = 10 (lower median of 9 values). Below: m − x = {1, 2, 3, 10} → lower median 2 → lo = 10 − 3·2 = 4.
        // Above: x − m = {1, 1, 1, 90} → lower median 1 → hi = 10 + 3·1 = 13.
        let mut x = vec![0.0, 7.0, 8.0, 9.0, 10.0, 11.0, 11.0, 11.0, 100.0];
        asymmetric_mad_clamp(&mut x, 3.0);
        assert_eq!(x, vec![4.0, 7.0, 8.0, 9.0, 10.0, 11.0, 11.0, 11.0, 13.0]);
        let mut constant = vec![5.0; 4];
        asymmetric_mad_clamp(&mut constant, 3.0);
        assert_eq!(constant, vec![5.0; 4]);
    }

    #[test]
    fn normalisation_and_inverse_depth_mapping() {
        let mut x = vec![2.0, 4.0, 3.0];
        normalise_min_max(&mut x);
        assert_eq!(x, vec![0.0, 1.0, 0.5]);
        let mut c = vec![7.0; 3];
        normalise_min_max(&mut c);
        assert_eq!(c, vec![0.5; 3]);
        // m̂ = 1 → dmin, 0 → dmax, ½ → harmonic mean 2/(1/dmin + 1/dmax).
        assert!((inverse_depth_to_range(1.0, 425.0, 935.0) - 425.0).abs() < 1e-3);
        assert!((inverse_depth_to_range(0.0, 425.0, 935.0) - 935.0).abs() < 1e-3);
        let harmonic = 2.0 / (1.0 / 425.0 + 1.0 / 935.0);
        assert!((inverse_depth_to_range(0.5, 425.0, 935.0) - harmonic).abs() < 1e-3);
    }

    #[test]
    fn dfm_prior_is_at_one_eighth_in_range_and_ordered() {
        for device in crate::dfm::test_devices() {
            // Inverse depth increasing to the right on a 14×28 DFM output, input 16×32 → prior 2×4.
            let vals: Vec<f32> = (0..2 * 14 * 28).map(|i| ((i % 28) as f32) + 1.0 + (i / (14 * 28)) as f32).collect();
            let inv = Tensor::<4>::from_data(TensorData::new(vals, [2, 1, 14, 28]), &device);
            let dmin = Tensor::<1>::from_data(TensorData::new(vec![1.0f32, 2.0], [2]), &device);
            let dmax = Tensor::<1>::from_data(TensorData::new(vec![10.0f32, 4.0], [2]), &device);
            let prior = MonoPriorConfig::new().from_dfm(inv, (16, 32), dmin, dmax).unwrap();
            assert_eq!(prior.dims(), [2, 1, 2, 4]);
            let p: Vec<f32> = prior.to_data().try_to_vec().unwrap();
            // A monotone ramp has no outliers: columns map to m̂ = 0, ⅓, ⅔, 1 → depths from dmax to dmin.
            for (b, (lo, hi)) in [(1.0f32, 10.0f32), (2.0, 4.0)].into_iter().enumerate() {
                let row = &p[b * 8..b * 8 + 4];
                assert!((row[0] - hi).abs() < 1e-4 && (row[3] - lo).abs() < 1e-4, "{row:?}");
                let m1 = inverse_depth_to_range(1.0 / 3.0, lo, hi);
                assert!((row[1] - m1).abs() < 1e-3, "{} vs {m1}", row[1]);
            }
            let bad = Tensor::<1>::from_data(TensorData::new(vec![5.0f32, 2.0], [2]), &device);
            let inv = Tensor::<4>::ones([2, 1, 14, 28], &device);
            let dmax = Tensor::<1>::from_data(TensorData::new(vec![4.0f32, 4.0], [2]), &device);
            assert!(matches!(
                MonoPriorConfig::new().from_dfm(inv, (16, 32), bad, dmax),
                Err(DfmError::Prior { batch: 0, .. })
            ));
        }
    }

    /// A 14×28 relative inverse depth whose columns are 1, 2, …, 28.
    fn column_ramp(device: &burn::tensor::Device) -> Tensor<4> {
        let vals: Vec<f32> = (0..14 * 28).map(|i| ((i % 28) as f32) + 1.0).collect();
        Tensor::<4>::from_data(TensorData::new(vals, [1, 1, 14, 28]), device)
    }

    /// `[1]` holding `r`.
    fn one(r: f32, device: &burn::tensor::Device) -> Tensor<1> {
        Tensor::<1>::from_data(TensorData::new(vec![r], [1]), device)
    }

    #[test]
    fn the_linear_range_maps_the_ramp_linearly_in_depth() {
        let device = crate::test_support::ndarray();
        // Columns of m̂ = 0, ⅓, ⅔, 1 over [2, 4]: linear gives 4, 10/3, 8/3, 2; inverse depth gives 4, 3, 2.4, 2.
        let (inv, range) = (column_ramp(&device), |r| one(r, &device));
        let prior = |mapping| -> Vec<f32> {
            let config = MonoPriorConfig::new().with_range(mapping);
            config.from_dfm(inv.clone(), (16, 32), range(2.0), range(4.0)).unwrap().to_data().try_to_vec().unwrap()
        };
        let (linear, inverse) = (prior(PriorRange::Depth), prior(PriorRange::InverseDepth));
        for (got, want) in linear[..4].iter().zip([4.0, 10.0 / 3.0, 8.0 / 3.0, 2.0]) {
            assert!((got - want).abs() < 1e-3, "linear: {linear:?}");
        }
        for (got, want) in inverse[..4].iter().zip([4.0, 3.0, 2.4, 2.0]) {
            assert!((got - want).abs() < 1e-3, "inverse depth: {inverse:?}");
        }
    }

    #[test]
    fn the_prior_at_the_input_resolution_takes_the_same_steps() {
        let device = crate::test_support::ndarray();
        // Columns of inverse depth 1..28 over [2, 4], resized to the 16×32 input itself (not 2×4): after the clamp
        // (k = 3 keeps the ramp) and min–max, the first column is the far end, the last the near end, and between
        // them 1/D is linear in the resized column (aligned corners: column j samples 1 + 27·j/31).
        let (inv, range) = (column_ramp(&device), |r| one(r, &device));
        let prior = MonoPriorConfig::new().from_dfm_at(inv, (16, 32), range(2.0), range(4.0)).unwrap();
        assert_eq!(prior.dims(), [1, 1, 16, 32]);
        let p: Vec<f32> = prior.to_data().try_to_vec().unwrap();
        for (j, got) in p[32 * 5..32 * 6].iter().enumerate() {
            let m_hat = j as f64 / 31.0;
            let want = 1.0 / (0.25 + (0.5 - 0.25) * m_hat);
            assert!((f64::from(*got) - want).abs() < 1e-4, "column {j}: {got} vs {want}");
        }
    }

    #[test]
    fn precomputed_prior_is_resized_and_validated() {
        for device in crate::dfm::test_devices() {
            // Neither the input size nor 1/8: resized to 1/8.
            let depth = Tensor::<4>::full([1, 1, 8, 16], 500.0, &device);
            let prior = MonoPriorConfig::new().precomputed(depth, (16, 32)).unwrap();
            assert_eq!(prior.dims(), [1, 1, 2, 4]);
            assert!(prior.to_data().try_to_vec::<f32>().unwrap().iter().all(|v| (v - 500.0).abs() < 1e-3));
            // At the input size: kept, value for value (the cascade samples it at each stage's pixels).
            let ramp: Vec<f32> = (0..16 * 32).map(|i| 100.0 + i as f32).collect();
            let full = Tensor::<4>::from_data(TensorData::new(ramp.clone(), [1, 1, 16, 32]), &device);
            let kept = MonoPriorConfig::new().precomputed(full, (16, 32)).unwrap();
            assert_eq!(kept.dims(), [1, 1, 16, 32]);
            assert_eq!(kept.to_data().try_to_vec::<f32>().unwrap(), ramp);
            let at_eighth = Tensor::<4>::full([1, 1, 2, 4], 7.0, &device);
            assert_eq!(MonoPriorConfig::new().precomputed(at_eighth, (16, 32)).unwrap().dims(), [1, 1, 2, 4]);
            let zeros = Tensor::<4>::zeros([1, 1, 2, 4], &device);
            assert!(matches!(
                MonoPriorConfig::new().precomputed(zeros, (16, 32)),
                Err(DfmError::Prior { field: "mono_prior", .. })
            ));
        }
    }
}
