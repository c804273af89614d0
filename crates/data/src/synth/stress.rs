//! Stress families (issue 28): named settings of the generator under which one part of the method is expected to
//! struggle, each a change of the training family ([`SynthVariety::training`]) and of the prior's errors
//! ([`PriorErrors`]), so that a family's scenes are generated with [`SynthConfig`] exactly like the transfer
//! family's ([`StressFamily::configure`]). Three groups:
//!
//! - matching that fails: `textureless`, `subpixel_texture`, `repetitive_texture`, `lighting_change`;
//! - prior errors of other kinds (exact depth otherwise, 1 % noise): `local_field`, `edge_bleed`,
//!   `per_object_prior`, `global_scale_shift`;
//! - geometry: `tight_range`, `wide_range`, `dtu_focal`, `blendedmvs_focal`, `short_baseline`, `long_baseline`.
//!
//! The scene-level settings (textures, lights, rig, intrinsics) act through `variety`, i.e. in the `dtu-test`
//! layout; the prior families work in every layout.

use serde::{Deserialize, Serialize};

use super::SynthConfig;
use super::priors::PriorErrors;
use super::texture::SurfaceTexture;
use super::variety::SynthVariety;

/// `subpixel_texture`: checker period in pixels at the rig's distance (below one pixel at every depth the rig
/// sees, and below the renderer's ½-pixel supersampling step: it aliases).
pub const SUBPIXEL_PERIOD_PX: f64 = 0.3;
/// `repetitive_texture`: checker period in pixels at the rig's distance (the depth range sweeps a source-view
/// point over several periods: more than one hypothesis matches).
pub const REPETITIVE_PERIOD_PX: f64 = 4.0;
/// `lighting_change`: least angle between the lights of neighbouring views, degrees.
pub const LIGHT_CHANGE_DEG: f64 = 45.0;
/// `lighting_change`: the range of each view's light intensity.
pub const LIGHT_GAIN: [f64; 2] = [0.5, 1.0];
/// `local_field`: the log-depth field's amplitude, ln 1.1 (the prior is up to 10 % off locally).
pub const LOCAL_FIELD: f64 = 0.095_310_179_804_324_87;
/// `edge_bleed`: how far the foreground bleeds into the background, pixels.
pub const EDGE_BLEED_PX: usize = 3;
/// `per_object_prior`: the relative error on every other object (the prior is 1.2 × the depth there).
pub const OBJECT_SCALE_ERROR: f64 = 0.2;
/// The prior families' per-pixel noise (σ of the relative error).
pub const PRIOR_NOISE: f64 = 0.01;
/// `short_baseline` / `long_baseline`: the angle between neighbouring views, degrees (training: 5–12° of
/// azimuth step). With 8 views a 1° rig spans 7°, so every pair is short.
pub const SHORT_BASELINE_DEG: f64 = 1.0;
/// `long_baseline`: the angle between neighbouring views, degrees.
pub const LONG_BASELINE_DEG: f64 = 15.0;
/// `dtu_focal`: fx/W (DTU's 2892 px at 1600 is 1.81).
pub const DTU_F_OVER_W: [f64; 2] = [1.78, 1.84];
/// `blendedmvs_focal`: fx/W (BlendedMVS's low-res cams are about 0.9–1.2).
pub const BLENDEDMVS_F_OVER_W: [f64; 2] = [0.9, 1.2];

