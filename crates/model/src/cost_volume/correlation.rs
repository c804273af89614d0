//! Group-wise correlation and the visibility-weighted aggregation over source views, giving CV_raw: the paper's
//! CV_multi from the reference and warped source features (§III), built as MonoMVSNet's `stagenet` builds it.
//!
//! corr_i = mean over the C/G channels of each group of ref·warped_i → `[B, G, D, H, W]`;
//! w_i = softmax_D(Σ_G corr_i / T)/√C per pixel (T = 2); CV_raw = Σ_i w_i·corr_i / (Σ_i w_i + 1e-8).
//! Sources are visited one at a time so only one warped volume is alive at once. Where no gradient is needed on
//! the CPU backends, [`kernels::cost_volume`] computes the same values in one host pass (it decides which runs).

use burn::tensor::Tensor;
use burn::tensor::activation::softmax;

use super::warp::{feature_rows, sample_rows, warp_grid};

/// Group-wise correlation of `reference [B, C, H, W]` with `warped [B, C, D, H, W]` → `[B, G, D, H, W]`.
pub fn group_correlation(reference: Tensor<4>, warped: Tensor<5>, groups: usize) -> Tensor<5> {
    group_correlation_channels_last(channels_last(reference), warped.permute([0, 2, 3, 4, 1]), groups)
}

/// `[B, C, H, W]` → `[B, 1, H, W, C]`, the reference as [`group_correlation_channels_last`] takes it.
pub fn channels_last(reference: Tensor<4>) -> Tensor<5> {
    reference.permute([0, 2, 3, 1]).unsqueeze_dim(1)
}

/// Group-wise correlation, channels last: `reference [B, 1, H, W, C]`, `warped [B, D, H, W, C]` →
/// `[B, G, D, H, W]`.
pub fn group_correlation_channels_last(reference: Tensor<5>, warped: Tensor<5>, groups: usize) -> Tensor<5> {
    let [b, d, h, w, c] = warped.dims();
    let product = reference.mul(warped).reshape([b, d, h, w, groups, c / groups]);
    product.mean_dim(5).reshape([b, d, h, w, groups]).permute([0, 4, 1, 2, 3])
}

/// Running visibility-weighted sum of the per-source correlations.
#[derive(Debug)]
pub struct VisibilityAggregation {
    /// Temperature T of the per-pixel softmax over D.
    temperature: f64,
    /// 1/√C, the weights' scale.
    scale: f64,
    weighted: Option<Tensor<5>>,
    weights: Option<Tensor<4>>,
}

impl VisibilityAggregation {
    /// An empty aggregation for features of `channels` channels.
    pub fn new(channels: usize, temperature: f64) -> Self {
        Self { temperature, scale: 1.0 / (channels as f64).sqrt(), weighted: None, weights: None }
    }

    /// Adds one source's correlation `[B, G, D, H, W]`.
    pub fn add(&mut self, correlation: Tensor<5>) {
        let [b, _, d, h, w] = correlation.dims();
        let score = correlation.clone().sum_dim(1).reshape([b, d, h, w]).div_scalar(self.temperature);
        let weight = softmax(score, 1).mul_scalar(self.scale); // [B, D, H, W]
        let term = correlation.mul(weight.clone().unsqueeze_dim::<5>(1));
        self.weighted = Some(match self.weighted.take() {
            Some(sum) => sum + term,
            None => term,
        });
        self.weights = Some(match self.weights.take() {
            Some(sum) => sum + weight,
            None => weight,
        });
    }

    /// CV_raw `[B, G, D, H, W]`; `None` if no source was added.
    pub fn finish(self) -> Option<Tensor<5>> {
        let weighted = self.weighted?;
        let weights = self.weights?.add_scalar(1e-8).unsqueeze_dim::<5>(1);
        Some(weighted.div(weights))
    }
}

