//! Depth-map metrics (paper §IV-B): the RobustMVD pair — absolute relative error and the inlier ratio at τ = 1.03 —
//! plus the MAE and the e2/e4 outlier rates of the paper's Tables V and VI.
//!
//! Definitions, over the pixels with valid ground truth d > 0 (and inside the optional mask), with prediction d̂:
//! - `absrel` = mean |d̂ − d| / d, in percent (RobustMVD's `rel`, reported ×100 as Table III does);
//! - `inlier_1.03` = percentage of pixels with max(d / d̂, d̂ / d) < 1.03 (RobustMVD's τ);
//! - `mae` = mean |d̂ − d| in dataset units (DTU: mm);
//! - `e2`, `e4` = percentage of pixels with |d̂ − d| > 2 and > 4 dataset units.
//!
//! A missing prediction (d̂ ≤ 0 or not finite) counts as d̂ = 0: relative error 1, never an inlier, an e2/e4 outlier,
//! as RobustMVD treats invalid predictions. Optional median alignment (used for the DFM baselines) scales d̂ by
//! median(d) / median(d̂) over the pixels where both are valid. Image-level metrics average over images, each
//! image weighted equally (RobustMVD's protocol); [`DepthMetricsMean`] does that.

use serde::{Deserialize, Serialize};

/// The five depth metrics of one image or the mean over images. JSON keys are fixed: the trainer's
/// `summary.json` uses the same names.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DepthMetrics {
    /// Mean absolute relative error |d̂ − d| / d, in percent.
    pub absrel: f64,
    /// Percentage of pixels whose ratio max(d/d̂, d̂/d) is below 1.03.
    #[serde(rename = "inlier_1.03")]
    pub inlier_1_03: f64,
    /// Mean absolute error, in dataset units.
    pub mae: f64,
    /// Percentage of pixels off by more than 2 dataset units.
    pub e2: f64,
    /// Percentage of pixels off by more than 4 dataset units.
    pub e4: f64,
}

/// How to compare a prediction with the ground truth.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthEvalOptions {
    /// Scale the prediction by median(gt) / median(pred) first (RobustMVD's alignment for the DFM baselines).
    pub median_align: bool,
    /// The inlier threshold τ (RobustMVD: 1.03).
    pub inlier_threshold: f64,
    /// Ground-truth depths outside [min, max] are ignored; `None` keeps every d > 0.
    pub gt_range: Option<(f64, f64)>,
}

impl Default for DepthEvalOptions {
    fn default() -> Self {
        Self { median_align: false, inlier_threshold: 1.03, gt_range: None }
    }
}

/// The margin of [`worse_than_reference`]: a pixel counts as worse when its error exceeds the reference's by more
/// than this fraction of its true depth (1 %).
pub const WORSE_MARGIN: f64 = 0.01;

/// Percentage of the valid pixels (ground truth d > 0, inside `mask` and `opts.gt_range`) where `pred` is worse than
/// `reference` (e.g. the monocular prior the network was given) by more than `margin` of the depth:
/// |d̂ − d| > |d_ref − d| + margin·d, a missing prediction counting as d̂ = 0 as in [`depth_metrics`]. No
/// alignment. `None` when no pixel has valid ground truth.
pub fn worse_than_reference(
    pred: &[f32],
    reference: &[f32],
    gt: &[f32],
    mask: Option<&[bool]>,
    margin: f64,
    opts: &DepthEvalOptions,
) -> Option<f64> {
    assert!(pred.len() == gt.len() && reference.len() == gt.len(), "maps of different sizes");
    let positive = |x: f32| if x.is_finite() && x > 0.0 { x as f64 } else { 0.0 };
    let (mut worse, mut valid) = (0usize, 0usize);
    for i in 0..gt.len() {
        let d = gt[i] as f64;
        if !(d.is_finite()
            && d > 0.0
            && mask.is_none_or(|m| m[i])
            && opts.gt_range.is_none_or(|(lo, hi)| d >= lo && d <= hi))
        {
            continue;
        }
        valid += 1;
        worse += ((positive(pred[i]) - d).abs() > (positive(reference[i]) - d).abs() + margin * d) as usize;
    }
    (valid > 0).then(|| 100.0 * worse as f64 / valid as f64)
}

