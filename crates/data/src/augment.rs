//! Training augmentation (paper §IV-A, after MVSFormer++/MonoMVSNet): colour jitter with brightness 0.2, contrast 0.1,
//! saturation 0.1, hue 0.05 in random order and with the same factors for every view; gamma U[0.9, 1.1]; random
//! resize-and-crop with the intrinsics updated; scene scale U(0.8, 1.25) on translations and depths. Every draw
//! comes from a generator seeded by (seed, epoch, sample index), so a sample is reproducible.

use geometry::Camera;
use rand::{RngExt, SeedableRng, seq::SliceRandom};
use rand_chacha::ChaCha8Rng;

use crate::raster::{ImageF32, PixelMap};

common::settings! {
/// Augmentation knobs; `Default` is paper §IV-A.
pub struct AugmentConfig {
    /// Brightness factor drawn from [1 − b, 1 + b].
    pub brightness: f32 = 0.2 => with_brightness,
    /// Contrast factor drawn from [1 − c, 1 + c] (blend with the mean grey level).
    pub contrast: f32 = 0.1 => with_contrast,
    /// Saturation factor drawn from [1 − s, 1 + s] (blend with the per-pixel grey).
    pub saturation: f32 = 0.1 => with_saturation,
    /// Hue shift drawn from [−h, h] (fraction of the colour wheel).
    pub hue: f32 = 0.05 => with_hue,
    /// Gamma drawn from this range, applied after the jitter (then clipped to [0, 1]).
    pub gamma: [f32; 2] = [0.9, 1.1] => with_gamma,
    /// Extra zoom drawn per view from this range on top of the scale that makes the image cover H × W; the crop
    /// offset is then uniform. [1.0, 1.2] (our choice). `None`: centre crop, no zoom.
    pub resize: Option<[f64; 2]> = Some([1.0, 1.2]) => with_resize,
    /// Scene-scale factor range applied to translations, depths and the depth range. `None`: off.
    pub scene_scale: Option<[f64; 2]> = Some([0.8, 1.25]) => with_scene_scale,
}
}

/// splitmix64: decorrelates (seed, epoch, index) before seeding ChaCha.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The generator of one sample in one epoch.
pub fn sample_rng(seed: u64, epoch: u64, index: usize) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(mix(mix(mix(seed) ^ epoch) ^ index as u64))
}

fn draw(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    if hi > lo { rng.random_range(lo..hi) } else { lo }
}

/// One draw of the photometric augmentation, shared by all views of a sample.
#[derive(Clone, Debug, PartialEq)]
pub struct ColourJitter {
    /// Order of (brightness, contrast, saturation, hue), as torchvision's `ColorJitter` permutes them.
    pub order: [usize; 4],
    /// Brightness factor (values × it).
    pub brightness: f32,
    /// Contrast factor (blend with the image's mean grey level).
    pub contrast: f32,
    /// Saturation factor (blend with each pixel's grey).
    pub saturation: f32,
    /// Hue shift, as a fraction of the colour wheel.
    pub hue: f32,
    /// Gamma exponent applied after the jitter.
    pub gamma: f32,
}

const GREY: [f32; 3] = [0.2989, 0.587, 0.114];

impl ColourJitter {
    /// One draw of every factor from `cfg`'s ranges, in a random order.
    pub fn sample(cfg: &AugmentConfig, rng: &mut ChaCha8Rng) -> Self {
        let mut order = [0, 1, 2, 3];
        order.shuffle(rng);
        let around_one = |rng: &mut ChaCha8Rng, r: f32| draw(rng, (1.0 - r).max(0.0) as f64, (1.0 + r) as f64) as f32;
        Self {
            order,
            brightness: around_one(rng, cfg.brightness),
            contrast: around_one(rng, cfg.contrast),
            saturation: around_one(rng, cfg.saturation),
            hue: draw(rng, -cfg.hue as f64, cfg.hue as f64) as f32,
            gamma: draw(rng, cfg.gamma[0] as f64, cfg.gamma[1] as f64) as f32,
        }
    }