/// A named stress family (snake_case in configurations: `textureless`, `subpixel_texture`, …).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StressFamily {
    /// One constant albedo per object: zero texture variance, only shading and edges to match.
    Textureless,
    /// A strict checker of [`SUBPIXEL_PERIOD_PX`] pixels per period: finer than the pixel grid, it aliases into
    /// a view-dependent pattern.
    SubpixelTexture,
    /// A strict checker of [`REPETITIVE_PERIOD_PX`] pixels per period: several depths match equally well.
    RepetitiveTexture,
    /// Each view its own light, at least [`LIGHT_CHANGE_DEG`] from its neighbour's, with an intensity gain in
    /// [`LIGHT_GAIN`].
    LightingChange,
    /// The prior is the depth times a smooth field of zero mean in log depth (amplitude [`LOCAL_FIELD`], one
    /// period across the image) with no global error: what MDR's refinement is meant to fix.
    LocalField,
    /// The prior bleeds the foreground's depth [`EDGE_BLEED_PX`] pixels into the background across object edges.
    EdgeBleed,
    /// The prior is exact on the even-numbered objects (the ground among them) and 1 + [`OBJECT_SCALE_ERROR`]
    /// times the depth on the odd-numbered ones.
    PerObjectPrior,
    /// Only the prior's global error: scale in [0.9, 1.1] and shift in ±5 % of the median depth per view.
    GlobalScaleShift,
    /// A tight depth range, depth max/min about 1.1–1.3: nearly top-down views of a low scene from afar.
    TightRange,
    /// A wide depth range, max/min ≥ 3: low, close views along the table.
    WideRange,
    /// DTU-like intrinsics, fx/W in [`DTU_F_OVER_W`].
    DtuFocal,
    /// BlendedMVS-like intrinsics, fx/W in [`BLENDEDMVS_F_OVER_W`].
    BlendedmvsFocal,
    /// Neighbouring views [`SHORT_BASELINE_DEG`] apart (one row).
    ShortBaseline,
    /// Neighbouring views [`LONG_BASELINE_DEG`] apart (one row).
    LongBaseline,
}

impl StressFamily {
    /// Every family, in the order of the issue: matching, prior errors, geometry.
    pub const ALL: [Self; 14] = [
        Self::Textureless,
        Self::SubpixelTexture,
        Self::RepetitiveTexture,
        Self::LightingChange,
        Self::LocalField,
        Self::EdgeBleed,
        Self::PerObjectPrior,
        Self::GlobalScaleShift,
        Self::TightRange,
        Self::WideRange,
        Self::DtuFocal,
        Self::BlendedmvsFocal,
        Self::ShortBaseline,
        Self::LongBaseline,
    ];

