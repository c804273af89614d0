//! Frustoconical positional encoding, FPE (paper App. A-1: sinusoidal codes "along x, y, and depth dimensions
//! based on the camera frustum geometry", fused with the features before the cost volume, following MonoMVSNet).
//!
//! Default placement (`Features`): per view at 1/8, from that view's own K. Its depth coordinate by default
//! (`Frustum`, the full model): the view's frustum sampled at D_pe = 8 depths uniform in inverse depth over
//! [dmin, dmax] (MonoMVSNet's CVPE hypotheses, `init_inverse_range` with `pe_num = 8`); each sample's 3-D point
//! (X, Y min–max normalised over the frustum, Z = (d − dmin)/(dmax − dmin), as MVSFormer++'s FPE) gets sin/cos
//! codes, the D_pe samples are folded into channels (as MonoMVSNet folds its D hypotheses before its encoder) and a
//! 1×1 conv projects them to 64 channels, added to the 1/8 features before side-view attention. Our alternatives:
//! `Mono` (the ray coordinates x/z, y/z and, for the reference only, z = (D_mono − dmin)/(dmax − dmin)) and
//! `None` (rays only). The MVSFormer++ placement (`CostVolume`) encodes the 3-D point of every stage-1 hypothesis
//! and adds the projection to CV_raw of stage 1.

use crate::cost_volume::hypotheses::initial_hypotheses;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::tensor::{Device, Tensor};
use kernels::conv::Convolve;

/// Where the encoding enters the network.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FpePlacement {
    /// On every view's 1/8 FPN features, before side-view attention (the paper, MonoMVSNet).
    #[serde(alias = "Features")]
    Features,
    /// On the stage-1 cost volume CV_raw, from each hypothesis' 3-D point (MVSFormer++).
    #[serde(alias = "CostVolume")]
    CostVolume,
}

/// What the encoding's depth coordinate z is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FpeDepth {
    /// Every view's frustum at `frustum_depths` depths uniform in inverse depth over [dmin, dmax], their 3-D
    /// points encoded and folded into channels (paper App. A-1, following MonoMVSNet's CVPE hypotheses; the
    /// `features` placement; the full model and every Table V row).
    Frustum,
    /// The reference view's D_mono, (D_mono − dmin)/(dmax − dmin), zero for the sources, on the ray coordinates
    /// (ours, not the paper's; the `features` placement; the quickstart's).
    Mono,
    /// Each stage-1 hypothesis' depth: the encoding of every hypothesis' 3-D point, as MonoMVSNet's CVPE and
    /// MVSFormer++ (the `cost_volume` placement).
    Hypotheses,
    /// Zero: rays only, no depth (ours; the `features` placement).
    None,
}

common::settings! {
/// Configuration of the [`FrustoconicalEncoding`].
pub struct FpeConfig {
    /// Frequencies per axis; each gives a sin and a cos code (4 → 8 codes per axis, 24 in all).
    pub frequencies: usize = 4 => with_frequencies,
    /// Where the encoding is added.
    pub placement: FpePlacement = FpePlacement::Features => with_placement,
    /// The depth coordinate: `frustum`, `mono` or `none` with the `features` placement, `hypotheses` with
    /// `cost_volume`.
    pub depth: FpeDepth = FpeDepth::Frustum => with_depth,
    /// D_pe, the depths at which `frustum` samples each view's frustum (MonoMVSNet's `pe_num`).
    pub frustum_depths: usize = 8 => with_frustum_depths,
}
}

/// The FPE: fixed sinusoidal codes of the frustum coordinates and a learnt 1×1 projection.
#[derive(Module, Debug)]
pub struct FrustoconicalEncoding {
    /// 1×1 conv, weight `[C_out, 3·2F·S, 1, 1]` with bias; C_out = 64 (features) or G_1 (cost volume); S = D_pe
    /// with the `frustum` depth, else 1.
    pub projection: Conv2d,
    /// Frequencies per axis F.
    pub frequencies: usize,
    /// Where it is added.
    #[module(skip)]
    pub placement: FpePlacement,
    /// Its depth coordinate.
    #[module(skip)]
    pub depth: FpeDepth,
    /// D_pe of the `frustum` depth.
    #[module(skip)]
    pub frustum_depths: usize,
}

