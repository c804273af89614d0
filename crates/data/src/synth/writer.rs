//! Writes synthetic scenes in the real layouts (see `datasets/`), with the real geometric relations:
//!
//! - `dtu`: the rig is rendered at an "original" resolution 2·(W + 2·mw) × 2·(H + 2·mh) (1600×1200 for a
//!   640×512 crop: mw = W/8, mh = 44·H/512) into `Depths_raw`; images are rendered at ×0.5 and cropped by
//!   (mw, mh) into `Rectified` (7 lights); `Cameras/train` holds K at 1/4 of the crop, `Cameras/` at the
//!   original size; `Depths/` the 1/4 ground truth. All scans share the rig and `Cameras/pair.txt`, as in DTU.
//!   Depth lines are (min, interval) with interval = range / (192 · 1.06), the loader's defaults.
//! - `dtu-test`: `scan{N}/{images,cams,depths}` and `scan{N}/pair.txt` at the full image size.
//! - `blendedmvs`: `{PID}/{blended_images,cams,rendered_depth_maps}`, a random scene unit per scan and
//!   four-value depth lines (min, interval, 128, max) per view.
//!
//! Every layout also gets priors at `mono_priors/{scan}/{id:08}.pfm` over the stored image, `scans.txt` and
//! `synth.json` (the configuration). Same seed, same files.

use std::path::{Path, PathBuf};

use geometry::Camera;
use nalgebra::{Matrix3, Point3, Vector3};
use rand::RngExt;
use rayon::prelude::*;

use super::variety::ViewLight;
use super::{
    SYNTH_MANIFEST, SynthConfig, SynthLayout, SynthSummary, SynthVariety, cameras, pairs, priors, render, scene::Scene,
};
use crate::augment::sample_rng;
use crate::datasets::mono_prior_path;
use crate::error::{DataError, OptionsError, Result, write_bytes};
use crate::formats::cam::{self, CamFile};
use crate::formats::{image, lists, pair, pfm};
use crate::raster::{DepthMap, PixelMap};

/// Hypotheses and interval scale that the (min, interval) lines are written for (the loader's defaults).
pub(crate) const DTU_NDEPTHS: f64 = 192.0;
pub(crate) const DTU_INTERVAL_SCALE: f64 = 1.06;
const BMVS_NDEPTHS: f64 = 128.0;
/// Focal length over image width: DTU's 2892 px at 1600; wider for the BlendedMVS-like scenes.
const DTU_F_OVER_W: f64 = 1.81;
const BMVS_F_OVER_W: f64 = 1.2;
/// Half-width (mm) of the table area that fills the image at the rig distance.
const FRAMED_HALF_MM: f64 = 180.0;
/// The rig aims this high above the table (mm).
const TARGET_Z_MM: f64 = 30.0;
/// Sources per reference in the pair files.
const MAX_SOURCES: usize = 10;
/// Depth samples per view for the view-selection score.
const SCORE_POINTS: usize = 150;
/// Generator streams of the per-scene variety (far from the priors' streams 2 + scene).
const VARIETY_STREAM: u64 = 1 << 40;

fn intrinsics(f: f64, w: usize, h: usize) -> Matrix3<f64> {
    Matrix3::new(f, 0.0, (w as f64 - 1.0) / 2.0, 0.0, f, (h as f64 - 1.0) / 2.0, 0.0, 0.0, 1.0)
}

/// Directions towards the lights: one (for single-light layouts) or `n` spread over 120° of azimuth like DTU's
/// LED positions.
fn light_dirs(n: usize) -> Vec<Vector3<f64>> {
    if n <= 1 {
        return vec![cameras::direction(25.0, 60.0)];
    }
    (0..n).map(|k| cameras::direction(-60.0 + 120.0 * k as f64 / (n - 1) as f64, 55.0)).collect()
}

fn cam_file(cam: &Camera, depth_line: Vec<f64>) -> CamFile {
    CamFile { extrinsics: cam.extrinsics, intrinsics: cam.intrinsics, depth_line }
}