/// Metrics of one prediction against its ground truth (both row-major, the same size); `mask`, when given,
/// restricts the evaluation further. `None` when no pixel has valid ground truth.
pub fn depth_metrics(pred: &[f32], gt: &[f32], mask: Option<&[bool]>, opts: &DepthEvalOptions) -> Option<DepthMetrics> {
    assert_eq!(pred.len(), gt.len(), "prediction and ground truth differ in size");
    if let Some(m) = mask {
        assert_eq!(m.len(), gt.len(), "mask and ground truth differ in size");
    }
    let valid = |i: usize| -> bool {
        let d = gt[i] as f64;
        d.is_finite() && d > 0.0 && mask.is_none_or(|m| m[i]) && opts.gt_range.is_none_or(|(lo, hi)| d >= lo && d <= hi)
    };
    let pred_of = |i: usize| -> f64 {
        let p = pred[i] as f64;
        if p.is_finite() && p > 0.0 { p } else { 0.0 }
    };
    let pixels: Vec<usize> = (0..gt.len()).filter(|&i| valid(i)).collect();
    if pixels.is_empty() {
        return None;
    }
    let scale = if opts.median_align {
        let both: Vec<usize> = pixels.iter().copied().filter(|&i| pred_of(i) > 0.0).collect();
        let med_gt = median(both.iter().map(|&i| gt[i] as f64).collect());
        let med_pred = median(both.iter().map(|&i| pred_of(i)).collect());
        match (med_gt, med_pred) {
            (Some(g), Some(p)) if p > 0.0 => g / p,
            _ => 1.0,
        }
    } else {
        1.0
    };
    let (mut rel, mut inl, mut abs, mut e2, mut e4) = (0.0, 0usize, 0.0, 0usize, 0usize);
    for &i in &pixels {
        let d = gt[i] as f64;
        let p = pred_of(i) * scale;
        let err = (p - d).abs();
        rel += err / d;
        abs += err;
        if p > 0.0 && (d / p).max(p / d) < opts.inlier_threshold {
            inl += 1;
        }
        e2 += (err > 2.0) as usize;
        e4 += (err > 4.0) as usize;
    }
    let n = pixels.len() as f64;
    Some(DepthMetrics {
        absrel: 100.0 * rel / n,
        inlier_1_03: 100.0 * inl as f64 / n,
        mae: abs / n,
        e2: 100.0 * e2 as f64 / n,
        e4: 100.0 * e4 as f64 / n,
    })
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    Some(if v.len() % 2 == 1 { v[m] } else { 0.5 * (v[m - 1] + v[m]) })
}

/// The mean of per-image metrics, each image weighted equally.
#[derive(Clone, Debug, Default)]
pub struct DepthMetricsMean {
    sum: DepthMetrics,
    count: usize,
}

impl DepthMetricsMean {
    /// Adds one image's metrics.
    pub fn add(&mut self, m: &DepthMetrics) {
        self.sum.absrel += m.absrel;
        self.sum.inlier_1_03 += m.inlier_1_03;
        self.sum.mae += m.mae;
        self.sum.e2 += m.e2;
        self.sum.e4 += m.e4;
        self.count += 1;
    }

    /// Number of images added.
    pub fn count(&self) -> usize {
        self.count
    }

