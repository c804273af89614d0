//! A COLMAP sparse model → our scene layout (`m2depth import-colmap`), read back by `--dataset scene`:
//!
//! ```text
//! ROOT/SCENE/images/{id:08}.jpg (or .png)   the registered images, copied byte for byte
//! ROOT/SCENE/cams/{id:08}_cam.txt           E (world → camera), K (our pixel convention), depth line
//! ROOT/SCENE/pair.txt                       up to 10 sources per view by MVSNet's view-selection score
//! ROOT/SCENE/names.txt                      "{id:08} {COLMAP image name}", one line per view
//! ```
//!
//! - **Views.** The model's registered images sorted by name get ids 0, 1, …; with `max_views` N, N of them evenly
//!   spaced in that order (the first and the last included), so that a long capture keeps its coverage.
//! - **Cameras.** PINHOLE and SIMPLE_PINHOLE only (the output of `colmap image_undistorter`); a camera with
//!   distortion is refused with the command that undistorts it. K's principal point is moved by −0.5 px to our
//!   convention (the parent module's documentation).
//! - **Depth range** (`DepthRangeChoice::Auto`), per view, as the MVSNet family's `colmap2mvsnet.py`: the
//!   camera-frame depths z of the distinct 3-D points the view observes, sorted; min = 0.75 · z at the 1st
//!   percentile (index ⌊0.01·n⌋), max = 1.25 · z at the 99th (index ⌊0.99·n⌋). Percentiles, so a few bad
//!   triangulations cannot stretch the range; the margins, because the sparse points cover only the textured part
//!   of what the view sees. A view that observes no point in front of it gets the range over all views.
//!   The depth line is `min interval num max` with interval = (max − min) / (num − 1) / interval_scale (the same
//!   script's), which our loader reads as (min, max); `num` is informational (`infer` takes the hypothesis counts
//!   from the checkpoint).
//! - **Pairs.** score(i, j) = Σ G(θ) over the 3-D points both views observe ([`geometry::view_selection`]), the
//!   sources of each view its best-scored ones with a positive score, at most 10, best first.
//!
//! The scene is written into a hidden sibling folder and renamed into place when complete; an existing `ROOT/SCENE`
//! is replaced only when it is an earlier import (it has `names.txt`), never any other folder.

use std::path::{Path, PathBuf};

use geometry::Camera as MvsCamera;
use geometry::view_selection::pair_score;
use nalgebra::Point3;
use rayon::prelude::*;
use serde::Serialize;

use super::{Model, ModelFormat, detect_format, read_model_as};
use crate::error::{DataError, OptionsError, Result, write_bytes};
use crate::formats::cam::{self, CamFile};
use crate::formats::{image, pair};

/// Percentile of the sorted sparse depths that gives the minimum (and 1 − it the maximum).
pub const DEPTH_PERCENTILE: f64 = 0.01;
/// Factor applied to the low percentile: min = 0.75 · z₀.₀₁.
pub const DEPTH_MIN_MARGIN: f64 = 0.75;
/// Factor applied to the high percentile: max = 1.25 · z₀.₉₉.
pub const DEPTH_MAX_MARGIN: f64 = 1.25;
/// Sources per view in `pair.txt`.
pub const MAX_SOURCES: usize = 10;
/// The file that maps our view ids to COLMAP's image names.
pub const NAMES_FILE: &str = "names.txt";

/// How each view's depth range is chosen.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub enum DepthRangeChoice {
    /// From the view's own sparse points (the module's rule).
    Auto,
    /// The same (min, max) for every view, in the model's units.
    Fixed(f64, f64),
}

/// `auto` or `MIN,MAX`.
impl std::str::FromStr for DepthRangeChoice {
    type Err = DataError;

    fn from_str(s: &str) -> Result<Self> {
        if s.trim() == "auto" {
            return Ok(Self::Auto);
        }
        let bad = || DataError::from(OptionsError::DepthRange { text: s.into() });
        let (a, b) = s.split_once(',').ok_or_else(bad)?;
        let (min, max) = (a.trim().parse::<f64>().map_err(|_| bad())?, b.trim().parse::<f64>().map_err(|_| bad())?);
        if !(min.is_finite() && max.is_finite() && min > 0.0 && max > min) {
            return Err(bad());
        }
        Ok(Self::Fixed(min, max))
    }
}