/// Valid depth range of a map, `None` when it has no valid pixel.
fn range_of(depth: &DepthMap) -> Option<(f64, f64)> {
    let valid = depth.data.iter().copied().filter(|d| *d > 0.0);
    let (lo, hi) = valid.fold((f32::INFINITY, 0.0f32), |(lo, hi), d| (lo.min(d), hi.max(d)));
    (hi > 0.0).then_some((lo as f64, hi as f64))
}

fn merge(a: Option<(f64, f64)>, b: Option<(f64, f64)>) -> Option<(f64, f64)> {
    match (a, b) {
        (Some(a), Some(b)) => Some((a.0.min(b.0), a.1.max(b.1))),
        (a, None) => a,
        (None, b) => b,
    }
}

/// Range with a 5% margin on each side.
fn padded((lo, hi): (f64, f64)) -> (f64, f64) {
    (lo * 0.95, hi * 1.05)
}

/// Generates the scenes of `cfg` under `out`.
pub fn generate(cfg: &SynthConfig, out: &Path) -> Result<SynthSummary> {
    generate_with_progress(cfg, out, &|| {})
}

/// [`generate`], calling `view_done` once per rendered view (`scenes × views` calls, from the worker threads).
pub fn generate_with_progress(cfg: &SynthConfig, out: &Path, view_done: &(dyn Fn() + Sync)) -> Result<SynthSummary> {
    let [h, w] = cfg.size;
    if cfg.scenes == 0 || cfg.views < 2 {
        return Err(OptionsError::SynthCounts { scenes: cfg.scenes, views: cfg.views }.into());
    }
    if h < 16 || w < 16 || h % 8 != 0 || w % 8 != 0 {
        return Err(OptionsError::SynthSize { h, w }.into());
    }
    if !(1..=4).contains(&cfg.supersampling) || !(1..=7).contains(&cfg.lights) {
        return Err(OptionsError::SynthSampling { supersampling: cfg.supersampling, lights: cfg.lights }.into());
    }
    std::fs::create_dir_all(out).map_err(|e| DataError::io(out, e))?;
    let (scans, range) = match cfg.layout {
        SynthLayout::Dtu => write_dtu(cfg, out, view_done)?,
        SynthLayout::DtuTest => write_scene_layout(cfg, out, view_done)?,
        SynthLayout::BlendedMvs => write_blendedmvs(cfg, out, view_done)?,
    };
    let list = out.join("scans.txt");
    lists::write(&list, &scans)?;
    let manifest = serde_json::to_string_pretty(cfg)
        .map_err(|e| DataError::malformed(&out.join(SYNTH_MANIFEST), e.to_string()))?;
    write_bytes(&out.join(SYNTH_MANIFEST), manifest.as_bytes())?;
    Ok(SynthSummary { root: out.to_path_buf(), scans, list, depth_min: range.0, depth_max: range.1 })
}

fn no_depth(what: &str) -> DataError {
    OptionsError::NoView { what: what.into() }.into()
}