    /// The family's name, as written in configurations.
    pub fn name(self) -> &'static str {
        match self {
            Self::Textureless => "textureless",
            Self::SubpixelTexture => "subpixel_texture",
            Self::RepetitiveTexture => "repetitive_texture",
            Self::LightingChange => "lighting_change",
            Self::LocalField => "local_field",
            Self::EdgeBleed => "edge_bleed",
            Self::PerObjectPrior => "per_object_prior",
            Self::GlobalScaleShift => "global_scale_shift",
            Self::TightRange => "tight_range",
            Self::WideRange => "wide_range",
            Self::DtuFocal => "dtu_focal",
            Self::BlendedmvsFocal => "blendedmvs_focal",
            Self::ShortBaseline => "short_baseline",
            Self::LongBaseline => "long_baseline",
        }
    }

    /// The family called `name`, if any.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|f| f.name() == name)
    }

    /// The ranges its scenes are drawn from: the training family's, changed where the family says.
    pub fn variety(self) -> SynthVariety {
        let training = SynthVariety::training();
        let baseline = |deg: f64, jitter: f64| SynthVariety {
            step_deg: [deg; 2],
            step_is_view_angle: true,
            rows: [1; 2],
            view_jitter_deg: jitter,
            ..SynthVariety::training()
        };
        match self {
            Self::Textureless => SynthVariety { texture: SurfaceTexture::Constant, ..training },
            Self::SubpixelTexture => {
                SynthVariety { texture: SurfaceTexture::Periodic { period_px: SUBPIXEL_PERIOD_PX }, ..training }
            }
            Self::RepetitiveTexture => {
                SynthVariety { texture: SurfaceTexture::Periodic { period_px: REPETITIVE_PERIOD_PX }, ..training }
            }
            Self::LightingChange => {
                SynthVariety { light_change_deg: LIGHT_CHANGE_DEG, light_gain: LIGHT_GAIN, ..training }
            }
            Self::LocalField | Self::EdgeBleed | Self::PerObjectPrior | Self::GlobalScaleShift => training,
            Self::TightRange => SynthVariety {
                f_over_w: [1.6, 2.2],
                distance: [1.2, 1.35],
                rows: [1; 2],
                step_deg: [5.0, 8.0],
                elevation_deg: [78.0, 85.0],
                depth_margin: [0.01, 0.02],
                object_scale: [0.4, 0.6],
                extra_objects: [0; 2],
                ..training
            },
            Self::WideRange => SynthVariety {
                f_over_w: [1.0, 1.3],
                distance: [0.55, 0.7],
                rows: [1; 2],
                elevation_deg: [12.0, 20.0],
                object_scale: [0.6, 1.0],
                spread: [0.7, 1.0],
                ..training
            },
            Self::DtuFocal => SynthVariety { f_over_w: DTU_F_OVER_W, ..training },
            Self::BlendedmvsFocal => SynthVariety { f_over_w: BLENDEDMVS_F_OVER_W, ..training },
            // Short: a tenth of the usual jitter, which would otherwise be half the step.
            Self::ShortBaseline => baseline(SHORT_BASELINE_DEG, 0.1),
            Self::LongBaseline => baseline(LONG_BASELINE_DEG, super::cameras::JITTER_DEG),
        }
    }

    /// The prior's errors: the prior families' own (exact depth otherwise, [`PRIOR_NOISE`]), the default ones for
    /// every other family.
    pub fn prior_errors(self) -> PriorErrors {
        let exact = PriorErrors { noise: PRIOR_NOISE, ..PriorErrors::exact() };
        match self {
            Self::LocalField => PriorErrors { log_field: LOCAL_FIELD, ..exact },
            Self::EdgeBleed => PriorErrors { edge_bleed_px: EDGE_BLEED_PX, ..exact },
            Self::PerObjectPrior => PriorErrors { object_scale_error: OBJECT_SCALE_ERROR, ..exact },
            Self::GlobalScaleShift => {
                let default = PriorErrors::default();
                PriorErrors { global_scale: default.global_scale, global_shift: default.global_shift, ..exact }
            }
            _ => PriorErrors::default(),
        }
    }

    /// `cfg` with this family's variety and prior errors (layout, counts, size, seed and sampling kept).
    pub fn configure(self, cfg: SynthConfig) -> SynthConfig {
        SynthConfig { variety: Some(self.variety()), prior_errors: self.prior_errors(), ..cfg }
    }
}

impl std::fmt::Display for StressFamily {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::formats::{cam, pair, pfm};
    use crate::synth::render::{NO_OBJECT, render_depth, render_objects};
    use crate::synth::texture::Pattern;
    use crate::synth::writer::{DTU_INTERVAL_SCALE, DTU_NDEPTHS, varied_rig};
    use crate::synth::{SynthLayout, generate};
    use crate::test_support::TempDir;
    use std::path::Path;

    /// The quickstart's kind of scenes (dtu-test, one light, 64×64) of `family`.
    fn config(family: StressFamily, scenes: usize, views: usize, seed: u64) -> SynthConfig {
        let base = SynthConfig { lights: 1, ..SynthConfig::new(SynthLayout::DtuTest, scenes, views, [64, 64], seed) };
        family.configure(base)
    }

    /// Per scan: the cams (with their depth line's max) and the depth maps.
    fn read_back(root: &Path, scenes: usize, views: usize) -> Vec<Vec<(cam::CamFile, f64, crate::raster::DepthMap)>> {
        (1..=scenes)
            .map(|s| {
                let scan = root.join(format!("scan{s}"));
                (0..views)
                    .map(|v| {
                        let c = cam::read(&scan.join(format!("cams/{v:08}_cam.txt"))).unwrap();
                        let hi = c.depth_line[0] + c.depth_line[1] * DTU_NDEPTHS * DTU_INTERVAL_SCALE;
                        let d = pfm::read_depth(&scan.join(format!("depths/{v:08}.pfm"))).unwrap();
                        (c, hi, d)
                    })
                    .collect()
            })
            .collect()
    }

