//! Differentiable warping of source features onto the reference hypotheses (paper §III).
//!
//! For reference pixel (u, v) and hypothesis d the source pixel is π(M·[d·(u, v, 1); 1]) with M = P_src·P_ref⁻¹
//! (see [`crate::cameras::BatchCameras::warp_matrices`]). Per-pixel hypotheses make this a per-pixel, per-plane
//! map, sampled bilinearly with zeros padding and align_corners = true; the D planes are batched into one grid
//! `[B, D·H, W, 2]` (burn has no 3-D sampler).
//!
//! The sampler is [`sample_rows`]: the same values as burn's `grid_sample_2d` (checked in the tests), but
//! 8–30× cheaper to differentiate on the CPU backends, and channels-last for the correlation.

use burn::tensor::{Bool, Int, Tensor};

use crate::features::fpe::pixel_coordinates;

/// Depth below which a projected point counts as behind the source camera.
const MIN_DEPTH: f64 = 1e-6;

/// Sampling grid of a source view for the reference hypotheses.
#[derive(Clone, Debug)]
pub struct WarpGrid {
    /// `[B, D·H, W, 2]`: normalised (x, y) in the source image, align_corners = true.
    pub grid: Tensor<4>,
    /// `[B, D, H, W]`: the point is in front of the source camera and inside its image.
    pub in_bounds: Tensor<4, Bool>,
}

/// The grid for source images of size `src_h × src_w`: `matrix [B, 3, 4]` (M = P_src·P_ref⁻¹ at this stage),
/// `hypotheses [B, D, H, W]` (reference depths) → [`WarpGrid`]. Built from detached inputs: no gradient flows
/// into cameras or hypotheses (next-stage hypotheses are detached, as in MonoMVSNet; the paper does not say).
pub fn warp_grid(matrix: Tensor<3>, hypotheses: Tensor<4>, src_h: usize, src_w: usize) -> WarpGrid {
    let [b, d, h, w] = hypotheses.dims();
    let device = hypotheses.device();
    let (matrix, hypotheses) = (matrix.detach(), hypotheses.detach());
    let rotation = matrix.clone().slice([0..b, 0..3, 0..3]); // [B, 3, 3]
    let translation = matrix.slice([0..b, 0..3, 3..4]).reshape([b, 3, 1, 1]);
    let pixels = pixel_coordinates(h, w, &device).unsqueeze::<3>().repeat_dim(0, b); // [B, 3, HW]
    let rays = rotation.matmul(pixels).unsqueeze_dim::<4>(2); // [B, 3, 1, HW]
    let points = rays.mul(hypotheses.reshape([b, 1, d, h * w])) + translation; // [B, 3, D, HW]

    let z = points.clone().slice([0..b, 2..3]);
    let in_front = z.clone().greater_elem(MIN_DEPTH);
    let z = z.clamp_min(MIN_DEPTH);
    let x = points.clone().slice([0..b, 0..1]).div(z.clone());
    let y = points.slice([0..b, 1..2]).div(z);
    let x = x.div_scalar((src_w as f64 - 1.0) / 2.0).sub_scalar(1.0);
    let y = y.div_scalar((src_h as f64 - 1.0) / 2.0).sub_scalar(1.0);
    let inside = |t: &Tensor<4>| t.clone().greater_equal_elem(-1.0).bool_and(t.clone().lower_equal_elem(1.0));
    let in_bounds = in_front.clone().bool_and(inside(&x)).bool_and(inside(&y));
    // Points behind the camera sample nothing; far-off coordinates are clamped (still outside [−1, 1] by more
    // than a pixel, so they read zeros) to keep the sampler's integer conversion in range.
    let outside = in_front.bool_not();
    let x = x.mask_fill(outside.clone(), -2.0).clamp(-2.0, 2.0);
    let y = y.mask_fill(outside, -2.0).clamp(-2.0, 2.0);
    let grid = Tensor::cat(vec![x.reshape([b, d * h, w, 1]), y.reshape([b, d * h, w, 1])], 3);
    WarpGrid { grid, in_bounds: in_bounds.reshape([b, d, h, w]) }
}

/// Source features as rows for [`sample_rows`]: `[B, C, H_s, W_s]` → `[B·H_s·W_s, C]`.
pub fn feature_rows(source: Tensor<4>) -> Tensor<2> {
    let [b, c, h, w] = source.dims();
    source.reshape([b, c, h * w]).swap_dims(1, 2).reshape([b * h * w, c])
}