/// The depth coordinate given to [`FrustoconicalEncoding::encode_views`].
#[allow(clippy::large_enum_variant)] // one value per forward pass, moved once: boxing would only add an allocation
pub enum ViewDepth {
    /// Rays only: z = 0 for every view.
    None,
    /// The reference's normalised prior `[B, h, w]` (clamped to [0, 1]), zero for the sources.
    Reference(Tensor<3>),
    /// Each view's frustum at D_pe depths uniform in inverse depth over its item's `[dmin, dmax]` (`[B]` each).
    Frustum {
        /// d_min per item `[B]`.
        depth_min: Tensor<1>,
        /// d_max per item `[B]`.
        depth_max: Tensor<1>,
    },
}

impl FpeConfig {
    /// Builds the encoding projecting to `out_channels` (64 for `Features`, G_1 for `CostVolume`).
    pub fn init(&self, out_channels: usize, device: &Device) -> FrustoconicalEncoding {
        let samples = if self.depth == FpeDepth::Frustum { self.frustum_depths } else { 1 };
        FrustoconicalEncoding {
            projection: Conv2dConfig::new([6 * self.frequencies * samples, out_channels], [1, 1]).init(device),
            frequencies: self.frequencies,
            placement: self.placement,
            depth: self.depth,
            frustum_depths: self.frustum_depths,
        }
    }
}

/// `[N, 3, L]` coordinates in [0, 1] → `[N, 3·2F, L]`: sin(2^k·π·p), cos(2^k·π·p) for k < F.
pub fn sinusoidal_codes(coords: Tensor<3>, frequencies: usize) -> Tensor<3> {
    let mut codes = Vec::with_capacity(2 * frequencies);
    for k in 0..frequencies {
        let scaled = coords.clone().mul_scalar(std::f64::consts::PI * (1u64 << k) as f64);
        codes.push(scaled.clone().sin());
        codes.push(scaled.cos());
    }
    Tensor::cat(codes, 1)
}

/// `[3, h·w]`: homogeneous pixel coordinates (u, v, 1), u = column, v = row, row-major.
pub fn pixel_coordinates(h: usize, w: usize, device: &Device) -> Tensor<2> {
    let u = Tensor::<1, burn::tensor::Int>::arange(0..w as i64, device).float().reshape([1, w]).repeat_dim(0, h);
    let v = Tensor::<1, burn::tensor::Int>::arange(0..h as i64, device).float().reshape([h, 1]).repeat_dim(1, w);
    Tensor::cat(vec![u.reshape([1, h * w]), v.reshape([1, h * w]), Tensor::ones([1, h * w], device)], 0)
}

/// The encoded coordinates of 3-D points along each pixel's ray (MVSFormer++'s FPE): `inverse_intrinsics [N, 3, 3]`,
/// `depths [N, D, h, w]` (the depth of each sample), `depth_min/max [N]` → `[N, 3, D·h·w]`: X and Y min–max
/// normalised over the N-th frustum's points, Z = (d − dmin)/(dmax − dmin) clamped to [0, 1].
pub fn frustum_coordinates(
    inverse_intrinsics: Tensor<3>,
    depths: Tensor<4>,
    depth_min: Tensor<1>,
    depth_max: Tensor<1>,
) -> Tensor<3> {
    let [n, d, h, w] = depths.dims();
    let device = depths.device();
    let pixels = pixel_coordinates(h, w, &device).unsqueeze::<3>().repeat_dim(0, n);
    let rays = inverse_intrinsics.matmul(pixels); // [N, 3, hw], z = 1 for an upper-triangular K
    let depth = depths.reshape([n, 1, d, h * w]);
    let points = rays.unsqueeze_dim::<4>(2).mul(depth.clone()); // [N, 3, D, hw]
    let xy = min_max(points.slice([0..n, 0..2]).reshape([n, 2, d * h * w]));
    let lo = depth_min.reshape([n, 1, 1]);
    let range = (depth_max.reshape([n, 1, 1]) - lo.clone()).clamp_min(1e-6);
    let z = (depth.reshape([n, 1, d * h * w]) - lo).div(range).clamp(0.0, 1.0);
    Tensor::cat(vec![xy, z], 1)
}

