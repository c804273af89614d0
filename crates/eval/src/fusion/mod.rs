//! Depth-map fusion into one coloured point cloud (paper §IV-A, "Testing": the dynamic fusion of D2HC-RMVSNet).
//!
//! For every reference pixel with depth d and confidence above the photometric threshold, each source view is
//! checked by forward–backward reprojection (MVSNet's `reproject_with_depth`): the pixel is lifted at d, projected
//! into the source, the source depth is sampled there (bilinear), that point is
//! lifted and projected back. `dist` is the pixel distance to where it lands, `rel` = |d_back − d| / d.
//! (Source samples that would mix in pixels outside the map or without depth are refused; see [`sample_bilinear`].)
//! - **dynamic** (D2HC-RMVSNet, as MVSFormer++ uses it): a source passes at level i if dist < i·¼ px and
//!   rel < i / 1300; the pixel is kept if at some level i ∈ 2..=10 at least i sources pass;
//! - **geometric** (MVSNet): a source passes if dist < 1 px and rel < 0.01; kept if at least N sources pass.
//!
//! The fused depth is the mean of d and the back-projected depths of the sources that pass (dynamic: at the
//! loosest level). The point is that depth lifted through the reference camera, coloured by the reference image.
//! Extension: with a single source (two-view runs) the dynamic rule also admits level 1 (dist < ¼ px,
//! rel < 1/1300), since level 2 needs two views and the reference rule would keep nothing.

use geometry::Camera;
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::EvalError;
use crate::ply::PointCloud;

/// One view's depth map and what comes with it, all at the depth map's resolution.
#[derive(Clone, Copy, Debug)]
pub struct FusionView<'a> {
    /// The camera of the depth map's pixel grid.
    pub camera: &'a Camera,
    /// W of the depth map, in pixels.
    pub width: usize,
    /// H of the depth map, in pixels.
    pub height: usize,
    /// Row-major depth; ≤ 0 or non-finite = no depth.
    pub depth: &'a [f32],
    /// Row-major confidence in [0, 1]; `None` skips the photometric mask.
    pub confidence: Option<&'a [f32]>,
    /// Row-major RGB of the reference image at this resolution; `None` writes no colour.
    pub rgb: Option<&'a [[u8; 3]]>,
}

/// Which consistency rule keeps a pixel.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum FusionMethod {
    /// D2HC-RMVSNet's dynamic consistency (the paper's choice).
    Dynamic,
    /// MVSNet's fixed thresholds.
    Geometric,
}

/// Thresholds of both rules (the paper gives none; defaults: the dynamic rule's as MVSFormer++'s `test.py` runs DTU,
/// `--conf 0.5` and `--rel_diff_base 1300`; the geometric rule's MVSNet's).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FusionOptions {
    /// The consistency rule.
    pub method: FusionMethod,
    /// Photometric mask: keep pixels whose confidence is above this (DTU: 0.5).
    pub confidence_threshold: f32,
    /// Dynamic: pixel threshold per level (level i allows dist < i · this).
    pub dynamic_pixel_step: f64,
    /// Dynamic: relative-depth threshold per level (level i allows rel < i · this).
    pub dynamic_depth_step: f64,
    /// Dynamic: the loosest level (D2HC-RMVSNet: 10).
    pub dynamic_max_level: usize,
    /// Geometric: pixel threshold.
    pub geometric_pixel: f64,
    /// Geometric: relative-depth threshold.
    pub geometric_depth: f64,
    /// Geometric: sources that must pass.
    pub geometric_min_views: usize,
}

impl Default for FusionOptions {
    fn default() -> Self {
        Self {
            method: FusionMethod::Dynamic,
            confidence_threshold: 0.5,
            dynamic_pixel_step: 0.25,
            dynamic_depth_step: 1.0 / 1300.0,
            dynamic_max_level: 10,
            geometric_pixel: 1.0,
            geometric_depth: 0.01,
            geometric_min_views: 3,
        }
    }
}

/// Per reference view: how many pixels had depth, passed the photometric mask, and were kept.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ViewFusionStats {
    /// The reference view id.
    pub view: usize,
    /// Pixels with a depth.
    pub with_depth: usize,
    /// Of those, pixels that passed the photometric (confidence) mask.
    pub photometric: usize,
    /// Of those, pixels the consistency rule kept (points written).
    pub kept: usize,
}

/// The affine maps of one reference–source pair, precomputed so a pixel costs a few multiply-adds.
struct PairMaps {
    /// Source pixel (homogeneous) of reference pixel p at depth d: d·a·p̃ + b.
    a: Matrix3<f64>,
    b: Vector3<f64>,
    /// Reference camera-frame point of source pixel q at depth d_s: d_s·c·q̃ + e.
    c: Matrix3<f64>,
    e: Vector3<f64>,
}