fn write_dtu(cfg: &SynthConfig, out: &Path, view_done: &(dyn Fn() + Sync)) -> Result<(Vec<String>, (f64, f64))> {
    let [h, w] = cfg.size;
    let (mw, mh) = ((w as f64 / 8.0).round() as usize, (h as f64 * 44.0 / 512.0).round() as usize);
    let (half_w, half_h) = (w + 2 * mw, h + 2 * mh);
    let (raw_w, raw_h) = (2 * half_w, 2 * half_h);
    let f_half = DTU_F_OVER_W * half_w as f64;
    let radius = 2.0 * FRAMED_HALF_MM * DTU_F_OVER_W;
    let raw_cams = cameras::dtu_arc(
        cfg.views,
        radius,
        Point3::new(0.0, 0.0, TARGET_Z_MM),
        intrinsics(2.0 * f_half, raw_w, raw_h),
        &mut sample_rng(cfg.seed, 0, 0),
    );
    let to_crop = PixelMap::resize(0.5, 0.5).then(PixelMap::crop(mw as f64, mh as f64));
    let crop_cams: Vec<Camera> = raw_cams.iter().map(|c| to_crop.camera(c)).collect();
    let train_cams: Vec<Camera> = crop_cams.iter().map(|c| c.scaled(0.25, 0.25)).collect();
    let lights = light_dirs(cfg.lights);
    let fine = 1.5 * radius / f_half;
    let n = cfg.views;
    let mut scores = vec![vec![0.0; n]; n];
    let mut range = None;
    let mut scans = Vec::new();
    for s in 0..cfg.scenes {
        let name = format!("scan{}", s + 1);
        let scene = Scene::random(&mut sample_rng(cfg.seed, 1, s), 1.0, fine);
        let views: Vec<(DepthMap, Option<(f64, f64)>)> = (0..n)
            .into_par_iter()
            .map(|v| -> Result<_> {
                let raw = render::render_depth(&scene, &raw_cams[v], raw_w, raw_h);
                let raw_dir = out.join("Depths_raw").join(&name);
                pfm::write_depth(&raw_dir.join(format!("depth_map_{v:04}.pfm")), &raw)?;
                image::write_mask(&raw_dir.join(format!("depth_visual_{v:04}.png")), &raw.valid_mask())?;
                // Exactly what the loader derives: ×0.5 nearest, then the images' crop.
                let gt = raw.downsample_nearest(2).crop(mw, mh, w, h);
                let low = gt.downsample_nearest(4);
                pfm::write_depth(
                    &out.join("Depths").join(format!("{name}_train")).join(format!("depth_map_{v:04}.pfm")),
                    &low,
                )?;
                let images = render::render_images(&scene, &crop_cams[v], w, h, &lights, cfg.supersampling);
                for (l, img) in images.iter().enumerate() {
                    let p = out
                        .join("Rectified")
                        .join(format!("{name}_train"))
                        .join(format!("rect_{:03}_{l}_r5000.png", v + 1));
                    image::write_rgb(&p, img)?;
                }
                let objects = cfg.prior_errors.uses_objects().then(|| {
                    render::render_objects(&scene, &raw_cams[v], raw_w, raw_h).downsample_nearest(2).crop(mw, mh, w, h)
                });
                let prior = priors::make_prior_with_objects(
                    &gt,
                    objects.as_ref(),
                    &cfg.prior_errors,
                    &mut sample_rng(cfg.seed, 2 + s as u64, v),
                );
                pfm::write_depth(&mono_prior_path(out, &name, v), &prior)?;
                Ok((low, range_of(&gt)))
            })
            .inspect(|_| view_done())
            .collect::<Result<_>>()?;
        let (lows, ranges): (Vec<DepthMap>, Vec<_>) = views.into_iter().unzip();
        range = ranges.into_iter().fold(range, merge);
        let sc = pairs::pair_scores(&train_cams, &lows, SCORE_POINTS);
        for i in 0..n {
            for j in 0..n {
                scores[i][j] += sc[i][j];
            }
        }
        scans.push(name);
    }
    let (lo, hi) = padded(range.ok_or_else(|| no_depth("DTU"))?);
    let interval = (hi - lo) / (DTU_NDEPTHS * DTU_INTERVAL_SCALE);
    for v in 0..n {
        cam::write(
            &out.join("Cameras/train").join(format!("{v:08}_cam.txt")),
            &cam_file(&train_cams[v], vec![lo, interval]),
        )?;
        cam::write(&out.join("Cameras").join(format!("{v:08}_cam.txt")), &cam_file(&raw_cams[v], vec![lo, interval]))?;
    }
    pair::write(&out.join("Cameras/pair.txt"), &pairs::pair_file(&scores, MAX_SOURCES))?;
    Ok((scans, (lo, hi)))
}

/// Where a scene-layout writer puts a view's image, depth and prior.
struct ViewFiles<'a> {
    image: &'a (dyn Fn(usize) -> PathBuf + Sync),
    depth: &'a (dyn Fn(usize) -> PathBuf + Sync),
    prior: &'a (dyn Fn(usize) -> PathBuf + Sync),
}

/// Renders one scene into its per-view files; returns low-resolution depths for the pair scores (nearest ×1/q,
/// matching the cameras scaled by 1/q) and each view's depth range. `prior_stream` seeds the priors' errors.
/// Per view: its depth map at 1/q and its depth range.
type RenderedViews = Vec<(DepthMap, Option<(f64, f64)>)>;