    #[test]
    fn names_round_trip_and_every_family_changes_something() {
        let mut names = std::collections::HashSet::new();
        for f in StressFamily::ALL {
            assert!(names.insert(f.name()), "{f}: unique name");
            assert_eq!(StressFamily::from_name(f.name()), Some(f));
            assert_eq!(serde_json::to_string(&f).unwrap(), format!("\"{}\"", f.name()));
            assert_eq!(serde_json::from_str::<StressFamily>(&format!("\"{f}\"")).unwrap(), f);
            let changed = f.variety() != SynthVariety::training() || f.prior_errors() != PriorErrors::default();
            assert!(changed, "{f} is the training family");
            let base = SynthConfig::new(SynthLayout::DtuTest, 3, 5, [64, 64], 7);
            let cfg = f.configure(base.clone());
            assert_eq!((cfg.variety.clone(), cfg.prior_errors.clone()), (Some(f.variety()), f.prior_errors()));
            assert_eq!(SynthConfig { variety: None, prior_errors: PriorErrors::default(), ..cfg }, base);
        }
        assert_eq!(StressFamily::from_name("textured"), None);
    }

    /// The target the rigs aim at (`writer`'s TARGET_Z_MM above the table's centre).
    fn target() -> nalgebra::Point3<f64> {
        nalgebra::Point3::new(0.0, 0.0, 30.0)
    }

    #[test]
    fn depth_range_families_have_the_ratio_they_promise() {
        let dir = TempDir::new("stress-ranges");
        let (scenes, views) = (6, 8);
        for (f, ok) in [
            (StressFamily::TightRange, (|r: f64| (1.1..=1.3).contains(&r)) as fn(f64) -> bool),
            (StressFamily::WideRange, |r| r >= 3.0),
        ] {
            let root = dir.path().join(f.name());
            generate(&config(f, scenes, views, 3), &root).unwrap();
            for (s, scan) in read_back(&root, scenes, views).iter().enumerate() {
                // Every view of a scan carries the scan's range; the depths lie inside it.
                let (lo, hi) = (scan[0].0.depth_line[0], scan[0].1);
                assert!(ok(hi / lo), "{f} scan {s}: depth max/min {}", hi / lo);
                for (c, _, depth) in scan {
                    assert_eq!(c.depth_line[0], lo);
                    assert!(depth.data.iter().all(|&d| d == 0.0 || (lo..=hi).contains(&(d as f64))));
                }
            }
        }
    }

    #[test]
    fn focal_and_baseline_families_draw_cams_within_their_bounds() {
        let views = 8;
        for (f, [lo, hi]) in
            [(StressFamily::DtuFocal, DTU_F_OVER_W), (StressFamily::BlendedmvsFocal, BLENDEDMVS_F_OVER_W)]
        {
            let cfg = config(f, 20, views, 1);
            let focal: Vec<f64> =
                (0..20).map(|s| varied_rig(&f.variety(), &cfg, s).cams[0].intrinsics[(0, 0)] / 64.0).collect();
            assert!(focal.iter().all(|r| (lo..=hi).contains(r)), "{f}: fx/W {focal:?}");
        }
        // Each view's azimuth and elevation are jittered by ±j: two neighbours' angle is within 2√2·j of the step.
        for (f, step, jitter) in [
            (StressFamily::ShortBaseline, SHORT_BASELINE_DEG, 0.1),
            (StressFamily::LongBaseline, LONG_BASELINE_DEG, super::super::cameras::JITTER_DEG),
        ] {
            assert_eq!(f.variety().view_jitter_deg, jitter);
            let cfg = config(f, 10, views, 2);
            for s in 0..10 {
                let cams = varied_rig(&f.variety(), &cfg, s).cams;
                let dirs: Vec<_> = cams.iter().map(|c| (c.center() - target()).normalize()).collect();
                for w in dirs.windows(2) {
                    let angle = w[0].angle(&w[1]).to_degrees();
                    assert!((angle - step).abs() <= 2.0 * 2f64.sqrt() * jitter, "{f} scene {s}: {angle}° apart");
                }
                // One row: every view at the rig's elevation.
                let el: Vec<f64> = dirs.iter().map(|d| d.z.asin().to_degrees()).collect();
                assert!(el.iter().all(|e| (e - el[0]).abs() <= 2.0 * jitter), "{f}: {el:?}");
            }
        }
    }

