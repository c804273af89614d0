//! Depth hypotheses (paper §IV-A: "inverse depth sampling" of 8, 8, 4, 4 hypotheses): stage 1 samples D_1 planes
//! uniformly in inverse depth over [dmin, dmax]; later stages centre a per-pixel window on the previous stage's final
//! depth (detached, as MonoMVSNet), in inverse depth (the window: DESIGN.md "Choices").
//!
//! Hypotheses are always returned in ascending depth along D (`[B, D, H, W]`), so index 0 is the nearest plane.

use burn::tensor::{Int, Tensor};

use kernels::resize::upsample2x;

/// How the window of a later stage is sized from the previous stage's inverse-depth spacing s and the ratio r.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RangeSchedule {
    /// The window spans 1/d ± r·s (MonoMVSNet `schedule_inverse_range`), D planes across it.
    #[serde(alias = "HalfWidth")]
    HalfWidth,
    /// The new spacing is r·s (the literal reading of r), so the window is ±r·s·(D−1)/2.
    #[serde(alias = "Spacing")]
    Spacing,
}

/// Stage-1 hypotheses: `depth_min, depth_max [B]` → `[B, D, H, W]`, uniform in inverse depth, d_0 = dmin,
/// d_{D−1} = dmax.
pub fn initial_hypotheses(
    depth_min: Tensor<1>,
    depth_max: Tensor<1>,
    planes: usize,
    height: usize,
    width: usize,
) -> Tensor<4> {
    let [b] = depth_min.dims();
    let device = depth_min.device();
    let near = depth_min.recip().reshape([b, 1]);
    let far = depth_max.recip().reshape([b, 1]);
    let t = plane_fractions(planes, &device).reshape([1, planes]);
    let inverse = near.clone() + (far - near).mul(t);
    inverse.recip().reshape([b, planes, 1, 1]).expand([b, planes, height, width]).detach()
}

/// k/(D−1) for k = 0..D−1 as `[D]` (0 for D = 1).
fn plane_fractions(planes: usize, device: &burn::tensor::Device) -> Tensor<1> {
    let k = Tensor::<1, Int>::arange(0..planes as i64, device).float();
    k.div_scalar((planes.max(2) - 1) as f64)
}

/// Per-pixel inverse-depth spacing of uniform-in-inverse-depth hypotheses `[B, D, H, W]` → `[B, H, W]`.
pub fn inverse_spacing(hypotheses: Tensor<4>) -> Tensor<3> {
    let [b, _, h, w] = hypotheses.dims();
    let first = hypotheses.clone().slice([0..b, 0..1]).recip();
    let second = hypotheses.slice([0..b, 1..2]).recip();
    (first - second).abs().reshape([b, h, w])
}