    /// Applies the jitter then the gamma to a `[3, H, W]` image in [0, 1].
    pub fn apply(&self, img: &mut ImageF32) {
        let n = img.height * img.width;
        let (r, rest) = img.data.split_at_mut(n);
        let (g, b) = rest.split_at_mut(n);
        for &op in &self.order {
            match op {
                0 => {
                    for v in r.iter_mut().chain(g.iter_mut()).chain(b.iter_mut()) {
                        *v = (*v * self.brightness).clamp(0.0, 1.0);
                    }
                }
                1 => {
                    let mean = (0..n).map(|i| GREY[0] * r[i] + GREY[1] * g[i] + GREY[2] * b[i]).sum::<f32>() / n as f32;
                    let f = self.contrast;
                    for v in r.iter_mut().chain(g.iter_mut()).chain(b.iter_mut()) {
                        *v = (f * *v + (1.0 - f) * mean).clamp(0.0, 1.0);
                    }
                }
                2 => {
                    let f = self.saturation;
                    for i in 0..n {
                        let grey = GREY[0] * r[i] + GREY[1] * g[i] + GREY[2] * b[i];
                        r[i] = (f * r[i] + (1.0 - f) * grey).clamp(0.0, 1.0);
                        g[i] = (f * g[i] + (1.0 - f) * grey).clamp(0.0, 1.0);
                        b[i] = (f * b[i] + (1.0 - f) * grey).clamp(0.0, 1.0);
                    }
                }
                _ => {
                    for i in 0..n {
                        let (h, s, v) = rgb_to_hsv(r[i], g[i], b[i]);
                        (r[i], g[i], b[i]) = hsv_to_rgb((h + self.hue).rem_euclid(1.0), s, v);
                    }
                }
            }
        }
        // x^γ by a 1024-interval table (error < 3e-4 near 0, far less elsewhere): powf per value costs more
        // than the whole jitter.
        const N: usize = 1024;
        let table: Vec<f32> = (0..=N).map(|i| (i as f32 / N as f32).powf(self.gamma)).collect();
        for v in &mut img.data {
            let p = v.clamp(0.0, 1.0) * N as f32;
            let i = (p as usize).min(N - 1);
            *v = table[i] + (table[i + 1] - table[i]) * (p - i as f32);
        }
    }
}

/// h, s, v in [0, 1].
fn rgb_to_hsv(r: f32, g: f32, b: f32) -> (f32, f32, f32) {
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let d = max - min;
    let h = if d <= 0.0 {
        0.0
    } else if max == r {
        let h = (g - b) / d;
        (if h < 0.0 { h + 6.0 } else { h }) / 6.0
    } else if max == g {
        ((b - r) / d + 2.0) / 6.0
    } else {
        ((r - g) / d + 4.0) / 6.0
    };
    let s = if max <= 0.0 { 0.0 } else { d / max };
    (h, s, max)
}

fn hsv_to_rgb(h: f32, s: f32, v: f32) -> (f32, f32, f32) {
    let h6 = h * 6.0;
    let i = h6.floor();
    let f = h6 - i;
    let (p, q, t) = (v * (1.0 - s), v * (1.0 - s * f), v * (1.0 - s * (1.0 - f)));
    match (i as i32).rem_euclid(6) {
        0 => (v, t, p),
        1 => (q, v, p),
        2 => (p, v, t),
        3 => (p, q, v),
        4 => (t, p, v),
        _ => (v, p, q),
    }
}

/// Where a view's crop goes.
pub enum Crop<'a> {
    /// The centre of the resized image (evaluation, validation).
    Centre,
    /// A uniform offset drawn from this generator (training).
    Random(&'a mut ChaCha8Rng),
}

/// The resize-and-crop of one view from its stored size to the output `out_w`×`out_h`: scale so the image covers
/// the output (DTU test: 1200×1600 → ×0.72 → 864×1152), times `zoom`, then crop (centre: DTU test rows 16 … 847).
pub fn view_map(stored_w: usize, stored_h: usize, out_w: usize, out_h: usize, zoom: f64, crop: Crop<'_>) -> PixelMap {
    let s = (out_w as f64 / stored_w as f64).max(out_h as f64 / stored_h as f64) * zoom;
    let spare_x = (s * stored_w as f64 - out_w as f64 + 1e-6).floor().max(0.0);
    let spare_y = (s * stored_h as f64 - out_h as f64 + 1e-6).floor().max(0.0);
    let (ox, oy) = match crop {
        Crop::Centre => ((spare_x / 2.0).floor(), (spare_y / 2.0).floor()),
        Crop::Random(rng) => (rng.random_range(0..=spare_x as u64) as f64, rng.random_range(0..=spare_y as u64) as f64),
    };
    PixelMap::resize(s, s).then(PixelMap::crop(ox, oy))
}

/// Draws the zoom of one view (1 when resizing is off).
pub fn draw_zoom(cfg: Option<&AugmentConfig>, rng: &mut ChaCha8Rng) -> f64 {
    match cfg.and_then(|c| c.resize) {
        Some([lo, hi]) => draw(rng, lo, hi),
        None => 1.0,
    }
}