    /// The albedo at every surface point view 0 of `family`'s scene `s` sees, with the object.
    fn seen_albedo(
        family: StressFamily,
        s: usize,
    ) -> (Vec<(usize, nalgebra::Point3<f64>)>, crate::synth::scene::Scene) {
        let cfg = config(family, s + 1, 3, 4);
        let rig = varied_rig(&family.variety(), &cfg, s);
        let cam = &rig.cams[0];
        let depth = render_depth(&rig.scene, cam, 64, 64);
        let objects = render_objects(&rig.scene, cam, 64, 64);
        let mut seen = Vec::new();
        for y in 0..64 {
            for x in 0..64 {
                let (d, o) = (depth.at(x, y), objects.at(x, y));
                if o != NO_OBJECT {
                    seen.push((o as usize, cam.unproject(x as f64, y as f64, d as f64)));
                }
            }
        }
        (seen, rig.scene)
    }

    #[test]
    fn textureless_surfaces_have_zero_texture_variance() {
        for s in 0..3 {
            let (seen, scene) = seen_albedo(StressFamily::Textureless, s);
            assert!(seen.len() > 1000);
            for (o, p) in &seen {
                let texture = &scene.objects[*o].texture;
                assert_eq!(texture.pattern, Pattern::Constant);
                // Zero variance: the albedo is the object's one colour at every point.
                assert_eq!(texture.albedo(p), texture.colour_a.map(|c| c.clamp(0.1, 0.9)));
            }
        }
    }

    #[test]
    fn periodic_textures_repeat_at_their_period_and_subpixel_ones_below_a_pixel() {
        for (f, period_px) in [
            (StressFamily::RepetitiveTexture, REPETITIVE_PERIOD_PX),
            (StressFamily::SubpixelTexture, SUBPIXEL_PERIOD_PX),
        ] {
            for s in 0..3 {
                let (seen, scene) = seen_albedo(f, s);
                let periods: Vec<f64> = scene.objects.iter().map(|o| o.texture.coarse).collect();
                assert!(periods.iter().all(|p| *p == periods[0]), "one period per scene");
                let period = periods[0];
                let mut flips = 0;
                for (o, p) in &seen {
                    let t = &scene.objects[*o].texture;
                    assert_eq!(t.pattern, Pattern::Periodic);
                    for axis in [nalgebra::Vector3::x(), nalgebra::Vector3::y(), nalgebra::Vector3::z()] {
                        assert_eq!(t.albedo(&(p + axis * period)), t.albedo(p), "{f}: albedo(p + period) = albedo(p)");
                    }
                    flips += (t.albedo(&(p + nalgebra::Vector3::x() * period / 2.0)) != t.albedo(p)) as usize;
                }
                assert!(flips * 10 > seen.len() * 9, "{f}: half a period along an axis flips the checker");
                // Projected: f·period/z pixels at depth z.
                let cfg = config(f, s + 1, 8, 4);
                let rig = varied_rig(&f.variety(), &cfg, s);
                let fx = rig.cams[0].intrinsics[(0, 0)];
                let z_min = rig
                    .cams
                    .iter()
                    .flat_map(|c| render_depth(&rig.scene, c, 64, 64).data)
                    .filter(|d| *d > 0.0)
                    .fold(f32::INFINITY, f32::min) as f64;
                let z_max =
                    rig.cams.iter().flat_map(|c| render_depth(&rig.scene, c, 64, 64).data).fold(0.0f32, f32::max)
                        as f64;
                let (widest, narrowest) = (fx * period / z_min, fx * period / z_max);
                if f == StressFamily::SubpixelTexture {
                    assert!(widest < 1.0, "{f} scene {s}: period {widest} px at the nearest depth");
                } else {
                    assert!(narrowest > 2.0, "{f} scene {s}: period {narrowest} px at the farthest depth");
                }
                assert!(narrowest <= period_px * 1.5 && widest >= period_px * 0.8, "{f}: {narrowest} … {widest} px");
            }
        }
    }

