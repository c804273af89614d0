//! Samples with an explicit source list (the sparse-view protocol: DTU views 22, 25, 28, each the reference in
//! turn with the other two as sources), which the pair-file-driven loader does not offer. Built from the same
//! public pieces as `data`'s loader, with its evaluation settings: centre crop, no zoom, no colour jitter,
//! the per-scan depth factor. Ground truth is left out (`eval-depth` reloads it per reference).

use data::augment::{Crop, view_map, warp_view};
use data::datasets::MonoPriorSource;
use data::formats::{cam, image, pfm};
use data::raster::normalise_imagenet;
use data::{DatasetKind, DepthMap, MvsDataset, MvsSample};

use crate::error::EvalError;

/// The files of view `view` of `scan`, from the dataset entry in which it is the reference.
fn describe_view(ds: &MvsDataset, scan: &str, view: usize) -> Result<data::SampleDescription, EvalError> {
    let si = ds.scans().iter().position(|s| s.name == scan).ok_or_else(|| EvalError::invalid("scan", format!("`{scan}` is not in the dataset")))?;
    let index = ds
        .entries()
        .iter()
        .position(|e| e.scan == si && e.ref_view == view)
        .ok_or_else(|| EvalError::invalid(format!("{scan} view {view}"), "is not a view of the scan's pair file"))?;
    Ok(ds.describe(index)?)
}

/// The sample of `reference` with exactly `sources`, at the dataset's output size.
pub fn load_views(ds: &MvsDataset, scan: &str, reference: usize, sources: &[usize]) -> Result<MvsSample, EvalError> {
    let cfg = ds.config();
    if cfg.kind == DatasetKind::Dtu {
        return Err(EvalError::invalid("--view-ids", "needs a test layout (dtu-test, tnt, scene, blendedmvs), not the DTU training layout"));
    }
    let reference_desc = describe_view(ds, scan, reference)?;
    let scale = reference_desc.depth_scale;
    let [sw, sh] = reference_desc.image_size;
    let (ow, oh) = cfg.size.map_or((sw, sh), |[h, w]| (w, h));
    let mut images = Vec::with_capacity(sources.len() + 1);
    let mut cameras = Vec::with_capacity(sources.len() + 1);
    let mut ref_rgb = None;
    let mut mono_prior = None;
    for (i, view) in std::iter::once(reference).chain(sources.iter().copied()).enumerate() {
        let desc = if i == 0 { reference_desc.clone() } else { describe_view(ds, scan, view)? };
        let img = image::read_rgb(&desc.image_paths[0])?;
        let camera = cam::read(&desc.cam_paths[0])?.camera(&desc.cam_paths[0])?;
        let map = view_map(img.width, img.height, ow, oh, 1.0, Crop::Centre);
        if i == 0 && cfg.mono_prior == MonoPriorSource::Precomputed {
            let path = desc.mono_prior_path.clone().ok_or_else(|| {
                EvalError::invalid(format!("{scan} view {view}"), "mono_prior = precomputed but the view has no prior file")
            })?;
            let prior = pfm::read_depth(&path)?;
            // As the loader: stage-1 pixel (x, y) is output pixel (8x, 8y), mapped back to the stored image and
            // onto the prior's grid (MVSNet resize convention), bilinear, times the depth factor.
            let (px, py) = (prior.width as f64 / img.width as f64, prior.height as f64 / img.height as f64);
            let mut out = DepthMap::new(ow / 8, oh / 8, 0.0);
            for y in 0..oh / 8 {
                for x in 0..ow / 8 {
                    let (u, v) = map.to_input((8 * x) as f64, (8 * y) as f64);
                    out.set(x, y, prior.bilinear(u * px, v * py) * scale as f32);
                }
            }
            mono_prior = Some(out);
        }
        let (img, cam) = warp_view(&img, &camera, &map, ow, oh);
        images.push(normalise_imagenet(&img));
        if i == 0 {
            ref_rgb = Some(img);
        }
        cameras.push(cam.with_scene_scale(scale));
    }
    Ok(MvsSample {
        scan: scan.to_string(),
        ref_view: reference,
        src_views: sources.to_vec(),
        light: None,
        images,
        ref_rgb: ref_rgb.expect("the reference is the first view"),
        cameras,
        depth_min: (reference_desc.depth_min * scale) as f32,
        depth_max: (reference_desc.depth_max * scale) as f32,
        num_hypotheses: reference_desc.num_hypotheses,
        depth_gt: None,
        mask: None,
        mono_prior,
        depth_scale: scale as f32,
    })
}