fn pair_maps(reference: &Camera, src: &Camera) -> Result<PairMaps, EvalError> {
    let inv = |k: &Matrix3<f64>| k.try_inverse().ok_or_else(|| EvalError::invalid("camera", "singular intrinsics"));
    let rt = |c: &Camera| {
        (c.extrinsics.fixed_view::<3, 3>(0, 0).into_owned(), c.extrinsics.fixed_view::<3, 1>(0, 3).into_owned())
    };
    let (r_ref, t_ref) = rt(reference);
    let (r_src, t_src) = rt(src);
    let (k_ref_inv, k_src_inv) = (inv(&reference.intrinsics)?, inv(&src.intrinsics)?);
    // X_src = R_rel X_ref + t_rel with R_rel = R_s R_rᵀ, t_rel = t_s − R_rel t_r.
    let r_rel = r_src * r_ref.transpose();
    let t_rel = t_src - r_rel * t_ref;
    let r_back = r_rel.transpose();
    Ok(PairMaps {
        a: src.intrinsics * r_rel * k_ref_inv,
        b: src.intrinsics * t_rel,
        c: r_back * k_src_inv,
        e: -(r_back * t_rel),
    })
}

/// Bilinear sample of a depth map; `None` when a neighbour with non-zero weight lies outside the map or has no
/// depth. (`cv2.remap` with its zero border, which the reference scripts use, would blend such neighbours in as
/// depth 0: at the border and next to holes that yields depths a few per mille short, which pass the loosest
/// dynamic level and bias the fused depth.)
fn sample_bilinear(map: &[f32], w: usize, h: usize, x: f64, y: f64) -> Option<f32> {
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = ((x - x0) as f32, (y - y0) as f32);
    let mut acc = 0.0f32;
    for (dy, wy) in [(0i64, 1.0 - fy), (1, fy)] {
        for (dx, wx) in [(0i64, 1.0 - fx), (1, fx)] {
            let weight = wx * wy;
            if weight == 0.0 {
                continue;
            }
            let (xi, yi) = (x0 as i64 + dx, y0 as i64 + dy);
            if xi < 0 || yi < 0 || xi as usize >= w || yi as usize >= h {
                return None;
            }
            let v = map[yi as usize * w + xi as usize];
            if !(v.is_finite() && v > 0.0) {
                return None;
            }
            acc += weight * v;
        }
    }
    Some(acc)
}

/// Forward–backward reprojection of reference pixel (x, y) at depth `d` through `src`:
/// (pixel distance, relative depth difference, back-projected depth), or `None` when it leaves the source.
fn check(
    maps: &PairMaps,
    src: &FusionView<'_>,
    x: f64,
    y: f64,
    d: f64,
    k_ref: &Matrix3<f64>,
) -> Option<(f64, f64, f64)> {
    let h = maps.a * Vector3::new(x, y, 1.0) * d + maps.b;
    if h.z <= 1e-9 {
        return None;
    }
    let (us, vs) = (h.x / h.z, h.y / h.z);
    if !(us >= 0.0 && vs >= 0.0 && us <= (src.width - 1) as f64 && vs <= (src.height - 1) as f64) {
        return None;
    }
    let ds = sample_bilinear(src.depth, src.width, src.height, us, vs)? as f64;
    let xr = maps.c * Vector3::new(us, vs, 1.0) * ds + maps.e;
    if xr.z <= 1e-9 {
        return None;
    }
    let p = k_ref * xr;
    let (ur, vr) = (p.x / p.z, p.y / p.z);
    let dist = ((ur - x).powi(2) + (vr - y).powi(2)).sqrt();
    Some((dist, (xr.z - d).abs() / d, xr.z))
}