    #[test]
    fn a_repetitive_texture_repeats_several_times_along_the_depth_range() {
        // The reference's centre ray swept over the cams' depth range moves across its best source view by
        // several texture periods: as many hypotheses see the same colours.
        let dir = TempDir::new("stress-repetitive");
        let (f, scenes) = (StressFamily::RepetitiveTexture, 4);
        let cfg = config(f, scenes, 8, 3);
        generate(&cfg, dir.path()).unwrap();
        for (s, scan) in read_back(dir.path(), scenes, 8).iter().enumerate() {
            let rig = varied_rig(&f.variety(), &cfg, s);
            let pairs = pair::read(&dir.path().join(format!("scan{}/pair.txt", s + 1))).unwrap();
            let (reference, source) = (&rig.cams[0], &rig.cams[pairs.entries[0].sources[0].0]);
            let (lo, hi) = (scan[0].0.depth_line[0], scan[0].1);
            let at = |z: f64| source.project(&reference.unproject(31.5, 31.5, z)).unwrap();
            let ((a, _), (b, z_src)) = (at(lo), at(scan[0].2.at(32, 32) as f64));
            let ((c, _), period) = (at(hi), rig.scene.objects[0].texture.coarse);
            let sweep = (a - b).norm() + (b - c).norm();
            let period_px = source.intrinsics[(0, 0)] * period / z_src;
            assert!(sweep > 1.5 * period_px, "scene {s}: sweep {sweep} px, period {period_px} px");
        }
    }

    #[test]
    fn lighting_change_gives_neighbouring_views_lights_far_apart() {
        let f = StressFamily::LightingChange;
        let views = 8;
        for s in 0..10 {
            let cfg = config(f, s + 1, views, 6);
            let lights = varied_rig(&f.variety(), &cfg, s).view_lights.unwrap();
            assert_eq!(lights.len(), views);
            for w in lights.windows(2) {
                let angle = w[0].direction.angle(&w[1].direction).to_degrees();
                assert!(angle >= LIGHT_CHANGE_DEG, "scene {s}: neighbouring lights {angle}° apart");
            }
            assert!(lights.iter().all(|l| (LIGHT_GAIN[0] as f32..=LIGHT_GAIN[1] as f32).contains(&l.gain)));
            assert!(lights.iter().all(|l| (l.direction.norm() - 1.0).abs() < 1e-9 && l.direction.z > 0.0));
        }
        // Through the writer: the same geometry as the training family's scene, other images.
        let dir = TempDir::new("stress-light");
        let training = SynthConfig { variety: Some(SynthVariety::training()), ..config(f, 1, 3, 6) };
        generate(&config(f, 1, 3, 6), &dir.path().join("changed")).unwrap();
        generate(&training, &dir.path().join("training")).unwrap();
        let read = |which: &str, what: &str| std::fs::read(dir.path().join(which).join("scan1").join(what)).unwrap();
        for v in 0..3 {
            let (depth, image) = (format!("depths/{v:08}.pfm"), format!("images/{v:08}.jpg"));
            assert_eq!(read("changed", &depth), read("training", &depth));
            assert_ne!(read("changed", &image), read("training", &image), "view {v}");
        }
    }

