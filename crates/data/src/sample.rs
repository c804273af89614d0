//! The host-side training / inference sample (DESIGN.md "Host-side sample") and its per-stage ground truth.

use geometry::Camera;
use serde::Serialize;

use crate::raster::{DepthMap, ImageF32, MaskMap};

/// Down-sampling factor of stage l = 1..4 (index 0..3): 1/8, 1/4, 1/2, 1 of H × W.
pub const STAGE_FACTORS: [usize; 4] = [8, 4, 2, 1];

/// One MVS sample: V views, reference first.
#[derive(Clone, Debug)]
pub struct MvsSample {
    /// The scan's name.
    pub scan: String,
    /// The reference view id.
    pub ref_view: usize,
    /// V − 1 source view ids, in the order of `images[1..]`.
    pub src_views: Vec<usize>,
    /// DTU lighting index (0..6); `None` for other datasets.
    pub light: Option<usize>,
    /// V × `[3, H, W]`, ImageNet-normalised (after colour augmentation when it is on).
    pub images: Vec<ImageF32>,
    /// `[3, H, W]` in [0, 1]: the reference as the network sees it before normalisation (TensorBoard, colours).
    pub ref_rgb: ImageF32,
    /// V cameras at the input resolution H × W (world units scaled by `depth_scale`).
    pub cameras: Vec<Camera>,
    /// The reference's nearest depth, in (scaled) depth units.
    pub depth_min: f32,
    /// The reference's farthest depth, in (scaled) depth units.
    pub depth_max: f32,
    /// Hypothesis count named by the cam file's depth line, when it names one.
    pub num_hypotheses: Option<usize>,
    /// Stage 1..4 ground truth, nearest-downsampled from H × W; 0 where invalid.
    pub depth_gt: Option<[DepthMap; 4]>,
    /// Stage 1..4 validity of `depth_gt`, at the same sizes.
    pub mask: Option<[MaskMap; 4]>,
    /// Precomputed monocular prior at H × W, in (scaled) depth units.
    pub mono_prior: Option<DepthMap>,
    /// Factor applied to the dataset's depths and translations: BlendedMVS 100/depth_min (as MonoMVSNet; not in the
    /// paper) times the scene-scale augmentation (MVSFormer++'s, paper §IV-A); 1 otherwise. Divide by it to return to
    /// the files' units.
    pub depth_scale: f32,
}

/// What identifies a sample, carried through the batch.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SampleMeta {
    /// The scan's name.
    pub scan: String,
    /// The reference view id.
    pub ref_view: usize,
    /// The source view ids, in the order of the sample's images.
    pub src_views: Vec<usize>,
    /// DTU lighting index; `None` for other datasets.
    pub light: Option<usize>,
    /// The sample's [`MvsSample::depth_scale`].
    pub depth_scale: f32,
}

impl MvsSample {
    /// V, counting the reference.
    pub fn views(&self) -> usize {
        self.images.len()
    }

    /// (H, W) of the input resolution.
    pub fn size(&self) -> (usize, usize) {
        (self.ref_rgb.height, self.ref_rgb.width)
    }

    /// What identifies the sample in a batch.
    pub fn meta(&self) -> SampleMeta {
        SampleMeta {
            scan: self.scan.clone(),
            ref_view: self.ref_view,
            src_views: self.src_views.clone(),
            light: self.light,
            depth_scale: self.depth_scale,
        }
    }
}

/// Stage 1..4 ground truth from the full-resolution depth and mask by nearest down-sampling (as MVSFormer++ and
/// MonoMVSNet; the paper does not say); depth is zeroed where the mask is false so that both say the same.
pub fn stage_pyramid(depth: &DepthMap, mask: &MaskMap) -> ([DepthMap; 4], [MaskMap; 4]) {
    let mut masked = depth.clone();
    for (d, &m) in masked.data.iter_mut().zip(&mask.data) {
        if !m {
            *d = 0.0;
        }
    }
    let depths = STAGE_FACTORS.map(|f| masked.downsample_nearest(f));
    let masks = STAGE_FACTORS.map(|f| mask.downsample_nearest(f));
    (depths, masks)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pyramid_sizes_and_values() {
        let mut depth = DepthMap::new(16, 8, 0.0);
        for y in 0..8 {
            for x in 0..16 {
                depth.set(x, y, (1 + x + 16 * y) as f32);
            }
        }
        let mut mask = depth.valid_mask();
        mask.set(8, 0, false);
        let (d, m) = stage_pyramid(&depth, &mask);
        let sizes: Vec<(usize, usize)> = d.iter().map(|s| (s.width, s.height)).collect();
        assert_eq!(sizes, vec![(2, 1), (4, 2), (8, 4), (16, 8)]);
        // Stage 1 pixel (1, 0) is full-resolution pixel (8, 0), masked out.
        assert_eq!(d[0].data, vec![1.0, 0.0]);
        assert_eq!(m[0].data, vec![true, false]);
        // Stage 2 pixel (1, 1) is full-resolution pixel (4, 4).
        assert_eq!(d[1].at(1, 1), depth.at(4, 4));
        assert_eq!(m[3], mask);
    }
}