/// The options of `m2depth import-colmap`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ImportOptions {
    /// At most this many views (evenly spaced in name order); `None`: every registered image.
    pub max_views: Option<usize>,
    /// How each view's depth range is chosen (`--depth-range`).
    pub depth_range: DepthRangeChoice,
    /// The hypothesis count written on the depth line.
    pub num_depths: usize,
    /// colmap2mvsnet's interval scale: interval = (max − min) / (num_depths − 1) / interval_scale.
    pub interval_scale: f64,
}

impl Default for ImportOptions {
    fn default() -> Self {
        Self { max_views: None, depth_range: DepthRangeChoice::Auto, num_depths: 192, interval_scale: 1.0 }
    }
}

/// One imported view.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ImportedView {
    /// Our id (file names `{id:08}`).
    pub id: usize,
    /// COLMAP's image id.
    pub colmap_id: u32,
    /// COLMAP's image name (the file relative to the image folder).
    pub name: String,
    /// Distinct 3-D points the view observes.
    pub points: usize,
    /// The nearest depth written on its cam's depth line, in the model's units.
    pub depth_min: f64,
    /// The farthest depth written on its cam's depth line, in the model's units.
    pub depth_max: f64,
    /// The view's sources in `pair.txt`, best first.
    pub sources: Vec<usize>,
}

/// What [`import`] wrote.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ImportSummary {
    /// `ROOT/SCENE`.
    pub scene_dir: PathBuf,
    /// The encoding of the model's files read: `binary` or `text`.
    pub format: &'static str,
    /// Registered images in the model, and how many of them were imported.
    pub registered: usize,
    /// The imported views, in id order.
    pub views: Vec<ImportedView>,
    /// 3-D points in the model.
    pub points: usize,
    /// Views that observe no 3-D point in front of them (they got the range over all views).
    pub without_points: Vec<usize>,
    /// Views without a source of positive score (the loader leaves them out as references).
    pub without_sources: Vec<usize>,
}

/// The module's depth-range rule on a view's sparse depths (any order); `None` when there is none.
pub fn robust_depth_range(depths: &[f64]) -> Option<(f64, f64)> {
    let mut z: Vec<f64> = depths.iter().copied().filter(|z| z.is_finite() && *z > 0.0).collect();
    if z.is_empty() {
        return None;
    }
    z.sort_by(f64::total_cmp);
    let n = z.len();
    let lo = z[(n as f64 * DEPTH_PERCENTILE) as usize];
    let hi = z[((n as f64 * (1.0 - DEPTH_PERCENTILE)) as usize).min(n - 1)];
    Some((lo * DEPTH_MIN_MARGIN, hi * DEPTH_MAX_MARGIN))
}

/// `max` indices out of `0..n`, evenly spaced, first and last included (all of them when `max >= n`).
pub fn evenly_spaced(n: usize, max: usize) -> Vec<usize> {
    if max >= n || n == 0 {
        return (0..n).collect();
    }
    if max <= 1 {
        return vec![0; max.min(1)];
    }
    let mut out: Vec<usize> = (0..max).map(|k| ((k * (n - 1)) as f64 / (max - 1) as f64).round() as usize).collect();
    out.dedup();
    out
}

fn scene_name(out: &Path) -> Result<(PathBuf, String)> {
    let name =
        out.file_name().and_then(|n| n.to_str()).ok_or_else(|| OptionsError::NoSceneName { out: out.to_path_buf() })?;
    if name.starts_with('.') || name.contains(char::is_whitespace) {
        return Err(OptionsError::BadSceneName { out: out.to_path_buf() }.into());
    }
    let root = out.parent().filter(|p| !p.as_os_str().is_empty()).map_or_else(|| PathBuf::from("."), Path::to_path_buf);
    Ok((root, name.to_string()))
}

/// The extension our scene layout stores an image under, from COLMAP's file name: JPEG and PNG are copied as
/// they are; the loader reads no other format.
fn stored_extension(name: &str, path: &Path) -> Result<&'static str> {
    match Path::new(name).extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
        Some("jpg" | "jpeg") => Ok("jpg"),
        Some("png") => Ok("png"),
        _ => Err(DataError::malformed(
            path,
            "only JPEG and PNG images can be imported: convert the photos to one of them before running COLMAP",
        )),
    }
}