    #[test]
    fn prior_families_write_the_errors_they_name() {
        let dir = TempDir::new("stress-priors");
        let views = 4;
        for f in [
            StressFamily::LocalField,
            StressFamily::EdgeBleed,
            StressFamily::PerObjectPrior,
            StressFamily::GlobalScaleShift,
        ] {
            let cfg = config(f, 2, views, 8);
            let root = dir.path().join(f.name());
            generate(&cfg, &root).unwrap();
            for s in 0..2 {
                let rig = varied_rig(&f.variety(), &cfg, s);
                for v in 0..views {
                    let depth = pfm::read_depth(&root.join(format!("scan{}/depths/{v:08}.pfm", s + 1))).unwrap();
                    let prior = pfm::read_depth(&crate::datasets::mono_prior_path(&root, &format!("scan{}", s + 1), v))
                        .unwrap();
                    let objects = render_objects(&rig.scene, &rig.cams[v], 64, 64);
                    let valid: Vec<usize> = (0..depth.data.len()).filter(|&i| depth.data[i] > 0.0).collect();
                    let log_ratio = |i: usize| (prior.data[i] as f64 / depth.data[i] as f64).ln();
                    let n = valid.len() as f64;
                    let mean = valid.iter().map(|&i| log_ratio(i)).sum::<f64>() / n;
                    let sd = (valid.iter().map(|&i| (log_ratio(i) - mean).powi(2)).sum::<f64>() / n).sqrt();
                    let what = format!("{f} scan {s} view {v}");
                    match f {
                        StressFamily::LocalField => {
                            // Zero mean up to the 1 % noise (its standard error and the −σ²/2 of the log).
                            assert!(mean.abs() < 4.0 * PRIOR_NOISE / n.sqrt() + PRIOR_NOISE.powi(2), "{what}: {mean}");
                            assert!(sd > 2.0 * PRIOR_NOISE && sd < LOCAL_FIELD, "{what}: the field's spread {sd}");
                        }
                        StressFamily::PerObjectPrior => {
                            for &i in &valid {
                                let expected = if objects.data[i] % 2 == 1 { 1.0 + OBJECT_SCALE_ERROR } else { 1.0 };
                                assert!((log_ratio(i) - f64::ln(expected)).abs() < 5.0 * PRIOR_NOISE, "{what}");
                            }
                        }
                        StressFamily::EdgeBleed => {
                            // Off by more than the noise only near another, nearer object.
                            let k = EDGE_BLEED_PX as isize;
                            let mut bled = 0;
                            for &i in &valid {
                                if log_ratio(i).abs() < 5.0 * PRIOR_NOISE {
                                    continue;
                                }
                                bled += 1;
                                let (x, y) = ((i % 64) as isize, (i / 64) as isize);
                                let near_edge = (-k..=k).any(|dy| {
                                    (-k..=k).any(|dx| {
                                        let (qx, qy) = (x + dx, y + dy);
                                        (0..64).contains(&qx)
                                            && (0..64).contains(&qy)
                                            && objects.at(qx as usize, qy as usize) != objects.data[i]
                                            && depth.at(qx as usize, qy as usize) > 0.0
                                            && depth.at(qx as usize, qy as usize) < depth.data[i]
                                    })
                                });
                                assert!(near_edge && log_ratio(i) < 0.0, "{what}: pixel {x},{y} off away from an edge");
                            }
                            assert!(bled > 0, "{what}: nothing bled");
                        }
                        _ => {
                            // prior = a·depth + b·median up to the noise: an affine fit leaves only the noise.
                            let (xs, ys): (Vec<f64>, Vec<f64>) =
                                valid.iter().map(|&i| (depth.data[i] as f64, prior.data[i] as f64)).unzip();
                            let (mx, my) = (xs.iter().sum::<f64>() / n, ys.iter().sum::<f64>() / n);
                            let sxy: f64 = xs.iter().zip(&ys).map(|(x, y)| (x - mx) * (y - my)).sum();
                            let sxx: f64 = xs.iter().map(|x| (x - mx).powi(2)).sum();
                            let (a, b) = (sxy / sxx, my - sxy / sxx * mx);
                            let rms = (xs.iter().zip(&ys).map(|(x, y)| ((a * x + b) / y - 1.0).powi(2)).sum::<f64>()
                                / n)
                                .sqrt();
                            assert!(rms < 1.5 * PRIOR_NOISE, "{what}: residual {rms}");
                            assert!((a - 1.0).abs() <= 0.1 + 0.02, "{what}: scale {a}");
                        }
                    }
                }
            }
        }
    }
}
