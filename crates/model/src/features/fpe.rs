//! Frustoconical positional encoding, FPE (paper App. A-1).
//!
//! Default placement, our choice (`Features`): per view at 1/8, from that view's own K, the normalised ray
//! coordinates (x/z, y/z, min–max normalised over the image) and, for the reference view only,
//! z = (D_mono − dmin)/(dmax − dmin) (zero for the sources); sin/cos codes per axis, a 1×1 conv to 64 channels,
//! added to the 1/8 features before side-view attention. The MVSFormer++ placement (`CostVolume`) encodes the
//! 3-D point of every stage-1 hypothesis instead and adds the projection to CV_raw of stage 1.

use crate::ops::conv::Convolve;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::tensor::{Device, Tensor};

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
    /// The reference view's D_mono, (D_mono − dmin)/(dmax − dmin), zero for the sources (paper App. A-1; the
    /// `features` placement).
    Mono,
    /// Each stage-1 hypothesis' depth: the encoding of every hypothesis' 3-D point, as MonoMVSNet's CVPE and
    /// MVSFormer++ (the `cost_volume` placement).
    Hypotheses,
    /// Zero: rays only, no depth, hence no monocular information (the `features` placement; Table V's row A).
    None,
}

crate::settings! {
/// Configuration of the [`FrustoconicalEncoding`].
pub struct FpeConfig {
    /// Frequencies per axis; each gives a sin and a cos code (4 → 8 codes per axis, 24 in all).
    pub frequencies: usize = 4 => with_frequencies,
    /// Where the encoding is added.
    pub placement: FpePlacement = FpePlacement::Features => with_placement,
    /// The depth coordinate: `mono` or `none` with the `features` placement, `hypotheses` with `cost_volume`.
    pub depth: FpeDepth = FpeDepth::Mono => with_depth,
}
}

/// The FPE: fixed sinusoidal codes of the frustum coordinates and a learnt 1×1 projection.
#[derive(Module, Debug)]
pub struct FrustoconicalEncoding {
    /// 1×1 conv, weight `[C_out, 3·2F, 1, 1]` with bias; C_out = 64 (features) or G_1 (cost volume).
    pub projection: Conv2d,
    /// Frequencies per axis F.
    pub frequencies: usize,
    /// Where it is added.
    #[module(skip)]
    pub placement: FpePlacement,
    /// Its depth coordinate.
    #[module(skip)]
    pub depth: FpeDepth,
}

impl FpeConfig {
    /// Builds the encoding projecting to `out_channels` (64 for `Features`, G_1 for `CostVolume`).
    pub fn init(&self, out_channels: usize, device: &Device) -> FrustoconicalEncoding {
        FrustoconicalEncoding {
            projection: Conv2dConfig::new([6 * self.frequencies, out_channels], [1, 1]).init(device),
            frequencies: self.frequencies,
            placement: self.placement,
            depth: self.depth,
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

/// Min–max normalisation of `[N, C, L]` over L, per (N, C), to [0, 1].
fn min_max(x: Tensor<3>) -> Tensor<3> {
    let lo = x.clone().min_dim(2);
    let hi = x.clone().max_dim(2);
    (x - lo.clone()).div((hi - lo).add_scalar(1e-6))
}

impl FrustoconicalEncoding {
    /// `Features` placement: the encoding of every view's 1/8 map.
    ///
    /// `inverse_intrinsics [B·V, 3, 3]` (K_l⁻¹ at 1/8, item-major), `reference_z [B, h, w]` = the reference's
    /// normalised prior depth in [0, 1] (None: zero) → `[B·V, C_out, h, w]`.
    pub fn encode_views(
        &self,
        inverse_intrinsics: Tensor<3>,
        reference_z: Option<Tensor<3>>,
        views: usize,
        h: usize,
        w: usize,
    ) -> Tensor<4> {
        let device = inverse_intrinsics.device();
        let n = inverse_intrinsics.dims()[0];
        let batch = n / views;
        let pixels = pixel_coordinates(h, w, &device).unsqueeze::<3>().repeat_dim(0, n);
        let rays = inverse_intrinsics.matmul(pixels); // [N, 3, hw]
        let z = rays.clone().slice([0..n, 2..3]);
        let xy = min_max(rays.slice([0..n, 0..2]).div(z)); // [N, 2, hw]
        let ref_z = match reference_z {
            Some(z) => z.clamp(0.0, 1.0).reshape([batch, 1, h * w]),
            None => Tensor::zeros([batch, 1, h * w], &device),
        };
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
        let device = hypotheses.device();
        let pixels = pixel_coordinates(h, w, &device).unsqueeze::<3>().repeat_dim(0, b);
        let rays = inverse_intrinsics.matmul(pixels); // [B, 3, hw], z = 1 for an upper-triangular K
        let depth = hypotheses.reshape([b, 1, d, h * w]);
        let points = rays.unsqueeze_dim::<4>(2).mul(depth.clone()); // [B, 3, D, hw]
        let xy = min_max(points.slice([0..b, 0..2]).reshape([b, 2, d * h * w]));
        let lo = depth_min.reshape([b, 1, 1]);
        let range = (depth_max.reshape([b, 1, 1]) - lo.clone()).clamp_min(1e-6);
        let z = (depth.reshape([b, 1, d * h * w]) - lo).div(range).clamp(0.0, 1.0);
        let codes = sinusoidal_codes(Tensor::cat(vec![xy, z], 1), self.frequencies);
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
            let fpe = FpeConfig::new().init(64, &device);
            let k_inv = Tensor::<2>::from_floats([[0.02, 0.0, -0.1], [0.0, 0.02, -0.1], [0.0, 0.0, 1.0]], &device);
            let k_inv = k_inv.unsqueeze::<3>().repeat_dim(0, 2 * 3);
            let (h, w) = (4, 6);
            let z0 = Tensor::<3>::zeros([2, h, w], &device);
            let z1 = Tensor::<3>::ones([2, h, w], &device).mul_scalar(0.7);
            let a = fpe.encode_views(k_inv.clone(), Some(z0), 3, h, w);
            let b = fpe.encode_views(k_inv, Some(z1), 3, h, w);
            assert_eq!(a.dims(), [6, 64, h, w]);
            let diff: Vec<f32> =
                (a - b).abs().sum_dim(3).sum_dim(2).sum_dim(1).reshape([6]).to_data().try_to_vec().unwrap();
            // Views 0 (item 0) and 3 (item 1) are references; the sources ignore the prior.
            for (i, d) in diff.iter().enumerate() {
                assert_eq!(*d > 1e-4, i % 3 == 0, "{diff:?}");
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