fn render_views(
    cfg: &SynthConfig,
    rig: &SceneRig,
    files: &ViewFiles<'_>,
    prior_stream: u64,
    q: usize,
    view_done: &(dyn Fn() + Sync),
) -> Result<RenderedViews> {
    let [h, w] = cfg.size;
    let (scene, cams) = (&rig.scene, &rig.cams);
    (0..cams.len())
        .into_par_iter()
        .map(|v| -> Result<_> {
            let depth = render::render_depth(scene, &cams[v], w, h);
            pfm::write_depth(&(files.depth)(v), &depth)?;
            let img = match &rig.view_lights {
                None => render::render_images(scene, &cams[v], w, h, &rig.lights, cfg.supersampling).remove(0),
                Some(lights) => {
                    let light = lights[v];
                    let mut img =
                        render::render_images(scene, &cams[v], w, h, &[light.direction], cfg.supersampling).remove(0);
                    img.data.iter_mut().for_each(|x| *x *= light.gain);
                    img
                }
            };
            image::write_rgb(&(files.image)(v), &img)?;
            let objects = cfg.prior_errors.uses_objects().then(|| render::render_objects(scene, &cams[v], w, h));
            let prior = priors::make_prior_with_objects(
                &depth,
                objects.as_ref(),
                &cfg.prior_errors,
                &mut sample_rng(cfg.seed, prior_stream, v),
            );
            pfm::write_depth(&(files.prior)(v), &prior)?;
            Ok((depth.downsample_nearest(q), range_of(&depth)))
        })
        .inspect(|_| view_done())
        .collect()
}

fn score_factor(w: usize) -> usize {
    (w / 160).max(1)
}

fn write_scene_layout(
    cfg: &SynthConfig,
    out: &Path,
    view_done: &(dyn Fn() + Sync),
) -> Result<(Vec<String>, (f64, f64))> {
    let [h, w] = cfg.size;
    let f = DTU_F_OVER_W * w as f64;
    let radius = 2.0 * FRAMED_HALF_MM * DTU_F_OVER_W;
    let fixed_cams = cameras::dtu_arc(
        cfg.views,
        radius,
        Point3::new(0.0, 0.0, TARGET_Z_MM),
        intrinsics(f, w, h),
        &mut sample_rng(cfg.seed, 0, 0),
    );
    let q = score_factor(w);
    let mut all = None;
    let mut scans = Vec::new();
    for s in 0..cfg.scenes {
        let name = format!("scan{}", s + 1);
        let dir = out.join(&name);
        let rig = match &cfg.variety {
            None => SceneRig {
                cams: fixed_cams.clone(),
                scene: Scene::random(&mut sample_rng(cfg.seed, 1, s), 1.0, 1.5 * radius / f),
                lights: light_dirs(1),
                view_lights: None,
                margin: None,
            },
            Some(variety) => varied_rig(variety, cfg, s),
        };
        let files = ViewFiles {
            image: &|v| dir.join("images").join(format!("{v:08}.jpg")),
            depth: &|v| dir.join("depths").join(format!("{v:08}.pfm")),
            prior: &|v| mono_prior_path(out, &name, v),
        };
        let views = render_views(cfg, &rig, &files, 2 + s as u64, q, view_done)?;
        let (lows, ranges): (Vec<DepthMap>, Vec<_>) = views.into_iter().unzip();
        let (near, far) = ranges.into_iter().fold(None, merge).ok_or_else(|| no_depth(&name))?;
        let (lo, hi) = match rig.margin {
            None => padded((near, far)),
            Some([below, above]) => (near * (1.0 - below), far * (1.0 + above)),
        };
        all = merge(all, Some((lo, hi)));
        let interval = (hi - lo) / (DTU_NDEPTHS * DTU_INTERVAL_SCALE);
        for (v, c) in rig.cams.iter().enumerate() {
            cam::write(&dir.join("cams").join(format!("{v:08}_cam.txt")), &cam_file(c, vec![lo, interval]))?;
        }
        let low_cams: Vec<Camera> = rig.cams.iter().map(|c| c.scaled(1.0 / q as f64, 1.0 / q as f64)).collect();
        pair::write(
            &dir.join("pair.txt"),
            &pairs::pair_file(&pairs::pair_scores(&low_cams, &lows, SCORE_POINTS), MAX_SOURCES),
        )?;
        scans.push(name);
    }
    Ok((scans, all.ok_or_else(|| no_depth("dtu-test"))?))
}