/// Reads the COLMAP model in `sparse`, takes its images from `images` (the folder the model's image names are
/// relative to) and writes the scene `out` = `ROOT/SCENE` (see the module documentation).
pub fn import(sparse: &Path, images: &Path, out: &Path, opts: &ImportOptions) -> Result<ImportSummary> {
    if opts.num_depths < 2 {
        return Err(OptionsError::NumDepths(opts.num_depths).into());
    }
    if !(opts.interval_scale.is_finite() && opts.interval_scale > 0.0) {
        return Err(OptionsError::IntervalScale(opts.interval_scale).into());
    }
    if opts.max_views.is_some_and(|n| n < 2) {
        return Err(OptionsError::MaxViews.into());
    }
    let (root, name) = scene_name(out)?;
    let format = detect_format(sparse)?;
    let file = |f: &str| sparse.join(format!("{f}.{}", format.extension()));
    let model = read_model_as(sparse, format)?;
    if !images.is_dir() {
        return Err(DataError::Missing {
            path: images.to_path_buf(),
            why: "the folder the model's image names are relative to (image_undistorter's DENSE/images)".into(),
        });
    }

    let mut registered: Vec<&super::Image> = model.images.values().collect();
    registered.sort_by(|a, b| a.name.cmp(&b.name).then(a.id.cmp(&b.id)));
    if registered.len() < 2 {
        return Err(DataError::malformed(
            &file("images"),
            format!("{} registered image(s): MVS needs at least 2", registered.len()),
        ));
    }
    let picked: Vec<&super::Image> = evenly_spaced(registered.len(), opts.max_views.unwrap_or(usize::MAX))
        .into_iter()
        .map(|i| registered[i])
        .collect();

    // Cameras, the points each view observes and their depths.
    let mut cams = Vec::with_capacity(picked.len());
    let mut observed = Vec::with_capacity(picked.len());
    for im in &picked {
        let c = &model.cameras[&im.camera_id];
        let k = c.intrinsics().ok_or_else(|| DataError::UnsupportedCamera {
            path: file("cameras"),
            camera_id: c.id,
            model: c.model.name().into(),
        })?;
        let e = im.extrinsics().ok_or_else(|| {
            DataError::malformed(&file("images"), format!("image {} ({}): zero or non-finite pose", im.id, im.name))
        })?;
        cams.push(MvsCamera::new(k, e).map_err(|source| DataError::Camera { path: file("images"), source })?);
        observed.push(im.observed_points());
    }
    let ranges: Vec<Option<(f64, f64)>> = match opts.depth_range {
        DepthRangeChoice::Fixed(min, max) => vec![Some((min, max)); picked.len()],
        DepthRangeChoice::Auto => cams
            .iter()
            .zip(&observed)
            .map(|(cam, ids)| {
                let z: Vec<f64> = ids.iter().map(|id| cam.world_to_camera(&point(&model, *id)).z).collect();
                robust_depth_range(&z)
            })
            .collect(),
    };
    let fallback = ranges.iter().flatten().copied().reduce(|a, b| (a.0.min(b.0), a.1.max(b.1))).ok_or_else(|| {
        DataError::malformed(&file("points3D"), "no registered view observes a 3-D point in front of it")
    })?;
    let without_points: Vec<usize> = (0..ranges.len()).filter(|&i| ranges[i].is_none()).collect();

    let scores = pair_scores(&model, &cams, &observed);
    let pairs = crate::synth::pairs::pair_file(&scores, MAX_SOURCES);

    // Write everything into a hidden sibling, then move it into place.
    std::fs::create_dir_all(&root).map_err(|e| DataError::io(&root, e))?;
    let tmp = root.join(format!(".{name}.import-{}", std::process::id()));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|e| DataError::io(&tmp, e))?;
    }
    let written = write_scene(&tmp, images, &model, &picked, &cams, &ranges, fallback, &pairs, opts, &file("cameras"));
    if let Err(e) = written {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e);
    }
    replace_dir(&tmp, out)?;

    let views = picked
        .iter()
        .enumerate()
        .map(|(id, im)| {
            let (depth_min, depth_max) = ranges[id].unwrap_or(fallback);
            ImportedView {
                id,
                colmap_id: im.id,
                name: im.name.clone(),
                points: observed[id].len(),
                depth_min,
                depth_max,
                sources: pairs.entries[id].sources.iter().map(|s| s.0).collect(),
            }
        })
        .collect::<Vec<_>>();
    let without_sources = views.iter().filter(|v| v.sources.is_empty()).map(|v| v.id).collect();
    Ok(ImportSummary {
        scene_dir: out.to_path_buf(),
        format: match format {
            ModelFormat::Binary => "binary",
            ModelFormat::Text => "text",
        },
        registered: registered.len(),
        views,
        points: model.points.len(),
        without_points,
        without_sources,
    })
}