    /// The mean; `None` before any image was added.
    pub fn mean(&self) -> Option<DepthMetrics> {
        (self.count > 0).then(|| {
            let n = self.count as f64;
            DepthMetrics {
                absrel: self.sum.absrel / n,
                inlier_1_03: self.sum.inlier_1_03 / n,
                mae: self.sum.mae / n,
                e2: self.sum.e2 / n,
                e4: self.sum.e4 / n,
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) {
        assert!((a - b).abs() < 1e-9, "{a} vs {b}");
    }

    #[test]
    fn worse_than_the_reference_by_more_than_the_margin() {
        // d = 10 everywhere but an invalid pixel; reference errors 0, 0.5, 1, 0, 0; prediction errors 0.05 (within
        // 1 % of 10: not worse), 0.55 (0.05 worse: not > 0.1), 1.2 (0.2 worse: worse), missing (d̂ = 0: error 10,
        // worse), 0.2 (worse); the fifth pixel's GT is 0 (ignored).
        let gt = [10.0f32, 10.0, 10.0, 10.0, 10.0, 0.0];
        let reference = [10.0f32, 10.5, 9.0, 10.0, 10.0, 5.0];
        let pred = [10.05f32, 9.45, 11.2, f32::NAN, 10.2, 1.0];
        let opts = DepthEvalOptions::default();
        let got = worse_than_reference(&pred, &reference, &gt, None, WORSE_MARGIN, &opts).unwrap();
        close(got, 100.0 * 3.0 / 5.0);
        let mask = [true, true, true, false, false, true];
        close(worse_than_reference(&pred, &reference, &gt, Some(&mask), WORSE_MARGIN, &opts).unwrap(), 100.0 / 3.0);
        assert!(worse_than_reference(&[1.0], &[1.0], &[0.0], None, WORSE_MARGIN, &opts).is_none());
    }

    #[test]
    fn hand_computed_values() {
        // gt:   100  200  400  0 (invalid)  50
        // pred: 101  190  400  7            0 (missing)
        // |err|:  1   10    0  -            50
        // rel:  .01  .05    0  -             1   -> mean 1.06/4 = 0.265 -> 26.5 %
        // ratio 1.01 1.0526 1  -           inf  -> inliers 2/4 = 50 %
        // mae 61/4 = 15.25; >2: 10, 50 -> 50 %; >4: 10, 50 -> 50 %
        let gt = [100.0, 200.0, 400.0, 0.0, 50.0];
        let pred = [101.0, 190.0, 400.0, 7.0, 0.0];
        let m = depth_metrics(&pred, &gt, None, &DepthEvalOptions::default()).unwrap();
        close(m.absrel, 26.5);
        close(m.inlier_1_03, 50.0);
        close(m.mae, 15.25);
        close(m.e2, 50.0);
        close(m.e4, 50.0);
    }

    #[test]
    fn thresholds_are_strict_and_mask_applies() {
        // |err| exactly 2 and 4 are not outliers; 3 is an e2 outlier only. The masked pixel is ignored.
        let gt = [500.0, 500.0, 500.0, 500.0];
        let pred = [502.0, 504.0, 503.0, 1000.0];
        let mask = [true, true, true, false];
        let m = depth_metrics(&pred, &gt, Some(&mask), &DepthEvalOptions::default()).unwrap();
        close(m.e2, 100.0 * 2.0 / 3.0);
        close(m.e4, 0.0);
        close(m.mae, 3.0);
        // Ratios 1.004, 1.008, 1.006: all inliers.
        close(m.inlier_1_03, 100.0);
    }

    #[test]
    fn median_alignment_removes_a_global_scale() {
        let gt = [100.0, 220.0, 300.0, 410.0, 555.0];
        let pred: Vec<f32> = gt.iter().map(|d| d * 0.37).collect();
        let raw = depth_metrics(&pred, &gt, None, &DepthEvalOptions::default()).unwrap();
        assert!((raw.absrel - 63.0).abs() < 1e-4, "{raw:?}");
        let opts = DepthEvalOptions { median_align: true, ..Default::default() };
        let aligned = depth_metrics(&pred, &gt, None, &opts).unwrap();
        assert!(aligned.absrel < 1e-4 && aligned.inlier_1_03 == 100.0, "{aligned:?}");
    }

    #[test]
    fn no_valid_pixel_gives_none_and_means_weight_images_equally() {
        assert!(depth_metrics(&[1.0, 2.0], &[0.0, f32::NAN], None, &DepthEvalOptions::default()).is_none());
        let mut mean = DepthMetricsMean::default();
        assert!(mean.mean().is_none());
        mean.add(&DepthMetrics { absrel: 1.0, inlier_1_03: 90.0, mae: 2.0, e2: 10.0, e4: 0.0 });
        mean.add(&DepthMetrics { absrel: 3.0, inlier_1_03: 70.0, mae: 4.0, e2: 20.0, e4: 10.0 });
        let m = mean.mean().unwrap();
        assert_eq!(m, DepthMetrics { absrel: 2.0, inlier_1_03: 80.0, mae: 3.0, e2: 15.0, e4: 5.0 });
    }

    #[test]
    fn json_keys_are_the_trainers() {
        let json = serde_json::to_value(DepthMetrics::default()).unwrap();
        let mut keys: Vec<&String> = json.as_object().unwrap().keys().collect();
        keys.sort();
        assert_eq!(keys, ["absrel", "e2", "e4", "inlier_1.03", "mae"]);
    }
}
