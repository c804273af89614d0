//! Loading one sample: the same steps on every layout (the training augmentation of paper §IV-A, MVSFormer++'s; the
//! other steps as MVSFormer++ and MonoMVSNet load their data).
//!
//! For each view: read the image and cam (DTU training K ×4 to the stored 640×512 frame), resize-and-crop to the
//! output H × W ([`view_map`]: cover, optional random zoom and crop), update K by the same map, apply the scene
//! scale to the translation, jitter the colours with the sample's one draw, ImageNet-normalise. For the reference
//! also: the depth range from its cam, the ground truth warped by nearest neighbour with the reference's map (a
//! random crop is redrawn up to 10 times until stage 1 holds a valid pixel, as MVSFormer++ does), the per-stage
//! pyramid, and the precomputed prior sampled at every pixel of the H × W input.
//!
//! burn's `Dataset::get` is [`MvsDataset::load`] with the shape check that makes burn's batching infallible.

use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use super::{Entry, MonoPriorSource, MvsDataset, SourceChoice, mono_prior_path};
use crate::augment::{ColourJitter, Crop, draw_scene_scale, draw_zoom, sample_rng, view_map, warp_view};
use crate::error::{DataError, OptionsError, Result};
use crate::formats::{cam, image, pfm};
use crate::raster::{DepthMap, PixelMap, normalise_imagenet};
use crate::sample::{MvsSample, stage_pyramid};

/// Attempts at a random reference crop before accepting one without valid stage-1 ground truth.
const CROP_ATTEMPTS: usize = 10;

pub(super) fn load(ds: &MvsDataset, entry: &Entry, index: usize) -> Result<MvsSample> {
    let mut rng = sample_rng(ds.config.seed, ds.epoch(), index);
    let mut sources = entry.sources.clone();
    if ds.config.sources == SourceChoice::Random {
        sources.shuffle(&mut rng);
    }
    sources.truncate(ds.config.views - 1);
    load_sources(ds, entry, sources, rng)
}

/// The sample of `entry`'s reference with exactly `sources` (V = 1 + their number), the remaining draws from
/// `rng`.
pub(super) fn load_sources(
    ds: &MvsDataset,
    entry: &Entry,
    sources: Vec<usize>,
    mut rng: ChaCha8Rng,
) -> Result<MvsSample> {
    let cfg = &ds.config;
    let scan = &ds.scans[entry.scan];
    let layout = ds.layout_of(scan);
    let views = sources.len() + 1;

    let aug = cfg.augment.as_ref();
    let jitter = aug.map(|a| ColourJitter::sample(a, &mut rng));
    let scale = scan.depth_scale * draw_scene_scale(aug, &mut rng);
    let random_crop = aug.is_some_and(|a| a.resize.is_some());

    let mut out_size = cfg.size.map(|[h, w]| (w, h));
    let mut images = Vec::with_capacity(views);
    let mut cameras = Vec::with_capacity(views);
    let mut ref_rgb = None;
    let mut range = None;
    let mut ground_truth = None;
    let mut mono_prior = None;
    for (i, view) in std::iter::once(entry.ref_view).chain(sources.iter().copied()).enumerate() {
        let img_path = layout.image_path(&scan.name, view, entry.light)?;
        let img = image::read_rgb(&img_path)?;
        let cam_path = layout.cam_path(&scan.name, view);
        let cam_file = cam::read(&cam_path)?;
        let camera = cam_file.camera(&cam_path)?.scaled(layout.cam_scale(), layout.cam_scale());
        let (ow, oh) = *out_size.get_or_insert((img.width, img.height));
        if i == 0 && (ow % 8 != 0 || oh % 8 != 0) {
            return Err(DataError::WrongSize {
                path: img_path,
                found_w: img.width,
                found_h: img.height,
                expected: "multiples of 8, or set the dataset's output size".into(),
            });
        }
        let zoom = draw_zoom(aug, &mut rng);
        let crop = if random_crop { Crop::Random(&mut rng) } else { Crop::Centre };
        let mut map = view_map(img.width, img.height, ow, oh, zoom, crop);
        if i == 0 {
            let r = cam_file.depth_range(&cfg.depth_range, &cam_path)?;
            match layout.load_depth(&scan.name, view, img.width, img.height, &r)? {
                Some((depth, mask)) => {
                    for attempt in 1..=CROP_ATTEMPTS {
                        let m = map.warp_nearest(&mask, ow, oh, false);
                        if !random_crop || attempt == CROP_ATTEMPTS || m.downsample_nearest(8).data.contains(&true) {
                            ground_truth = Some((map.warp_nearest(&depth, ow, oh, 0.0), m));
                            break;
                        }
                        map = view_map(img.width, img.height, ow, oh, zoom, Crop::Random(&mut rng));
                    }
                }
                None if cfg.require_depth => {
                    let path = layout.depth_path(&scan.name, view).unwrap_or_else(|| img_path.clone());
                    return Err(DataError::Missing { path, why: "the reference view's ground-truth depth".into() });
                }
                None => {}
            }
            if cfg.mono_prior == MonoPriorSource::Precomputed {
                let path = mono_prior_path(ds.root_of(scan), &scan.name, view);
                mono_prior = Some(load_prior(&path, img.width, img.height, &map, ow, oh, scale as f32)?);
            }
            range = Some(r);
        }
        let (mut img, cam) = warp_view(&img, &camera, &map, ow, oh);
        if let Some(j) = &jitter {
            j.apply(&mut img);
        }
        images.push(normalise_imagenet(&img));
        if i == 0 {
            ref_rgb = Some(img);
        }
        cameras.push(cam.with_scene_scale(scale));
    }
    let range = range.ok_or(OptionsError::NoReference)?;
    let ref_rgb = ref_rgb.ok_or(OptionsError::NoReference)?;
    let (depth_gt, mask) = match ground_truth {
        Some((mut depth, mut mask)) => {
            for (d, m) in depth.data.iter_mut().zip(mask.data.iter_mut()) {
                *d *= scale as f32;
                *m &= d.is_finite() && *d > 0.0;
            }
            let (d, m) = stage_pyramid(&depth, &mask);
            (Some(d), Some(m))
        }
        None => (None, None),
    };
    Ok(MvsSample {
        scan: scan.name.clone(),
        ref_view: entry.ref_view,
        src_views: sources,
        light: entry.light,
        images,
        ref_rgb,
        cameras,
        depth_min: (range.min * scale) as f32,
        depth_max: (range.max * scale) as f32,
        num_hypotheses: range.num,
        depth_gt,
        mask,
        mono_prior,
        depth_scale: scale as f32,
    })
}