/// What a scene is rendered with.
pub(crate) struct SceneRig {
    pub(crate) cams: Vec<Camera>,
    pub(crate) scene: Scene,
    lights: Vec<Vector3<f64>>,
    /// One light per view instead of `lights` (the views lit differently).
    pub(crate) view_lights: Option<Vec<ViewLight>>,
    /// The cams' depth range below the nearest and above the farthest depth, fractions (`None`: 5%).
    margin: Option<[f64; 2]>,
}

/// Draws scene `s`'s settings from `variety` (its own generator stream: the objects' stream is the fixed rig's).
pub(crate) fn varied_rig(variety: &SynthVariety, cfg: &SynthConfig, s: usize) -> SceneRig {
    let [h, w] = cfg.size;
    let set = variety.draw(&mut sample_rng(cfg.seed, VARIETY_STREAM, s));
    let f = set.f_over_w * w as f64;
    let mut k = intrinsics(f, w, h);
    k[(0, 2)] += set.principal_offset[0] * w as f64;
    k[(1, 2)] += set.principal_offset[1] * h as f64;
    let radius = 2.0 * FRAMED_HALF_MM * set.f_over_w * set.distance;
    let cams = cameras::arc(
        cfg.views,
        &set.arc,
        radius,
        Point3::new(0.0, 0.0, TARGET_Z_MM),
        k,
        &mut sample_rng(cfg.seed, VARIETY_STREAM + 1, s),
    );
    let mut scene =
        Scene::random_styled(&mut sample_rng(cfg.seed, 1, s), 1.0, set.texture_detail * radius / f, &set.style);
    scene.retexture(variety.texture, radius / f);
    let view_lights = variety.view_lights(set.light, cfg.views, &mut sample_rng(cfg.seed, VARIETY_STREAM + 2, s));
    SceneRig { cams, scene, lights: vec![set.light], view_lights, margin: Some(set.depth_margin) }
}

