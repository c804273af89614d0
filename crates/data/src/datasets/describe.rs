//! A sample described from its files, without loading pixels: what `trainer inspect --json` prints. Every file
//! the sample names is checked (cams parsed, image and PFM headers read, sizes compared), so a bad file fails here
//! with its name rather than later in training. [`MvsDataset::verify`] also decodes every file in full (what
//! `trainer inspect` runs: a truncated image or depth map passes a header check).

use std::collections::HashSet;
use std::path::PathBuf;

use serde::Serialize;

use super::{Entry, MvsDataset, mono_prior_path};
use crate::error::{DataError, OptionsError, Result};
use crate::formats::cam::DepthRange;
use crate::formats::{cam, image, pfm};

/// One sample as its files describe it (`trainer inspect`), from [`MvsDataset::describe`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SampleDescription {
    /// The scan's name.
    pub scan: String,
    /// The reference view id.
    pub ref_view: usize,
    /// The V − 1 best-scored sources (the evaluation choice).
    pub src_views: Vec<usize>,
    /// DTU lighting index (0..6); `None` for other layouts.
    pub light: Option<usize>,
    /// The reference's K as written in its cam file (DTU training: at 1/4 of the images).
    pub intrinsics: [[f64; 3]; 3],
    /// The reference's world → camera E as written.
    pub extrinsics: [[f64; 4]; 4],
    /// The depth range resolved from the reference's depth line (file units).
    pub depth_min: f64,
    /// The upper end of that range (file units).
    pub depth_max: f64,
    /// The hypothesis count the depth line names, when it names one.
    pub num_hypotheses: Option<usize>,
    /// Per-scan depth factor the loader applies (BlendedMVS 100 / depth_min; 1 elsewhere).
    pub depth_scale: f64,
    /// [W, H] of the reference image.
    pub image_size: [usize; 2],
    /// Reference first, then the sources.
    pub image_paths: Vec<PathBuf>,
    /// The cam files, in the order of `image_paths`.
    pub cam_paths: Vec<PathBuf>,
    /// The reference's ground-truth depth file, when it exists.
    pub depth_path: Option<PathBuf>,
    /// The reference's precomputed prior, when it exists.
    pub mono_prior_path: Option<PathBuf>,
}

pub(super) fn describe(ds: &MvsDataset, entry: &Entry) -> Result<SampleDescription> {
    let cfg = &ds.config;
    let scan = &ds.scans[entry.scan];
    let layout = ds.layout_of(scan);
    let src_views: Vec<usize> = entry.sources.iter().copied().take(cfg.views - 1).collect();
    let mut image_paths = Vec::new();
    let mut cam_paths = Vec::new();
    let mut reference = None;
    for view in std::iter::once(entry.ref_view).chain(src_views.iter().copied()) {
        let img = layout.image_path(&scan.name, view, entry.light)?;
        let size = image::dimensions(&img)?;
        let cam_path = layout.cam_path(&scan.name, view);
        let cam_file = cam::read(&cam_path)?;
        cam_file.camera(&cam_path)?;
        let range = cam_file.depth_range(&cfg.depth_range, &cam_path)?;
        if reference.is_none() {
            reference = Some((cam_file, range, size));
        }
        image_paths.push(img);
        cam_paths.push(cam_path);
    }
    let (cam_file, range, (w, h)) = reference.ok_or(OptionsError::NoReference)?;
    let depth_path = layout.depth_path(&scan.name, entry.ref_view).filter(|p| p.is_file());
    if let Some(p) = &depth_path {
        let head = pfm::read_header(p)?;
        let fits = if cfg.kind == super::DatasetKind::Dtu {
            head.width / 2 >= w && head.height / 2 >= h
        } else {
            (head.width, head.height) == (w, h)
        };
        if head.channels != 1 || !fits {
            return Err(DataError::WrongSize {
                path: p.clone(),
                found_w: head.width,
                found_h: head.height,
                expected: format!("a one-channel map fitting the {w}×{h} image"),
            });
        }
    } else if cfg.require_depth || cfg.kind == super::DatasetKind::Dtu {
        let path = layout.depth_path(&scan.name, entry.ref_view).unwrap_or_else(|| image_paths[0].clone());
        return Err(DataError::Missing { path, why: "the reference view's ground-truth depth".into() });
    }
    let prior = mono_prior_path(ds.root_of(scan), &scan.name, entry.ref_view);
    let mono_prior_path = if prior.is_file() {
        pfm::read_header(&prior)?;
        Some(prior)
    } else {
        None
    };
    let e = cam_file.extrinsics;
    let k = cam_file.intrinsics;
    Ok(SampleDescription {
        scan: scan.name.clone(),
        ref_view: entry.ref_view,
        src_views,
        light: entry.light,
        intrinsics: std::array::from_fn(|r| std::array::from_fn(|c| k[(r, c)])),
        extrinsics: std::array::from_fn(|r| std::array::from_fn(|c| e[(r, c)])),
        depth_min: range.min,
        depth_max: range.max,
        num_hypotheses: range.num,
        depth_scale: scan.depth_scale,
        image_size: [w, h],
        image_paths,
        cam_paths,
        depth_path,
        mono_prior_path,
    })
}

impl MvsDataset {
    /// [`MvsDataset::describe`], then every file the sample reads decoded in full: each image, the reference's
    /// ground truth as the loader reads it (with DTU's `depth_visual` mask, sizes compared) and its precomputed
    /// prior. Files already in `checked` are skipped and the ones checked here are added, so a listing decodes
    /// each file once.
    pub fn verify(&self, index: usize, checked: &mut HashSet<PathBuf>) -> Result<SampleDescription> {
        let d = self.describe(index)?;
        for (i, path) in d.image_paths.iter().enumerate() {
            if checked.contains(path) {
                continue;
            }
            let (w, h) = image::decode_check(path)?;
            if i == 0 && [w, h] != d.image_size {
                return Err(DataError::WrongSize {
                    path: path.clone(),
                    found_w: w,
                    found_h: h,
                    expected: format!("the {}×{} its header states", d.image_size[0], d.image_size[1]),
                });
            }
            checked.insert(path.clone());
        }
        if let Some(depth) = d.depth_path.as_ref().filter(|p| !checked.contains(*p)) {
            let range = DepthRange { min: d.depth_min, max: d.depth_max, num: d.num_hypotheses };
            let [w, h] = d.image_size;
            let scan = &self.scans[self.entries[index].scan];
            self.layout_of(scan).load_depth(&d.scan, d.ref_view, w, h, &range)?;
            checked.insert(depth.clone());
        }
        if let Some(prior) = d.mono_prior_path.as_ref().filter(|p| !checked.contains(*p)) {
            pfm::read_depth(prior)?;
            checked.insert(prior.clone());
        }
        Ok(d)
    }
}