/// Samples a precomputed prior (any resolution with the stored image's aspect ratio) at every output pixel of
/// the reference: output pixel (x, y) mapped back to the stored image and then to the prior's grid
/// (u_prior = u · W_prior / W_image, the MVSNet resize convention); bilinear; times `scale`. Stage l reads it at
/// every 2^(3−l)-th pixel (stage-1 pixel (x, y) is output pixel (8x, 8y)).
fn load_prior(
    path: &std::path::Path,
    w: usize,
    h: usize,
    map: &PixelMap,
    ow: usize,
    oh: usize,
    scale: f32,
) -> Result<DepthMap> {
    if !path.is_file() {
        return Err(DataError::Missing {
            path: path.to_path_buf(),
            why: "the precomputed monocular prior of the reference view (mono_prior = \"precomputed\")".into(),
        });
    }
    let prior = pfm::read_depth(path)?;
    // A prior has no mask: a NaN/inf would reach the network's every stage, so it is refused by name.
    if let Some(i) = prior.data.iter().position(|v| !v.is_finite()) {
        return Err(DataError::malformed(
            path,
            format!(
                "holds a non-finite value ({} at x {}, y {}): a monocular prior must be finite everywhere",
                prior.data[i],
                i % prior.width.max(1),
                i / prior.width.max(1)
            ),
        ));
    }
    let (sx, sy) = (prior.width as f64 / w as f64, prior.height as f64 / h as f64);
    if (sx / sy - 1.0).abs() > 0.01 {
        return Err(DataError::WrongSize {
            path: path.to_path_buf(),
            found_w: prior.width,
            found_h: prior.height,
            expected: format!("the aspect ratio of the {w}×{h} image"),
        });
    }
    let mut out = DepthMap::new(ow, oh, 0.0);
    for y in 0..oh {
        for x in 0..ow {
            let (u, v) = map.to_input(x as f64, y as f64);
            out.set(x, y, prior.bilinear(u * sx, v * sy) * scale);
        }
    }
    Ok(out)
}

/// burn's data loaders batch what `get` returns, and a burn `Batcher` cannot fail: `get` therefore hands out
/// only samples of one shape — V = `views` (the index holds no reference with fewer sources), H × W =
/// [`MvsDataset::sample_size`], a prior on every sample or on none (one `mono_prior` setting) — and reports a
/// scan whose stored size differs (with `size` unset) as an error naming its image, so that
/// [`MvsBatcher`](crate::MvsBatcher) never receives a mismatched batch. [`MvsDataset::load`] serves any size.
impl burn::data::dataset::Dataset<MvsSample> for MvsDataset {
    fn get(&self, index: usize) -> std::result::Result<MvsSample, burn::data::dataset::DatasetError> {
        let sample = self.load(index).map_err(burn::data::dataset::DatasetError::new)?;
        let (h, w) = self.sample_size;
        if sample.size() != (h, w) {
            let entry = &self.entries[index];
            let scan = &self.scans[entry.scan];
            let path = self
                .layout_of(scan)
                .image_path(&scan.name, entry.ref_view, entry.light)
                .map_err(burn::data::dataset::DatasetError::new)?;
            return Err(burn::data::dataset::DatasetError::new(DataError::WrongSize {
                path,
                found_w: sample.size().1,
                found_h: sample.size().0,
                expected: format!("{w}×{h} as the dataset's other samples to batch them: set the dataset's size"),
            }));
        }
        Ok(sample)
    }

    fn len(&self) -> usize {
        self.entries.len()
    }
}