fn write_blendedmvs(cfg: &SynthConfig, out: &Path, view_done: &(dyn Fn() + Sync)) -> Result<(Vec<String>, (f64, f64))> {
    let [h, w] = cfg.size;
    let f = BMVS_F_OVER_W * w as f64;
    let q = score_factor(w);
    let mut all = None;
    let mut scans = Vec::new();
    for s in 0..cfg.scenes {
        let mut rng = sample_rng(cfg.seed, 1, s);
        // BlendedMVS scenes come in arbitrary units: 1 mm is `unit` scene units, log-uniform in [0.001, 1].
        let unit = 10f64.powf(rng.random_range(-3.0..0.0));
        let pid: String = (0..24).map(|_| char::from_digit(rng.random_range(0..16), 16).unwrap_or('0')).collect();
        let radius = 2.0 * FRAMED_HALF_MM * BMVS_F_OVER_W * unit * rng.random_range(0.9..1.1);
        let cams = cameras::dtu_arc(
            cfg.views,
            radius,
            Point3::new(0.0, 0.0, TARGET_Z_MM * unit),
            intrinsics(f, w, h),
            &mut rng,
        );
        let scene = Scene::random(&mut rng, unit, 1.5 * radius / f);
        let dir = out.join(&pid);
        let files = ViewFiles {
            image: &|v| dir.join("blended_images").join(format!("{v:08}.jpg")),
            depth: &|v| dir.join("rendered_depth_maps").join(format!("{v:08}.pfm")),
            prior: &|v| mono_prior_path(out, &pid, v),
        };
        let rig = SceneRig { cams, scene, lights: light_dirs(1), view_lights: None, margin: None };
        let views = render_views(cfg, &rig, &files, 2 + s as u64, q, view_done)?;
        let cams = rig.cams;
        let (lows, ranges): (Vec<DepthMap>, Vec<_>) = views.into_iter().unzip();
        let scene_range = ranges.iter().copied().fold(None, merge).ok_or_else(|| no_depth(&pid))?;
        for (v, c) in cams.iter().enumerate() {
            let (lo, hi) = padded(ranges[v].unwrap_or(scene_range));
            let line = vec![lo, (hi - lo) / BMVS_NDEPTHS, BMVS_NDEPTHS, hi];
            cam::write(&dir.join("cams").join(format!("{v:08}_cam.txt")), &cam_file(c, line))?;
            all = merge(all, Some((lo, hi)));
        }
        let low_cams: Vec<Camera> = cams.iter().map(|c| c.scaled(1.0 / q as f64, 1.0 / q as f64)).collect();
        pair::write(
            &dir.join("cams/pair.txt"),
            &pairs::pair_file(&pairs::pair_scores(&low_cams, &lows, SCORE_POINTS), MAX_SOURCES),
        )?;
        scans.push(pid);
    }
    Ok((scans, all.ok_or_else(|| no_depth("blendedmvs"))?))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::TempDir;

    fn files(root: &Path) -> Vec<(PathBuf, Vec<u8>)> {
        let mut out = Vec::new();
        let mut stack = vec![root.to_path_buf()];
        while let Some(dir) = stack.pop() {
            for e in std::fs::read_dir(&dir).unwrap() {
                let p = e.unwrap().path();
                if p.is_dir() {
                    stack.push(p);
                } else {
                    out.push((p.strip_prefix(root).unwrap().to_path_buf(), std::fs::read(&p).unwrap()));
                }
            }
        }
        out.sort();
        out
    }

    #[test]
    fn same_seed_writes_the_same_files() {
        let dir = TempDir::new("synth-det");
        for layout in [SynthLayout::Dtu, SynthLayout::DtuTest, SynthLayout::BlendedMvs] {
            let mut cfg = SynthConfig::new(layout, 1, 3, [32, 40], 4);
            cfg.lights = 2;
            let (a, b, c) = (dir.path().join("a"), dir.path().join("b"), dir.path().join("c"));
            generate(&cfg, &a).unwrap();
            // With progress reporting: the same files, one call per rendered view.
            let done = std::sync::atomic::AtomicUsize::new(0);
            generate_with_progress(&cfg, &b, &|| {
                done.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            })
            .unwrap();
            assert_eq!(done.into_inner(), 3, "{layout:?}: one progress call per view");
            generate(&SynthConfig { seed: 5, ..cfg.clone() }, &c).unwrap();
            let (fa, fb, fc) = (files(&a), files(&b), files(&c));
            assert!(fa.len() > 10, "{layout:?}");
            assert_eq!(fa, fb, "{layout:?}");
            assert_ne!(fa, fc, "{layout:?}");
            for d in [a, b, c] {
                std::fs::remove_dir_all(d).unwrap();
            }
        }
    }

    #[test]
    fn varied_scenes_draw_their_own_rig_and_a_depth_range_that_holds_their_depths() {
        let dir = TempDir::new("synth-varied");
        let cfg = SynthConfig {
            variety: Some(SynthVariety::training()),
            ..SynthConfig::new(SynthLayout::DtuTest, 3, 3, [32, 40], 2)
        };
        generate(&cfg, dir.path()).unwrap();
        let mut focal = Vec::new();
        for s in 1..=3 {
            let scan = dir.path().join(format!("scan{s}"));
            let cam = cam::read(&scan.join("cams/00000000_cam.txt")).unwrap();
            let f_over_w = cam.intrinsics[(0, 0)] / 40.0;
            assert!((1.0..=2.2).contains(&f_over_w), "{f_over_w}");
            focal.push(f_over_w);
            let (lo, interval) = (cam.depth_line[0], cam.depth_line[1]);
            let hi = lo + interval * DTU_NDEPTHS * DTU_INTERVAL_SCALE;
            for v in 0..3 {
                let depth = pfm::read_depth(&scan.join(format!("depths/{v:08}.pfm"))).unwrap();
                let (near, far) = range_of(&depth).unwrap();
                assert!(lo < near && far < hi, "scan{s} view {v}: {near} … {far} outside {lo} … {hi}");
            }
        }
        assert!(focal[0] != focal[1] && focal[1] != focal[2], "each scene its own intrinsics: {focal:?}");
        // The fixed rig (no variety) shares one camera across scenes.
        let fixed = dir.path().join("fixed");
        generate(&SynthConfig::new(SynthLayout::DtuTest, 2, 3, [32, 40], 2), &fixed).unwrap();
        let read = |s: usize| cam::read(&fixed.join(format!("scan{s}/cams/00000000_cam.txt"))).unwrap();
        assert_eq!((read(1).intrinsics, read(1).extrinsics), (read(2).intrinsics, read(2).extrinsics));
    }

    /// FNV-1a over every file's relative path and bytes, in path order.
    fn folder_hash(root: &Path) -> u64 {
        let mut h = 0xcbf2_9ce4_8422_2325u64;
        for (path, bytes) in files(root) {
            for b in path.to_string_lossy().as_bytes().iter().chain(&[0u8]).chain(&bytes) {
                h = (h ^ *b as u64).wrapping_mul(0x0000_0100_0000_01b3);
            }
        }
        h
    }

    /// The default draws (every layout, the fixed rig, the training and the transfer family) write the files they
    /// wrote before the stress families existed: the hashes were computed at 1ea8ed2, before any of them was added
    /// (on x86-64 Linux: the renderer's `sin`/`powf` come from the platform's libm).
    #[test]
    fn default_scenes_write_the_files_they_always_wrote() {
        let dir = TempDir::new("synth-default-hash");
        let dtu = SynthConfig { lights: 2, ..SynthConfig::new(SynthLayout::Dtu, 1, 3, [32, 40], 4) };
        let fixed = SynthConfig::new(SynthLayout::DtuTest, 1, 3, [32, 40], 4);
        let training = SynthConfig {
            lights: 1,
            variety: Some(SynthVariety::training()),
            ..SynthConfig::new(SynthLayout::DtuTest, 2, 4, [64, 64], 0)
        };
        let transfer = SynthConfig { seed: 2, variety: Some(SynthVariety::transfer()), ..training.clone() };
        let bmvs = SynthConfig::new(SynthLayout::BlendedMvs, 1, 3, [32, 40], 4);
        let mut got = Vec::new();
        for (name, cfg) in
            [("dtu", dtu), ("fixed", fixed), ("training", training), ("transfer", transfer), ("bmvs", bmvs)]
        {
            let out = dir.path().join(name);
            generate(&cfg, &out).unwrap();
            got.push((name, folder_hash(&out)));
        }
        let expected: [(&str, u64); 5] = [
            ("dtu", 0x4566_6327_2c5a_8943),
            ("fixed", 0x1977_1adb_fa51_6397),
            ("training", 0x7aac_04b8_caaf_fd3c),
            ("transfer", 0x1af2_1cd8_f2aa_ed98),
            ("bmvs", 0x3337_e43d_dff0_e255),
        ];
        assert_eq!(got, expected);
    }

    #[test]
    fn bad_configurations_are_refused() {
        let dir = TempDir::new("synth-bad");
        let bad = |cfg: SynthConfig| generate(&cfg, dir.path()).unwrap_err().to_string();
        assert!(bad(SynthConfig::new(SynthLayout::Dtu, 0, 3, [32, 40], 0)).contains("at least 1 scene"));
        assert!(bad(SynthConfig::new(SynthLayout::Dtu, 1, 1, [32, 40], 0)).contains("2 views"));
        assert!(bad(SynthConfig::new(SynthLayout::Dtu, 1, 3, [30, 40], 0)).contains("multiples of 8"));
        assert!(
            bad(SynthConfig { lights: 8, ..SynthConfig::new(SynthLayout::Dtu, 1, 3, [32, 40], 0) }).contains("lights")
        );
    }
}