/// Bilinear sampling (zeros padding, align_corners = true) of `rows` (from [`feature_rows`] of a
/// `[B, C, src_h, src_w]` map) on a [`WarpGrid`], channels last: `[B, D, H, W, C]`.
///
/// The values of `grid_sample_2d(.., Bilinear, Zeros, align_corners = true)`, computed as four row gathers with fixed weights (the grid carries no
/// gradient): under autodiff each gather's backward is one scatter-add of `[N, C]` rows, far cheaper than
/// differentiating burn's generic `grid_sample_2d` decomposition, and the channels-last result feeds the
/// group-wise correlation without a transpose of the volume.
pub fn sample_rows(rows: Tensor<2>, grid: &WarpGrid, src_h: usize, src_w: usize) -> Tensor<5> {
    let [b, d, h, w] = grid.in_bounds.dims();
    let c = rows.dims()[1];
    let device = rows.device();
    let n = b * d * h * w;
    let coords = grid.grid.clone().reshape([n, 2]);
    // align_corners = true: x_pix = (x + 1)·(W − 1)/2.
    let x = coords.clone().slice([0..n, 0..1]).add_scalar(1.0).mul_scalar((src_w as f64 - 1.0) / 2.0);
    let y = coords.slice([0..n, 1..2]).add_scalar(1.0).mul_scalar((src_h as f64 - 1.0) / 2.0);
    let (x0, y0) = (x.clone().floor(), y.clone().floor());
    let (fx, fy) = (x - x0.clone(), y - y0.clone());
    // Row offset of each sample's batch item (integer arithmetic: f32 is exact only up to 2^24 rows).
    let item = Tensor::<1, Int>::arange(0..b as i64, &device)
        .reshape([b, 1])
        .repeat_dim(1, d * h * w)
        .reshape([n])
        .mul_scalar((src_h * src_w) as i64);
    let mut out: Option<Tensor<2>> = None;
    for (dx, dy) in [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)] {
        let xi = x0.clone().add_scalar(dx);
        let yi = y0.clone().add_scalar(dy);
        let wx = if dx == 0.0 { fx.clone().neg().add_scalar(1.0) } else { fx.clone() };
        let wy = if dy == 0.0 { fy.clone().neg().add_scalar(1.0) } else { fy.clone() };
        let valid = xi
            .clone()
            .greater_equal_elem(0.0)
            .bool_and(xi.clone().lower_equal_elem(src_w as f64 - 1.0))
            .bool_and(yi.clone().greater_equal_elem(0.0))
            .bool_and(yi.clone().lower_equal_elem(src_h as f64 - 1.0));
        let weight = (wx * wy).mask_fill(valid.bool_not(), 0.0); // [N, 1]
        let row = yi.clamp(0.0, src_h as f64 - 1.0).reshape([n]).int().mul_scalar(src_w as i64);
        let index = row + xi.clamp(0.0, src_w as f64 - 1.0).reshape([n]).int() + item.clone();
        let term = rows.clone().select(0, index).mul(weight);
        out = Some(match out {
            Some(acc) => acc + term,
            None => term,
        });
    }
    out.expect("four corners").reshape([b, d, h, w, c])
}