fn point(model: &Model, id: u64) -> Point3<f64> {
    // `read_model_as` checked that every observed point exists.
    let [x, y, z] = model.points[&id].xyz;
    Point3::new(x, y, z)
}

/// MVSNet's view-selection score of every pair over the points both observe (`observed` sorted).
fn pair_scores(model: &Model, cams: &[MvsCamera], observed: &[Vec<u64>]) -> Vec<Vec<f64>> {
    let n = cams.len();
    let centres: Vec<Point3<f64>> = cams.iter().map(MvsCamera::center).collect();
    let rows: Vec<Vec<f64>> = (0..n)
        .into_par_iter()
        .map(|i| {
            (0..n)
                .map(|j| {
                    if i == j {
                        return 0.0;
                    }
                    let shared: Vec<Point3<f64>> =
                        sorted_intersection(&observed[i], &observed[j]).map(|id| point(model, id)).collect();
                    pair_score(&shared, &centres[i], &centres[j])
                })
                .collect()
        })
        .collect();
    rows
}

fn sorted_intersection<'a>(a: &'a [u64], b: &'a [u64]) -> impl Iterator<Item = u64> + 'a {
    let (mut i, mut j) = (0, 0);
    std::iter::from_fn(move || {
        while i < a.len() && j < b.len() {
            match a[i].cmp(&b[j]) {
                std::cmp::Ordering::Less => i += 1,
                std::cmp::Ordering::Greater => j += 1,
                std::cmp::Ordering::Equal => {
                    i += 1;
                    j += 1;
                    return Some(a[i - 1]);
                }
            }
        }
        None
    })
}

#[allow(clippy::too_many_arguments)] // one call site: the pieces `import` computed, written in one place
fn write_scene(
    dir: &Path,
    images: &Path,
    model: &Model,
    picked: &[&super::Image],
    cams: &[MvsCamera],
    ranges: &[Option<(f64, f64)>],
    fallback: (f64, f64),
    pairs: &pair::PairFile,
    opts: &ImportOptions,
    cameras_file: &Path,
) -> Result<()> {
    let mut names = String::new();
    for (id, (im, cam)) in picked.iter().zip(cams).enumerate() {
        let src = images.join(&im.name);
        if !src.is_file() {
            return Err(DataError::Missing {
                path: src,
                why: format!(
                    "COLMAP registered image {} as {:?}; --images must be the folder its names are relative to",
                    im.id, im.name
                ),
            });
        }
        let ext = stored_extension(&im.name, &src)?;
        let c = &model.cameras[&im.camera_id];
        let (w, h) = image::dimensions(&src)?;
        if (w as u64, h as u64) != (c.width, c.height) {
            return Err(DataError::WrongSize {
                path: src,
                found_w: w,
                found_h: h,
                expected: format!(
                    "{}×{}, the size of camera {} in {} (are these the images the model was made from?)",
                    c.width,
                    c.height,
                    c.id,
                    cameras_file.display()
                ),
            });
        }
        let dst = dir.join("images").join(format!("{id:08}.{ext}"));
        if let Some(parent) = dst.parent() {
            std::fs::create_dir_all(parent).map_err(|e| DataError::io(parent, e))?;
        }
        std::fs::copy(&src, &dst).map_err(|e| DataError::io(&src, e))?;

        let (min, max) = ranges[id].unwrap_or(fallback);
        let num = opts.num_depths as f64;
        let interval = (max - min) / (num - 1.0) / opts.interval_scale;
        let file = CamFile {
            extrinsics: cam.extrinsics,
            intrinsics: cam.intrinsics,
            depth_line: vec![min, interval, num, max],
        };
        cam::write(&dir.join("cams").join(format!("{id:08}_cam.txt")), &file)?;
        names += &format!("{id:08} {}\n", im.name);
    }
    write_bytes(&dir.join(NAMES_FILE), names.as_bytes())?;
    // Last: `pair.txt` is what makes a folder a scene to the loader.
    pair::write(&dir.join("pair.txt"), pairs)
}

/// Moves the complete scene `tmp` to `out`, replacing an earlier import there (and nothing else): the folder
/// replacement of `common::atomic` (the previous import set aside, and put back if the move fails).
fn replace_dir(tmp: &Path, out: &Path) -> Result<()> {
    if out.exists() && !out.join(NAMES_FILE).is_file() {
        let _ = std::fs::remove_dir_all(tmp);
        return Err(OptionsError::NotAnImport { out: out.to_path_buf(), marker: NAMES_FILE }.into());
    }
    common::atomic::replace_dir(tmp, out).map_err(|e| DataError::io(&e.path, e.source))
}