/// Draws the scene scale of a sample (1 when off).
pub fn draw_scene_scale(cfg: Option<&AugmentConfig>, rng: &mut ChaCha8Rng) -> f64 {
    match cfg.and_then(|c| c.scene_scale) {
        Some([lo, hi]) => draw(rng, lo, hi),
        None => 1.0,
    }
}

/// Resamples a view's image and updates its camera with the same map: content and projection stay together.
pub fn warp_view(img: &ImageF32, cam: &Camera, map: &PixelMap, out_w: usize, out_h: usize) -> (ImageF32, Camera) {
    (map.warp_image(img, out_w, out_h), map.camera(cam))
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::{Matrix3, Matrix4, Point3, Rotation3, Vector3};

    fn smooth_image(w: usize, h: usize) -> ImageF32 {
        let mut img = ImageF32::new(3, h, w, 0.0);
        for y in 0..h {
            for x in 0..w {
                let (xf, yf) = (x as f32, y as f32);
                img.set(0, y, x, 0.5 + 0.4 * (xf * 0.11).sin() * (yf * 0.07).cos());
                img.set(1, y, x, 0.5 + 0.4 * (xf * 0.05 + yf * 0.09).sin());
                img.set(2, y, x, 0.3 + 0.002 * (xf + yf));
            }
        }
        img
    }

    fn camera() -> Camera {
        let k = Matrix3::new(150.0, 0.0, 79.5, 0.0, 150.0, 59.5, 0.0, 0.0, 1.0);
        let mut e = Matrix4::identity();
        e.fixed_view_mut::<3, 3>(0, 0).copy_from(Rotation3::from_euler_angles(0.2, -0.1, 0.05).matrix());
        e.fixed_view_mut::<3, 1>(0, 3).copy_from(&Vector3::new(10.0, -5.0, 30.0));
        Camera::new(k, e).unwrap()
    }

    #[test]
    fn same_seed_same_draws_and_different_index_differs() {
        let cfg = AugmentConfig::default();
        let a = ColourJitter::sample(&cfg, &mut sample_rng(7, 0, 3));
        let b = ColourJitter::sample(&cfg, &mut sample_rng(7, 0, 3));
        let c = ColourJitter::sample(&cfg, &mut sample_rng(7, 0, 4));
        let d = ColourJitter::sample(&cfg, &mut sample_rng(7, 1, 3));
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert_ne!(a, d);
        assert!((0.8..=1.2).contains(&a.brightness) && (0.9..=1.1).contains(&a.contrast));
        assert!((0.9..=1.1).contains(&a.saturation) && a.hue.abs() <= 0.05 && (0.9..=1.1).contains(&a.gamma));
    }

    #[test]
    fn jitter_factors_do_what_torchvision_does() {
        let px = |r, g, b| {
            let mut img = ImageF32::new(3, 1, 1, 0.0);
            img.data = vec![r, g, b];
            img
        };
        // `op` once; the other three slots are brightness ×1, a no-op on [0, 1] values.
        let only = |op: usize, f: f32| ColourJitter {
            order: [op, 0, 0, 0],
            brightness: if op == 0 { f } else { 1.0 },
            contrast: if op == 1 { f } else { 1.0 },
            saturation: if op == 2 { f } else { 1.0 },
            hue: if op == 3 { f } else { 0.0 },
            gamma: 1.0,
        };
        let mut img = px(0.5, 0.25, 0.1);
        only(0, 1.1).apply(&mut img);
        assert_relative_eq!(img.data[0], 0.5 * 1.1 * 1.1 * 1.1 * 1.1, epsilon = 1e-5);
        let mut img = px(0.5, 0.25, 0.1);
        ColourJitter { order: [0, 3, 3, 3], ..only(0, 1.2) }.apply(&mut img);
        assert_relative_eq!(img.data[0], 0.6, epsilon = 1e-5);
        // Saturation 0 turns a pixel grey.
        let mut img = px(0.5, 0.25, 0.1);
        only(2, 0.0).apply(&mut img);
        let grey = 0.2989 * 0.5 + 0.587 * 0.25 + 0.114 * 0.1;
        for v in img.data {
            assert_relative_eq!(v, grey, epsilon = 1e-5);
        }
        // Contrast 0 gives the mean grey level everywhere.
        let mut img = ImageF32::new(3, 1, 2, 0.0);
        img.data = vec![0.2, 0.6, 0.2, 0.6, 0.2, 0.6];
        only(1, 0.0).apply(&mut img);
        for v in img.data {
            assert_relative_eq!(v, 0.4 * 0.9999, epsilon = 1e-5);
        }
        // A hue shift of 1/3 turns pure red into pure green.
        let mut img = px(1.0, 0.0, 0.0);
        only(3, 1.0 / 3.0).apply(&mut img);
        assert_relative_eq!(img.data[1], 1.0, epsilon = 1e-4);
        assert_relative_eq!(img.data[0], 0.0, epsilon = 1e-4);
        // Gamma.
        let mut img = px(0.25, 0.25, 0.25);
        ColourJitter { gamma: 0.5, ..only(0, 1.0) }.apply(&mut img);
        assert_relative_eq!(img.data[0], 0.5, epsilon = 1e-5);
    }

    #[test]
    fn tabulated_gamma_matches_powf() {
        let mut img = ImageF32::new(3, 1, 400, 0.0);
        for (i, v) in img.data.iter_mut().enumerate() {
            *v = i as f32 / 1199.0;
        }
        let orig = img.clone();
        let j = ColourJitter { order: [0; 4], brightness: 1.0, contrast: 1.0, saturation: 1.0, hue: 0.0, gamma: 0.9 };
        j.apply(&mut img);
        for (a, b) in orig.data.iter().zip(&img.data) {
            assert!((a.powf(0.9) - b).abs() < 3e-4, "{a}: {} vs {b}", a.powf(0.9));
        }
    }

    #[test]
    fn view_map_matches_the_dtu_test_protocol() {
        // DTU at the paper's 832×1152 (§IV-A), our way (DESIGN.md "Choices"): 1200×1600 → ×0.72 → 864×1152 →
        // centre crop to 832 rows (cy − 16).
        let m = view_map(1600, 1200, 1152, 832, 1.0, Crop::Centre);
        assert_relative_eq!(m.sx, 0.72, epsilon = 1e-12);
        assert_eq!((m.ox, m.oy), (0.0, 16.0));
        // Identity when the stored size is the output size.
        assert_eq!(view_map(640, 512, 640, 512, 1.0, Crop::Centre), PixelMap::IDENTITY);
    }

    #[test]
    fn random_crops_stay_inside_the_resized_image() {
        let mut rng = sample_rng(1, 0, 0);
        for _ in 0..50 {
            let zoom = draw_zoom(Some(&AugmentConfig::default()), &mut rng);
            assert!((1.0..1.2).contains(&zoom));
            let m = view_map(160, 120, 128, 96, zoom, Crop::Random(&mut rng));
            let (u0, v0) = m.to_input(0.0, 0.0);
            let (u1, v1) = m.to_input(127.0, 95.0);
            assert!(u0 >= 0.0 && v0 >= 0.0 && u1 <= 159.0 + 1e-9 && v1 <= 119.0 + 1e-9, "{m:?}");
        }
    }

    #[test]
    fn a_3d_point_keeps_its_image_content_after_augmentation() {
        let (img, cam) = (smooth_image(160, 120), camera());
        let cfg = AugmentConfig::default();
        let mut rng = sample_rng(42, 0, 0);
        for trial in 0..10 {
            let zoom = draw_zoom(Some(&cfg), &mut rng);
            let map = view_map(160, 120, 128, 96, zoom, Crop::Random(&mut rng));
            let s = draw_scene_scale(Some(&cfg), &mut rng);
            let (out, out_cam) = warp_view(&img, &cam, &map, 128, 96);
            let out_cam = out_cam.with_scene_scale(s);
            for (u, v, d) in [(70.0, 50.0, 40.0), (90.3, 66.6, 55.0), (60.0, 40.0, 35.0)] {
                let p = cam.unproject(u, v, d);
                let (uv, z) = out_cam.project(&Point3::from(p.coords * s)).unwrap();
                assert_relative_eq!(z, d * s, epsilon = 1e-9);
                if uv.x < 1.0 || uv.y < 1.0 || uv.x > 126.0 || uv.y > 94.0 {
                    continue;
                }
                for c in 0..3 {
                    let before = img.bilinear(c, u, v);
                    let after = out.bilinear(c, uv.x, uv.y);
                    // Bilinear-of-bilinear on a smooth image: equal to well below one 8-bit level.
                    assert!((before - after).abs() < 2e-3, "trial {trial} c {c}: {before} vs {after}");
                }
            }
        }
    }
}
