//! Host samples → device tensors (DESIGN.md "Batch"), as a burn [`Batcher`] so that burn's `DataLoaderBuilder`
//! loads samples on worker threads (`.num_workers(n)`).

use burn::data::dataloader::batcher::Batcher;
use burn::tensor::{Device, Tensor, TensorData};

use crate::error::{DataError, OptionsError, Result};
use crate::sample::{MvsSample, STAGE_FACTORS, SampleMeta};

/// One batch of B samples with V views at H × W.
#[derive(Clone, Debug)]
pub struct MvsBatch {
    /// `[B, V, 3, H, W]`, ImageNet-normalised.
    pub images: Tensor<5>,
    /// `[B, V, 3, 3]`, K at H × W.
    pub intrinsics: Tensor<4>,
    /// `[B, V, 4, 4]`, world → camera.
    pub extrinsics: Tensor<4>,
    /// `[B]`
    pub depth_min: Tensor<1>,
    /// `[B]`
    pub depth_max: Tensor<1>,
    /// 4 × `[B, H_l, W_l]` (stages 1..4 at 1/8 … 1); 0 where invalid. `None` when no sample has ground truth;
    /// a sample without it contributes zeros and a false mask.
    pub depth_gt: Option<Vec<Tensor<3>>>,
    /// 4 × `[B, H_l, W_l]`, 1.0 = valid, 0.0 = not.
    pub mask: Option<Vec<Tensor<3>>>,
    /// `[B, 1, H, W]`, precomputed monocular prior in depth units.
    pub mono_prior: Option<Tensor<4>>,
    /// `[B, 3, H, W]` in [0, 1].
    pub ref_rgb: Tensor<4>,
    /// B, in batch order: which scan, views and depth scale each item is.
    pub meta: Vec<SampleMeta>,
}

/// Stacks [`MvsSample`]s into an [`MvsBatch`].
#[derive(Clone, Copy, Debug, Default)]
pub struct MvsBatcher;

impl MvsBatcher {
    /// Fails when the samples disagree in V or H × W (set the dataset's `size` for batches above 1), or when
    /// only some carry a monocular prior.
    pub fn try_batch(&self, items: Vec<MvsSample>, device: &Device) -> Result<MvsBatch> {
        let first = items.first().ok_or_else(|| DataError::from(OptionsError::EmptyBatch))?;
        let (v, (h, w)) = (first.views(), first.size());
        for s in &items {
            if s.views() != v || s.size() != (h, w) || s.images.iter().any(|i| (i.height, i.width) != (h, w)) {
                return Err(OptionsError::BatchMismatch {
                    scan: s.scan.clone(),
                    reference: s.ref_view,
                    views: s.views(),
                    size: s.size(),
                    first_scan: first.scan.clone(),
                    first_views: v,
                    first_size: (h, w),
                }
                .into());
            }
        }
        let with_prior = items.iter().filter(|s| s.mono_prior.is_some()).count();
        if with_prior != 0 && with_prior != items.len() {
            return Err(OptionsError::MixedPriors.into());
        }
        let b = items.len();
        let mut images = Vec::with_capacity(b * v * 3 * h * w);
        let mut intrinsics = Vec::with_capacity(b * v * 9);
        let mut extrinsics = Vec::with_capacity(b * v * 16);
        let mut ref_rgb = Vec::with_capacity(b * 3 * h * w);
        for s in &items {
            for (img, cam) in s.images.iter().zip(&s.cameras) {
                images.extend_from_slice(&img.data);
                // nalgebra is column-major: write row by row.
                for r in 0..3 {
                    for c in 0..3 {
                        intrinsics.push(cam.intrinsics[(r, c)] as f32);
                    }
                }
                for r in 0..4 {
                    for c in 0..4 {
                        extrinsics.push(cam.extrinsics[(r, c)] as f32);
                    }
                }
            }
            ref_rgb.extend_from_slice(&s.ref_rgb.data);
        }
        let tensor1 = |vals: Vec<f32>| Tensor::<1>::from_data(TensorData::new(vals, [b]), device);
        let any_gt = items.iter().any(|s| s.depth_gt.is_some());
        let (depth_gt, mask) = if any_gt {
            let mut depths = Vec::with_capacity(4);
            let mut masks = Vec::with_capacity(4);
            for (l, f) in STAGE_FACTORS.iter().enumerate() {
                let (hl, wl) = (h / f, w / f);
                let mut d = Vec::with_capacity(b * hl * wl);
                let mut m = Vec::with_capacity(b * hl * wl);
                for s in &items {
                    match (&s.depth_gt, &s.mask) {
                        (Some(dg), Some(mg)) => {
                            d.extend_from_slice(&dg[l].data);
                            m.extend(mg[l].data.iter().map(|&x| if x { 1.0f32 } else { 0.0 }));
                        }
                        _ => {
                            d.extend(std::iter::repeat_n(0.0f32, hl * wl));
                            m.extend(std::iter::repeat_n(0.0f32, hl * wl));
                        }
                    }
                }
                depths.push(Tensor::<3>::from_data(TensorData::new(d, [b, hl, wl]), device));
                masks.push(Tensor::<3>::from_data(TensorData::new(m, [b, hl, wl]), device));
            }
            (Some(depths), Some(masks))
        } else {
            (None, None)
        };
        let mono_prior = (with_prior == b).then(|| {
            let data: Vec<f32> =
                items.iter().flat_map(|s| s.mono_prior.iter().flat_map(|p| p.data.iter().copied())).collect();
            Tensor::<4>::from_data(TensorData::new(data, [b, 1, h, w]), device)
        });
        Ok(MvsBatch {
            images: Tensor::<5>::from_data(TensorData::new(images, [b, v, 3, h, w]), device),
            intrinsics: Tensor::<4>::from_data(TensorData::new(intrinsics, [b, v, 3, 3]), device),
            extrinsics: Tensor::<4>::from_data(TensorData::new(extrinsics, [b, v, 4, 4]), device),
            depth_min: tensor1(items.iter().map(|s| s.depth_min).collect()),
            depth_max: tensor1(items.iter().map(|s| s.depth_max).collect()),
            depth_gt,
            mask,
            mono_prior,
            ref_rgb: Tensor::<4>::from_data(TensorData::new(ref_rgb, [b, 3, h, w]), device),
            meta: items.iter().map(MvsSample::meta).collect(),
        })
    }
}

impl Batcher<MvsSample, MvsBatch> for MvsBatcher {
    /// burn's `Batcher` cannot fail, so the shapes are guaranteed upstream: an [`MvsDataset`](crate::MvsDataset)
    /// hands burn's data loaders only samples of one V, H × W and prior setting, and reports any other as a
    /// `DatasetError` naming the file (the loader's iterator yields it). Code that mixes samples of several
    /// datasets calls [`MvsBatcher::try_batch`], which reports a mismatch; here it would be a programming error.
    fn batch(&self, items: Vec<MvsSample>, device: &Device) -> MvsBatch {
        match self.try_batch(items, device) {
            Ok(b) => b,
            Err(e) => panic!("MvsBatcher::batch on samples of different shapes (use try_batch to mix datasets): {e}"),
        }
    }
}