/// CV_raw of one stage: `reference [B, C, H, W]`, `sources` (V−1) × `[B, C, H, W]`, `matrices` (V−1) × `[B, 3, 4]`
/// (see [`crate::cameras::BatchCameras::warp_matrices`]), `hypotheses [B, D, H, W]` → `[B, G, D, H, W]`.
pub fn cost_volume(
    reference: Tensor<4>,
    sources: &[Tensor<4>],
    matrices: &[Tensor<3>],
    hypotheses: Tensor<4>,
    groups: usize,
    temperature: f64,
) -> Tensor<5> {
    kernels::cost_volume::cost_volume(reference, sources, matrices, hypotheses, groups, temperature, with_burn_ops)
}

/// [`cost_volume`] from burn ops (differentiable on every backend).
fn with_burn_ops(
    reference: Tensor<4>,
    sources: &[Tensor<4>],
    matrices: &[Tensor<3>],
    hypotheses: Tensor<4>,
    groups: usize,
    temperature: f64,
) -> Tensor<5> {
    let [_, channels, h, w] = reference.dims();
    let reference = channels_last(reference);
    let mut aggregation = VisibilityAggregation::new(channels, temperature);
    for (source, matrix) in sources.iter().zip(matrices) {
        let grid = warp_grid(matrix.clone(), hypotheses.clone(), h, w);
        let warped = sample_rows(feature_rows(source.clone()), &grid, h, w); // [B, D, H, W, C]
        aggregation.add(group_correlation_channels_last(reference.clone(), warped, groups));
    }
    aggregation.finish().expect("the cascade validates V ≥ 2 before building cost volumes")
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Distribution, TensorData, Tolerance};

    #[test]
    fn group_correlation_is_the_mean_product_per_group() {
        for device in crate::test_support::devices() {
            // C = 4, G = 2, D = 1, one pixel: groups {0,1}, {2,3}.
            let r = Tensor::<4>::from_data(TensorData::new(vec![1.0f32, 2.0, 3.0, 4.0], [1, 4, 1, 1]), &device);
            let s = Tensor::<5>::from_data(TensorData::new(vec![5.0f32, 6.0, 7.0, 8.0], [1, 4, 1, 1, 1]), &device);
            let c: Vec<f32> = group_correlation(r, s, 2).to_data().try_to_vec().unwrap();
            assert_eq!(c, vec![(5.0 + 12.0) / 2.0, (21.0 + 32.0) / 2.0]);
        }
    }

    #[test]
    fn aggregation_follows_the_formula() {
        for device in crate::test_support::devices() {
            let (g, d) = (2, 3);
            let c1 = Tensor::<5>::random([1, g, d, 2, 2], Distribution::Normal(0.0, 1.0), &device);
            let c2 = Tensor::<5>::random([1, g, d, 2, 2], Distribution::Normal(0.0, 1.0), &device);
            let mut agg = VisibilityAggregation::new(16, 2.0);
            agg.add(c1.clone());
            agg.add(c2.clone());
            let got = agg.finish().unwrap();
            // By hand on the host.
            let a: Vec<f32> = c1.to_data().try_to_vec().unwrap();
            let b: Vec<f32> = c2.to_data().try_to_vec().unwrap();
            let idx = |gi: usize, di: usize, p: usize| (gi * d + di) * 4 + p;
            let weights = |v: &[f32], p: usize| -> Vec<f64> {
                let s: Vec<f64> =
                    (0..d).map(|di| (0..g).map(|gi| v[idx(gi, di, p)] as f64).sum::<f64>() / 2.0).collect();
                let z: f64 = s.iter().map(|x| x.exp()).sum();
                s.iter().map(|x| x.exp() / z / 4.0).collect()
            };
            let mut expect = vec![0f32; g * d * 4];
            for p in 0..4 {
                let (wa, wb) = (weights(&a, p), weights(&b, p));
                for gi in 0..g {
                    for di in 0..d {
                        let i = idx(gi, di, p);
                        let num = wa[di] * a[i] as f64 + wb[di] * b[i] as f64;
                        expect[i] = (num / (wa[di] + wb[di] + 1e-8)) as f32;
                    }
                }
            }
            got.to_data().assert_approx_eq::<f32>(&TensorData::new(expect, [1, g, d, 2, 2]), Tolerance::absolute(1e-5));
        }
    }
    #[test]
    fn a_fronto_parallel_plane_peaks_at_its_hypothesis() {
        use crate::cameras::BatchCameras;
        use crate::cost_volume::hypotheses::initial_hypotheses;
        use crate::cost_volume::warp::warp_grid;
        use geometry::Camera;
        use nalgebra::{Matrix3, Matrix4, Point3, Rotation3};

        let (h, w, c, d) = (32usize, 40usize, 8usize, 8usize);
        let (dmin, dmax) = (2.0f64, 10.0f64);
        // The plane sits exactly on hypothesis 3 (uniform in inverse depth).
        let true_plane = 3;
        let z0 = 1.0 / (1.0 / dmin + (1.0 / dmax - 1.0 / dmin) * true_plane as f64 / (d - 1) as f64);
        let k = Matrix3::new(40.0, 0.0, 19.5, 0.0, 40.0, 15.5, 0.0, 0.0, 1.0);
        let reference = Camera::new(k, Matrix4::identity()).unwrap();
        // Source: 1 unit to the right, slightly rotated.
        let mut e = Matrix4::identity();
        e.fixed_view_mut::<3, 3>(0, 0).copy_from(Rotation3::from_euler_angles(0.02, -0.03, 0.01).matrix());
        e[(0, 3)] = -1.0;
        let source = Camera::new(k, e).unwrap();
        // A texture painted on the plane: four (sin φ_p, cos φ_p) pairs of phases along different directions,
        // so every pixel's feature vector has the same norm and, by Cauchy–Schwarz, the dot product with the
        // reference peaks only where the same point is sampled.
        let texture = |ch: usize, x: f64, y: f64| {
            let pair = ch / 2;
            let angle = 0.3 + 0.8 * pair as f64;
            let freq = 2.0 * std::f64::consts::PI / (0.7 + 0.2 * pair as f64);
            let phase = freq * (angle.cos() * x + angle.sin() * y) + pair as f64;
            if ch.is_multiple_of(2) { phase.sin() } else { phase.cos() }
        };
        // Render a view: intersect each pixel's ray with the world plane z = z0.
        let render = |cam: &Camera| -> Vec<f32> {
            let centre = cam.center();
            let mut img = vec![0f32; c * h * w];
            for v in 0..h {
                for u in 0..w {
                    let far = cam.unproject(u as f64, v as f64, 1.0);
                    let dir = far - centre;
                    let t = (z0 - centre.z) / dir.z;
                    let p: Point3<f64> = centre + dir * t;
                    for ch in 0..c {
                        img[(ch * h + v) * w + u] = texture(ch, p.x, p.y) as f32;
                    }
                }
            }
            img
        };
        for device in crate::test_support::devices() {
            let ref_feat = Tensor::<4>::from_data(TensorData::new(render(&reference), [1, c, h, w]), &device);
            let src_feat = Tensor::<4>::from_data(TensorData::new(render(&source), [1, c, h, w]), &device);
            let to_t = |m: Vec<f64>, shape: [usize; 4]| {
                Tensor::<4>::from_data(
                    TensorData::new(m.into_iter().map(|x| x as f32).collect::<Vec<_>>(), shape),
                    &device,
                )
            };
            let ks: Vec<f64> = [&reference, &source]
                .iter()
                .flat_map(|c| c.intrinsics.transpose().iter().copied().collect::<Vec<_>>())
                .collect();
            let es: Vec<f64> = [&reference, &source]
                .iter()
                .flat_map(|c| c.extrinsics.transpose().iter().copied().collect::<Vec<_>>())
                .collect();
            let cams = BatchCameras::from_tensors(&to_t(ks, [1, 2, 3, 3]), &to_t(es, [1, 2, 4, 4])).unwrap();
            let m = cams.warp_matrices(1.0, &device);
            let hyp = initial_hypotheses(
                Tensor::from_floats([dmin as f32], &device),
                Tensor::from_floats([dmax as f32], &device),
                d,
                h,
                w,
            );
            let visible: Vec<bool> =
                warp_grid(m[0].clone(), hyp.clone(), h, w).in_bounds.to_data().try_to_vec().unwrap();
            let cv = cost_volume(ref_feat, &[src_feat], &m, hyp, 4, 2.0);
            let score: Vec<f32> = cv.sum_dim(1).reshape([d, h, w]).to_data().try_to_vec().unwrap();
            let mut interior = 0;
            for p in 0..h * w {
                // Interior: every plane's sample lands inside the source, one pixel away from its border.
                let (v, u) = (p / w, p % w);
                if (0..d).all(|k| visible[k * h * w + p]) && u > 1 && v > 1 && u + 2 < w && v + 2 < h {
                    let best = (0..d).max_by(|&a, &b| score[a * h * w + p].total_cmp(&score[b * h * w + p])).unwrap();
                    let scores: Vec<f32> = (0..d).map(|k| score[k * h * w + p]).collect();
                    assert_eq!(best, true_plane, "pixel ({u}, {v}): scores {scores:?}");
                    interior += 1;
                }
            }
            assert!(interior > h * w / 3, "only {interior} interior pixels");
        }
    }

    /// Random features, a rig of two sources with rotations and translations such that part of each source
    /// projects outside the image and (for one) behind the camera, per-pixel hypotheses: the host pass of
    /// [`kernels::cost_volume`] gives the burn ops' values.
    #[test]
    fn the_host_pass_gives_the_burn_ops_values() {
        use crate::test_support::{Rng, devices, to_vec};
        use kernels::{Kernel, host_runs, without_host_kernels};
        for device in devices() {
            let (b, c, h, w, d, groups) = (2, 8, 9, 11, 5, 4);
            let mut rng = Rng::new(21);
            let reference = rng.tensor([b, c, h, w], -1.0, 1.0, &device);
            let sources =
                vec![rng.tensor([b, c, h, w], -1.0, 1.0, &device), rng.tensor([b, c, h, w], -1.0, 1.0, &device)];
            // Near-identity rotations, translations of a few pixels; the second item of source 2 looks backwards
            // for part of the image (negative depth row).
            let matrix = |rng: &mut Rng, backwards: bool| -> Vec<f32> {
                let z = if backwards { -0.2 } else { 0.0 };
                vec![
                    1.0 + rng.uniform(-0.05, 0.05),
                    rng.uniform(-0.05, 0.05),
                    rng.uniform(-3.0, 3.0),
                    rng.uniform(-20.0, 20.0),
                    rng.uniform(-0.05, 0.05),
                    1.0 + rng.uniform(-0.05, 0.05),
                    rng.uniform(-3.0, 3.0),
                    rng.uniform(-20.0, 20.0),
                    z * 0.01,
                    rng.uniform(-0.002, 0.002),
                    1.0 + z,
                    rng.uniform(-0.5, 0.5),
                ]
            };
            let matrices: Vec<Tensor<3>> = (0..2)
                .map(|i| {
                    let data: Vec<f32> = (0..b).flat_map(|item| matrix(&mut rng, i == 1 && item == 1)).collect();
                    Tensor::from_data(TensorData::new(data, [b, 3, 4]), &device)
                })
                .collect();
            let hypotheses = rng.tensor([b, d, h, w], 2.0, 12.0, &device);
            let before = host_runs(Kernel::CostVolume);
            let got = to_vec(&cost_volume(reference.clone(), &sources, &matrices, hypotheses.clone(), groups, 2.0));
            assert_eq!(host_runs(Kernel::CostVolume), before + 1, "the host pass ran on {device:?}");
            let want =
                to_vec(&without_host_kernels(|| cost_volume(reference, &sources, &matrices, hypotheses, groups, 2.0)));
            assert_eq!(host_runs(Kernel::CostVolume), before + 1, "switched off: the burn ops");
            assert_eq!(got.len(), want.len());
            let nonzero = want.iter().filter(|v| v.abs() > 1e-6).count();
            assert!(nonzero > want.len() / 2, "the rig must sample mostly inside the sources ({nonzero})");
            for (i, (a, r)) in got.iter().zip(&want).enumerate() {
                assert!((a - r).abs() <= 2e-5 * (1.0 + r.abs()), "element {i}: host {a} vs burn {r}");
            }
        }
    }
}