/// Min–max normalisation of `[N, C, L]` over L, per (N, C), to [0, 1].
fn min_max(x: Tensor<3>) -> Tensor<3> {
    let lo = x.clone().min_dim(2);
    let hi = x.clone().max_dim(2);
    (x - lo.clone()).div((hi - lo).add_scalar(1e-6))
}

impl FrustoconicalEncoding {
    /// `Features` placement: the encoding of every view's 1/8 map.
    ///
    /// `inverse_intrinsics [B·V, 3, 3]` (K_l⁻¹ at 1/8, item-major), `depth` the depth coordinate → `[B·V, C_out, h, w]`.
    pub fn encode_views(
        &self,
        inverse_intrinsics: Tensor<3>,
        depth: ViewDepth,
        views: usize,
        h: usize,
        w: usize,
    ) -> Tensor<4> {
        let device = inverse_intrinsics.device();
        let n = inverse_intrinsics.dims()[0];
        let batch = n / views;
        let ref_z = match depth {
            ViewDepth::Frustum { depth_min, depth_max } => {
                let per_view = |d: Tensor<1>| d.reshape([batch, 1]).repeat_dim(1, views).reshape([n]);
                let (lo, hi) = (per_view(depth_min), per_view(depth_max));
                let samples = initial_hypotheses(lo.clone(), hi.clone(), self.frustum_depths, h, w);
                let coords = frustum_coordinates(inverse_intrinsics, samples, lo, hi); // [N, 3, S·hw]
                // [N, 6F, S, h·w] → channels c·S + s, the samples folded into channels.
                let codes = sinusoidal_codes(coords, self.frequencies);
                let channels = 6 * self.frequencies * self.frustum_depths;
                return self.projection.convolve(codes.reshape([n, channels, h, w]));
            }
            ViewDepth::Reference(z) => z.clamp(0.0, 1.0).reshape([batch, 1, h * w]),
            ViewDepth::None => Tensor::zeros([batch, 1, h * w], &device),
        };
        let pixels = pixel_coordinates(h, w, &device).unsqueeze::<3>().repeat_dim(0, n);
        let rays = inverse_intrinsics.matmul(pixels); // [N, 3, hw]
        let z = rays.clone().slice([0..n, 2..3]);
        let xy = min_max(rays.slice([0..n, 0..2]).div(z)); // [N, 2, hw]
        let depth =
            Tensor::cat(vec![ref_z, Tensor::zeros([batch, views - 1, h * w], &device)], 1).reshape([n, 1, h * w]);
        let coords = Tensor::cat(vec![xy, depth], 1);
        let codes = sinusoidal_codes(coords, self.frequencies).reshape([n, 6 * self.frequencies, h, w]);
        self.projection.convolve(codes)
    }