/// Later-stage hypotheses at twice the previous resolution.
///
/// `previous_depth [B, h, w]` (the previous stage's final D_mvs; detached here), `previous_hypotheses
/// [B, D', h, w]`, `depth_min/max [B]` → `[B, D, 2h, 2w]`. The centre 1/d and the spacing are upsampled ×2
/// bilinearly (align_corners = true, as MonoMVSNet's trilinear resize of the inverse planes); the window is
/// shifted, where needed, to stay inside [1/dmax, 1/dmin] so no plane leaves the scene range.
pub fn refined_hypotheses(
    previous_depth: Tensor<3>,
    previous_hypotheses: Tensor<4>,
    depth_min: Tensor<1>,
    depth_max: Tensor<1>,
    planes: usize,
    ratio: f64,
    schedule: RangeSchedule,
) -> Tensor<4> {
    let [b, h, w] = previous_depth.dims();
    let device = previous_depth.device();
    let centre = previous_depth.detach().clamp_min(1e-6).recip().reshape([b, 1, h, w]);
    let spacing = inverse_spacing(previous_hypotheses.detach()).reshape([b, 1, h, w]);
    let centre = upsample2x(centre); // [B, 1, 2h, 2w]
    let spacing = upsample2x(spacing);

    let near = depth_min.recip().reshape([b, 1, 1, 1]);
    let far = depth_max.recip().reshape([b, 1, 1, 1]);
    let widen = match schedule {
        RangeSchedule::HalfWidth => ratio,
        RangeSchedule::Spacing => ratio * (planes.max(2) - 1) as f64 / 2.0,
    };
    // Half-width in inverse depth, at most half the scene range so the window fits.
    let half = spacing.mul_scalar(widen).min_pair((near.clone() - far.clone()).div_scalar(2.0));
    let centre = centre.max_pair(far + half.clone()).min_pair(near - half.clone());

    // Plane k at 1/d = c + h·(1 − 2k/(D−1)): k = 0 is the nearest (largest inverse depth).
    let t = plane_fractions(planes, &device).mul_scalar(-2.0).add_scalar(1.0).reshape([1, planes, 1, 1]);
    (centre + half.mul(t)).recip().detach()
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, TensorData};

    fn devices() -> Vec<Device> {
        crate::test_support::devices()
    }

    #[test]
    fn stage_one_is_uniform_in_inverse_depth_and_spans_the_range() {
        for device in devices() {
            let dmin = Tensor::<1>::from_floats([425.0, 2.0], &device);
            let dmax = Tensor::<1>::from_floats([935.0, 10.0], &device);
            let hyp = initial_hypotheses(dmin, dmax, 8, 3, 4);
            assert_eq!(hyp.dims(), [2, 8, 3, 4]);
            let v: Vec<f32> = hyp.to_data().try_to_vec().unwrap();
            for (b, (lo, hi)) in [(425.0f64, 935.0f64), (2.0, 10.0)].into_iter().enumerate() {
                let plane = |k: usize| v[((b * 8 + k) * 3 + 1) * 4 + 2] as f64;
                assert!((plane(0) - lo).abs() < 1e-3 * lo && (plane(7) - hi).abs() < 1e-3 * hi);
                let step = 1.0 / plane(1) - 1.0 / plane(0);
                for k in 1..8 {
                    assert!(plane(k) > plane(k - 1), "ascending");
                    let s = 1.0 / plane(k) - 1.0 / plane(k - 1);
                    assert!((s - step).abs() < 1e-5 * step.abs(), "uniform in inverse depth: {s} vs {step}");
                }
                assert!((step - (1.0 / hi - 1.0 / lo) / 7.0).abs() < 1e-4 * step.abs());
            }
        }
    }

    #[test]
    fn later_stages_bracket_the_previous_estimate_with_the_scheduled_spacing() {
        for device in devices() {
            let (dmin, dmax) = (Tensor::<1>::from_floats([1.0], &device), Tensor::<1>::from_floats([10.0], &device));
            let prev_hyp = initial_hypotheses(dmin.clone(), dmax.clone(), 8, 2, 2);
            let s1 = (1.0 - 0.1) / 7.0;
            // A smooth previous depth map well inside the range.
            let prev = Tensor::<3>::from_data(TensorData::new(vec![2.0f32, 2.5, 3.0, 4.0], [1, 2, 2]), &device);
            for (schedule, planes, half) in
                [(RangeSchedule::HalfWidth, 8, 0.5 * s1), (RangeSchedule::Spacing, 4, 0.5 * s1 * 1.5)]
            {
                let hyp = refined_hypotheses(
                    prev.clone(),
                    prev_hyp.clone(),
                    dmin.clone(),
                    dmax.clone(),
                    planes,
                    0.5,
                    schedule,
                );
                assert_eq!(hyp.dims(), [1, planes, 4, 4]);
                let v: Vec<f32> = hyp.to_data().try_to_vec().unwrap();
                // The corners of the ×2 map coincide with the coarse pixels (align_corners).
                for (idx, d) in [(0usize, 2.0f64), (3, 2.5), (12, 3.0), (15, 4.0)] {
                    let planes_at: Vec<f64> = (0..planes).map(|k| v[k * 16 + idx] as f64).collect();
                    assert!(planes_at[0] < d && d < planes_at[planes - 1], "{planes_at:?} must bracket {d}");
                    let near = 1.0 / planes_at[0];
                    let far = 1.0 / planes_at[planes - 1];
                    assert!(((near + far) / 2.0 - 1.0 / d).abs() < 1e-5, "centred on 1/d");
                    assert!(((near - far) / 2.0 - half).abs() < 1e-5, "half-width {} vs {half}", (near - far) / 2.0);
                }
            }
        }
    }

    #[test]
    fn windows_at_the_range_limits_are_shifted_inside() {
        let device = Device::flex();
        let (dmin, dmax) = (Tensor::<1>::from_floats([1.0], &device), Tensor::<1>::from_floats([10.0], &device));
        let prev_hyp = initial_hypotheses(dmin.clone(), dmax.clone(), 8, 1, 1);
        let prev = Tensor::<3>::from_floats([[[10.0]]], &device);
        let hyp = refined_hypotheses(prev, prev_hyp, dmin, dmax, 4, 0.5, RangeSchedule::HalfWidth);
        let v: Vec<f32> = hyp.to_data().try_to_vec().unwrap();
        // [1, 4, 2, 2]: the four planes of pixel 0 are v[0], v[4], v[8], v[12].
        let planes: Vec<f32> = (0..4).map(|k| v[4 * k]).collect();
        assert!((planes[3] - 10.0).abs() < 1e-3 && planes[0] < 10.0, "{planes:?}");
        assert!(planes.windows(2).all(|p| p[0] < p[1]), "ascending {planes:?}");
    }
}