/// Fuses the depth maps of `views`: `pairs` lists, for each reference view (an index into `views`), its source
/// views. Returns the cloud (coloured when every reference has `rgb`) and per-reference statistics.
pub fn fuse(
    views: &[FusionView<'_>],
    pairs: &[(usize, Vec<usize>)],
    opts: &FusionOptions,
) -> Result<(PointCloud, Vec<ViewFusionStats>), EvalError> {
    fuse_with_progress(views, pairs, opts, &|| {})
}

/// [`fuse`], calling `reference_done` once per fused reference view (from the worker threads).
pub fn fuse_with_progress(
    views: &[FusionView<'_>],
    pairs: &[(usize, Vec<usize>)],
    opts: &FusionOptions,
    reference_done: &(dyn Fn() + Sync),
) -> Result<(PointCloud, Vec<ViewFusionStats>), EvalError> {
    for (i, v) in views.iter().enumerate() {
        let n = v.width * v.height;
        if v.depth.len() != n || v.confidence.is_some_and(|c| c.len() != n) || v.rgb.is_some_and(|c| c.len() != n) {
            return Err(EvalError::invalid(
                format!("view {i}"),
                format!("depth, confidence or colour is not {}×{}", v.width, v.height),
            ));
        }
    }
    for (r, srcs) in pairs {
        if let Some(bad) = std::iter::once(r).chain(srcs).find(|&&i| i >= views.len()) {
            return Err(EvalError::invalid("pairs", format!("view index {bad} but only {} views", views.len())));
        }
    }
    let colored = pairs.iter().all(|(r, _)| views[*r].rgb.is_some());
    let per_view: Vec<ViewPoints> = pairs
        .par_iter()
        .map(|(r, srcs)| {
            let fused = fuse_reference(views, *r, srcs, opts);
            reference_done();
            fused
        })
        .collect::<Result<_, _>>()?;
    let total: usize = per_view.iter().map(|(p, _, _)| p.len()).sum();
    let mut cloud = PointCloud {
        points: Vec::with_capacity(total),
        colors: colored.then(|| Vec::with_capacity(total)),
        normals: None,
    };
    let mut stats = Vec::with_capacity(per_view.len());
    for (points, colors, s) in per_view {
        cloud.points.extend(points);
        if let Some(c) = cloud.colors.as_mut() {
            c.extend(colors);
        }
        stats.push(s);
    }
    Ok((cloud, stats))
}

type ViewPoints = (Vec<[f32; 3]>, Vec<[u8; 3]>, ViewFusionStats);

fn fuse_reference(
    views: &[FusionView<'_>],
    r: usize,
    srcs: &[usize],
    opts: &FusionOptions,
) -> Result<ViewPoints, EvalError> {
    let reference = &views[r];
    let maps: Vec<PairMaps> =
        srcs.iter().map(|&s| pair_maps(reference.camera, views[s].camera)).collect::<Result<_, _>>()?;
    let k_ref = reference.camera.intrinsics;
    let n_src = srcs.len();
    // Dynamic levels with enough sources to be satisfiable (count ≥ level needs level ≤ n_src).
    let max_level = opts.dynamic_max_level.min(n_src);
    let min_level = if n_src == 1 { 1 } else { 2 };
    let mut stats = ViewFusionStats { view: r, ..Default::default() };
    let (mut points, mut colors) = (Vec::new(), Vec::new());
    let mut hist = vec![0usize; opts.dynamic_max_level + 1];
    for y in 0..reference.height {
        for x in 0..reference.width {
            let i = y * reference.width + x;
            let d = reference.depth[i] as f64;
            if !(d.is_finite() && d > 0.0) {
                continue;
            }
            stats.with_depth += 1;
            // NaN confidences fail the test too.
            if reference
                .confidence
                .is_some_and(|c| c[i].partial_cmp(&opts.confidence_threshold) != Some(std::cmp::Ordering::Greater))
            {
                continue;
            }
            stats.photometric += 1;
            let (mut sum, mut used) = (d, 1usize);
            let keep = match opts.method {
                FusionMethod::Geometric => {
                    let mut passed = 0;
                    for (m, &s) in maps.iter().zip(srcs) {
                        if let Some((dist, rel, back)) = check(m, &views[s], x as f64, y as f64, d, &k_ref)
                            && dist < opts.geometric_pixel
                            && rel < opts.geometric_depth
                        {
                            passed += 1;
                            sum += back;
                            used += 1;
                        }
                    }
                    passed >= opts.geometric_min_views
                }
                FusionMethod::Dynamic => {
                    // hist[l] = sources that first pass at level l (and so at every looser one):
                    // dist < l·step ⇔ l > dist/step, so the first passing level is ⌊dist/step⌋ + 1.
                    hist.iter_mut().for_each(|c| *c = 0);
                    for (m, &s) in maps.iter().zip(srcs) {
                        let Some((dist, rel, back)) = check(m, &views[s], x as f64, y as f64, d, &k_ref) else {
                            continue;
                        };
                        let first =
                            (dist / opts.dynamic_pixel_step).floor().max((rel / opts.dynamic_depth_step).floor()) + 1.0;
                        if first <= opts.dynamic_max_level as f64 {
                            hist[first as usize] += 1;
                            // The mean takes the sources consistent at the loosest level (MVSFormer++'s average).
                            sum += back;
                            used += 1;
                        }
                    }
                    let mut passing = 0;
                    let mut keep = false;
                    for (level, &h) in hist.iter().enumerate().take(max_level + 1) {
                        passing += h;
                        if level >= min_level && passing >= level {
                            keep = true;
                            break;
                        }
                    }
                    keep
                }
            };
            if !keep {
                continue;
            }
            stats.kept += 1;
            let depth = sum / used as f64;
            let p = reference.camera.unproject(x as f64, y as f64, depth);
            points.push([p.x as f32, p.y as f32, p.z as f32]);
            if let Some(rgb) = reference.rgb {
                colors.push(rgb[i]);
            }
        }
    }
    Ok((points, colors, stats))
}

#[cfg(test)]
mod tests;