    /// `CostVolume` placement: the encoding of every stage-1 hypothesis' 3-D point in the reference frame.
    ///
    /// `inverse_intrinsics [B, 3, 3]` (reference K⁻¹ at 1/8), `hypotheses [B, D, h, w]`, `depth_min/max [B]`
    /// → `[B, C_out, D, h, w]` to add to CV_raw. X and Y are min–max normalised over the volume, Z over [dmin, dmax].
    pub fn encode_volume(
        &self,
        inverse_intrinsics: Tensor<3>,
        hypotheses: Tensor<4>,
        depth_min: Tensor<1>,
        depth_max: Tensor<1>,
    ) -> Tensor<5> {
        let [b, d, h, w] = hypotheses.dims();
        let codes = sinusoidal_codes(
            frustum_coordinates(inverse_intrinsics, hypotheses, depth_min, depth_max),
            self.frequencies,
        );
        // A 1×1 conv is point-wise: run it on [B, 6F, D·h, w].
        let out = self.projection.convolve(codes.reshape([b, 6 * self.frequencies, d * h, w]));
        let c = out.dims()[1];
        out.reshape([b, c, d, h, w])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_are_sin_and_cos_of_scaled_coordinates() {
        let device = crate::test_support::ndarray();
        let coords = Tensor::<3>::from_floats([[[0.25], [0.5], [1.0]]], &device);
        let codes: Vec<f32> = sinusoidal_codes(coords, 2).to_data().try_to_vec().unwrap();
        let pi = std::f32::consts::PI;
        let expect = [
            (0.25 * pi).sin(),
            (0.5 * pi).sin(),
            pi.sin(),
            (0.25 * pi).cos(),
            (0.5 * pi).cos(),
            pi.cos(),
            (0.5 * pi).sin(),
            pi.sin(),
            (2.0 * pi).sin(),
            (0.5 * pi).cos(),
            pi.cos(),
            (2.0 * pi).cos(),
        ];
        for (g, e) in codes.iter().zip(expect) {
            assert!((g - e).abs() < 1e-5, "{codes:?}");
        }
    }

    #[test]
    fn view_encoding_depends_on_the_prior_only_for_the_reference() {
        for device in crate::test_support::devices() {
            let k_inv = Tensor::<2>::from_floats([[0.02, 0.0, -0.1], [0.0, 0.02, -0.1], [0.0, 0.0, 1.0]], &device);
            let k_inv = k_inv.unsqueeze::<3>().repeat_dim(0, 2 * 3);
            let (h, w) = (4, 6);
            let z0 = Tensor::<3>::zeros([2, h, w], &device);
            let z1 = Tensor::<3>::ones([2, h, w], &device).mul_scalar(0.7);
            let fpe = FpeConfig::new().with_depth(FpeDepth::Mono).init(64, &device);
            let a = fpe.encode_views(k_inv.clone(), ViewDepth::Reference(z0), 3, h, w);
            let b = fpe.encode_views(k_inv, ViewDepth::Reference(z1), 3, h, w);
            assert_eq!(a.dims(), [6, 64, h, w]);
            let diff: Vec<f32> =
                (a - b).abs().sum_dim(3).sum_dim(2).sum_dim(1).reshape([6]).to_data().try_to_vec().unwrap();
            // Views 0 (item 0) and 3 (item 1) are references; the sources ignore the prior.
            for (i, d) in diff.iter().enumerate() {
                assert_eq!(*d > 1e-4, i % 3 == 0, "{diff:?}");
            }
        }
    }

    /// The frustum depth against an f64 hand computation: D_pe depths uniform in inverse depth over each item's
    /// [dmin, dmax] (MonoMVSNet's `init_inverse_range`), each pixel's 3-D point K⁻¹(u, v, 1)·d, X and Y min–max
    /// normalised over the view's frustum, Z over [dmin, dmax], sin/cos codes folded as channel c·D_pe + s, then
    /// the 1×1 projection.
    #[test]
    fn frustum_encoding_matches_a_hand_computation() {
        for device in crate::test_support::devices() {
            let (batch, views, h, w, samples, f) = (2usize, 2usize, 2usize, 3usize, 3usize, 2usize);
            let fpe = FpeConfig::new().with_frequencies(f).with_frustum_depths(samples).init(5, &device);
            let ranges = [(2.0f64, 8.0f64), (0.5, 1.5)];
            // Per view (item-major) K⁻¹ of fx, fy, cx, cy.
            let cams = [(3.0f64, 2.5, 1.0, 0.5), (2.0, 2.0, 1.5, 1.0), (4.0, 3.0, 0.5, 0.5), (1.5, 2.0, 1.0, 1.0)];
            let k_inv: Vec<f32> = cams
                .iter()
                .flat_map(|&(fx, fy, cx, cy)| {
                    [1.0 / fx, 0.0, -cx / fx, 0.0, 1.0 / fy, -cy / fy, 0.0, 0.0, 1.0].map(|x| x as f32)
                })
                .collect();
            let k_inv = Tensor::<3>::from_data(burn::tensor::TensorData::new(k_inv, [batch * views, 3, 3]), &device);
            let dmin = Tensor::<1>::from_floats([ranges[0].0 as f32, ranges[1].0 as f32], &device);
            let dmax = Tensor::<1>::from_floats([ranges[0].1 as f32, ranges[1].1 as f32], &device);
            let got = fpe.encode_views(k_inv, ViewDepth::Frustum { depth_min: dmin, depth_max: dmax }, views, h, w);
            let got: Vec<f32> = got.to_data().try_to_vec().unwrap();
            let weight: Vec<f32> = fpe.projection.weight.val().to_data().try_to_vec().unwrap();
            let bias: Vec<f32> = fpe.projection.bias.as_ref().unwrap().val().to_data().try_to_vec().unwrap();
            let channels = 6 * f * samples;
            assert_eq!(weight.len(), 5 * channels);
            for (view, &(fx, fy, cx, cy)) in cams.iter().enumerate() {
                let (lo, hi) = ranges[view / views];
                let depths: Vec<f64> = (0..samples)
                    .map(|s| 1.0 / (1.0 / lo + (1.0 / hi - 1.0 / lo) * s as f64 / (samples - 1) as f64))
                    .collect();
                // points[s][pixel] = (X, Y, d)
                let point = |s: usize, y: usize, x: usize| {
                    let d = depths[s];
                    ((x as f64 - cx) / fx * d, (y as f64 - cy) / fy * d, d)
                };
                let all: Vec<(f64, f64, f64)> = (0..samples)
                    .flat_map(|s| (0..h).flat_map(move |y| (0..w).map(move |x| (s, y, x))))
                    .map(|(s, y, x)| point(s, y, x))
                    .collect();
                let span = |get: fn(&(f64, f64, f64)) -> f64| {
                    let lo = all.iter().map(get).fold(f64::INFINITY, f64::min);
                    let hi = all.iter().map(get).fold(f64::NEG_INFINITY, f64::max);
                    (lo, hi)
                };
                let (xs, ys) = (span(|p| p.0), span(|p| p.1));
                for y in 0..h {
                    for x in 0..w {
                        let mut codes = vec![0.0f64; channels];
                        for s in 0..samples {
                            let (px, py, d) = point(s, y, x);
                            let coords = [
                                (px - xs.0) / (xs.1 - xs.0 + 1e-6),
                                (py - ys.0) / (ys.1 - ys.0 + 1e-6),
                                ((d - lo) / (hi - lo)).clamp(0.0, 1.0),
                            ];
                            for k in 0..f {
                                let scale = std::f64::consts::PI * (1u64 << k) as f64;
                                for (axis, c) in coords.iter().enumerate() {
                                    codes[((2 * k) * 3 + axis) * samples + s] = (c * scale).sin();
                                    codes[((2 * k + 1) * 3 + axis) * samples + s] = (c * scale).cos();
                                }
                            }
                        }
                        for o in 0..5 {
                            let expect = bias[o] as f64
                                + (0..channels).map(|c| weight[o * channels + c] as f64 * codes[c]).sum::<f64>();
                            let g = got[((view * 5 + o) * h + y) * w + x] as f64;
                            assert!((g - expect).abs() < 2e-4, "view {view} out {o} ({y},{x}): {g} vs {expect}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn pixel_coordinates_are_column_row_one() {
        let device = crate::test_support::ndarray();
        let p: Vec<f32> = pixel_coordinates(2, 3, &device).to_data().try_to_vec().unwrap();
        assert_eq!(p, vec![0., 1., 2., 0., 1., 2., 0., 0., 0., 1., 1., 1., 1., 1., 1., 1., 1., 1.]);
    }
}