/// Warps `source [B, C, H, W]` onto the reference hypotheses: `[B, C, D, H, W]` and the in-bounds mask.
pub fn warp_features(source: Tensor<4>, matrix: Tensor<3>, hypotheses: Tensor<4>) -> (Tensor<5>, Tensor<4, Bool>) {
    let [_, _, sh, sw] = source.dims();
    let grid = warp_grid(matrix, hypotheses, sh, sw);
    let volume = sample_rows(feature_rows(source), &grid, sh, sw).permute([0, 4, 1, 2, 3]);
    (volume, grid.in_bounds)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cameras::BatchCameras;
    use crate::cost_volume::hypotheses::initial_hypotheses;
    use burn::tensor::{Device, Distribution, TensorData};
    use geometry::{Camera, reproject};
    use nalgebra::{Matrix3, Matrix4, Rotation3, Vector3};

    fn devices() -> Vec<Device> {
        crate::test_support::devices()
    }

    /// splitmix64 → uniform [0, 1): deterministic test randomness without a dev-dependency.
    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        }
        fn range(&mut self, lo: f64, hi: f64) -> f64 {
            lo + (hi - lo) * self.next()
        }
    }

    fn camera_tensors(cams: &[Camera], device: &Device) -> (Tensor<4>, Tensor<4>) {
        let v = cams.len();
        let k: Vec<f32> =
            cams.iter().flat_map(|c| c.intrinsics.transpose().iter().map(|x| *x as f32).collect::<Vec<_>>()).collect();
        let e: Vec<f32> =
            cams.iter().flat_map(|c| c.extrinsics.transpose().iter().map(|x| *x as f32).collect::<Vec<_>>()).collect();
        (
            Tensor::from_data(TensorData::new(k, [1, v, 3, 3]), device),
            Tensor::from_data(TensorData::new(e, [1, v, 4, 4]), device),
        )
    }

    #[test]
    fn identical_cameras_return_the_input_on_every_plane() {
        for device in devices() {
            let k = Matrix3::new(60.0, 0.0, 15.5, 0.0, 58.0, 11.0, 0.0, 0.0, 1.0);
            let mut e = Matrix4::identity();
            e.fixed_view_mut::<3, 3>(0, 0).copy_from(Rotation3::from_euler_angles(0.1, -0.2, 0.3).matrix());
            e[(2, 3)] = 4.0;
            let cam = Camera::new(k, e).unwrap();
            let (ki, ei) = camera_tensors(&[cam.clone(), cam], &device);
            let cams = BatchCameras::from_tensors(&ki, &ei).unwrap();
            let m = cams.warp_matrices(1.0, &device).remove(0);
            let src = Tensor::<4>::random([1, 3, 12, 16], Distribution::Default, &device);
            let hyp =
                initial_hypotheses(Tensor::from_floats([2.0], &device), Tensor::from_floats([9.0], &device), 4, 12, 16);
            let (warped, mask) = warp_features(src.clone(), m, hyp);
            let expect = src.unsqueeze_dim::<5>(2).repeat_dim(2, 4);
            warped.to_data().assert_approx_eq::<f32>(&expect.to_data(), burn::tensor::Tolerance::absolute(1e-4));
            assert!(mask.all().into_scalar::<bool>());
        }
    }

    #[test]
    fn warp_matches_a_float64_reprojection_for_random_cameras() {
        let mut rng = Rng(7);
        for device in devices() {
            for trial in 0..3 {
                let (h, w) = (10usize, 14usize);
                let mut cams = Vec::new();
                for _ in 0..2 {
                    let k = Matrix3::new(
                        rng.range(12.0, 20.0),
                        rng.range(-0.5, 0.5),
                        rng.range(5.0, 8.0),
                        0.0,
                        rng.range(12.0, 20.0),
                        rng.range(4.0, 6.0),
                        0.0,
                        0.0,
                        1.0,
                    );
                    let r = Rotation3::from_euler_angles(
                        rng.range(-0.08, 0.08),
                        rng.range(-0.08, 0.08),
                        rng.range(-0.08, 0.08),
                    );
                    let t = Vector3::new(rng.range(-0.3, 0.3), rng.range(-0.3, 0.3), rng.range(-0.2, 0.2));
                    let mut e = Matrix4::identity();
                    e.fixed_view_mut::<3, 3>(0, 0).copy_from(r.matrix());
                    e.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
                    cams.push(Camera::new(k, e).unwrap());
                }
                // A source whose value is an affine function of the pixel, so bilinear sampling is exact.
                let src: Vec<f32> =
                    (0..h).flat_map(|y| (0..w).map(move |x| 1.0 + 0.5 * x as f32 + 2.0 * y as f32)).collect();
                let src = Tensor::<4>::from_data(TensorData::new(src, [1, 1, h, w]), &device);
                // Random per-pixel hypotheses.
                let d = 3;
                let depths: Vec<f32> = (0..d * h * w).map(|_| rng.range(3.0, 8.0) as f32).collect();
                let hyp = Tensor::<4>::from_data(TensorData::new(depths.clone(), [1, d, h, w]), &device);
                let (ki, ei) = camera_tensors(&cams, &device);
                let batch = BatchCameras::from_tensors(&ki, &ei).unwrap();
                let m = batch.warp_matrices(1.0, &device).remove(0);
                let (warped, mask) = warp_features(src, m, hyp);
                let got: Vec<f32> = warped.to_data().try_to_vec().unwrap();
                let inside: Vec<bool> = mask.to_data().try_to_vec().unwrap();
                let mut checked = 0;
                for k in 0..d {
                    for y in 0..h {
                        for x in 0..w {
                            let i = (k * h + y) * w + x;
                            let (p, z) = reproject(&cams[0], &cams[1], x as f64, y as f64, depths[i] as f64).unwrap();
                            let ok = z > 0.0
                                && (0.0..=(w - 1) as f64).contains(&p.x)
                                && (0.0..=(h - 1) as f64).contains(&p.y);
                            // f32 rounding may flip the mask within a hair of the image border.
                            let margin =
                                p.x.abs()
                                    .min((p.x - (w - 1) as f64).abs())
                                    .min(p.y.abs())
                                    .min((p.y - (h - 1) as f64).abs());
                            if margin > 1e-3 {
                                assert_eq!(inside[i], ok, "trial {trial}: mask at plane {k}, ({x}, {y}) → {p:?}");
                            }
                            if ok {
                                let expect = 1.0 + 0.5 * p.x + 2.0 * p.y;
                                assert!((got[i] as f64 - expect).abs() < 2e-3, "{} vs {expect}", got[i]);
                                checked += 1;
                            }
                        }
                    }
                }
                assert!(checked > d * h * w / 3, "too few in-bounds samples ({checked}) to test anything");
            }
        }
    }

    #[test]
    fn points_behind_the_source_read_zeros() {
        let device = Device::flex();
        // Source camera looking the opposite way: every reference point is behind it.
        let k = Matrix3::new(10.0, 0.0, 3.5, 0.0, 10.0, 3.5, 0.0, 0.0, 1.0);
        let flip = Rotation3::from_euler_angles(0.0, std::f64::consts::PI, 0.0);
        let mut e = Matrix4::identity();
        e.fixed_view_mut::<3, 3>(0, 0).copy_from(flip.matrix());
        let cams = [Camera::new(k, Matrix4::identity()).unwrap(), Camera::new(k, e).unwrap()];
        let (ki, ei) = camera_tensors(&cams, &device);
        let m = BatchCameras::from_tensors(&ki, &ei).unwrap().warp_matrices(1.0, &device).remove(0);
        let src = Tensor::<4>::ones([1, 2, 8, 8], &device);
        let hyp = initial_hypotheses(Tensor::from_floats([1.0], &device), Tensor::from_floats([5.0], &device), 2, 8, 8);
        let (warped, mask) = warp_features(src, m, hyp);
        assert_eq!(warped.abs().sum().into_scalar::<f32>(), 0.0);
        assert!(!mask.any().into_scalar::<bool>());
    }
    #[test]
    fn row_sampler_equals_grid_sample_including_out_of_bounds() {
        use burn::tensor::ops::{GridSampleOptions, GridSamplePaddingMode, InterpolateMode};
        let mut rng = Rng(11);
        for device in devices() {
            let (b, c, sh, sw, d, h, w) = (2, 3, 6, 9, 2, 4, 5);
            let src = Tensor::<4>::random([b, c, sh, sw], Distribution::Normal(0.0, 1.0), &device);
            // Normalised coordinates in [−1.3, 1.3]: inside, on the border and partly or fully outside.
            let coords: Vec<f32> = (0..b * d * h * w * 2).map(|_| rng.range(-1.3, 1.3) as f32).collect();
            let grid = Tensor::<4>::from_data(TensorData::new(coords, [b, d * h, w, 2]), &device);
            let options = GridSampleOptions::new(InterpolateMode::Bilinear)
                .with_padding_mode(GridSamplePaddingMode::Zeros)
                .with_align_corners(true);
            let expect = src.clone().grid_sample_2d(grid.clone(), options).reshape([b, c, d, h, w]);
            let warp = WarpGrid { grid, in_bounds: Tensor::<4, Bool>::empty([b, d, h, w], &device) };
            let got = sample_rows(feature_rows(src), &warp, sh, sw).permute([0, 4, 1, 2, 3]);
            got.to_data().assert_approx_eq::<f32>(&expect.to_data(), burn::tensor::Tolerance::absolute(1e-5));
        }
    }
}
