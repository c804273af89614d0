//! Monocular priors with controlled errors, standing in for a depth foundation model's output (paper §III) in the
//! `precomputed` prior source. Starting from the exact depth D:
//!
//! prior = (a(x) · D′(x) · exp(g(x)) + b(x)) · (1 + σ·n(x)), with `blobs` structural errors before the noise,
//!
//! with a(x) = a₀ (1 + α·s₁(x)), b(x) = (b₀ + β·s₂(x)) · median(D) for smooth fields s₁, s₂ ∈ [−1, 1] (a few
//! cells across the image), white noise n, and blobs where the surface is flattened to a wrong depth (what
//! monocular models do to thin or ambiguous structures). Pixels without depth (background) get a far smooth
//! value, since monocular predictions are dense. The stress families' errors (all off by default): g is a smooth
//! log-depth field of zero mean over the pixels with depth (`log_field`), and D′ is D with the foreground bled
//! across object edges (`edge_bleed_px`) and scaled on every other object (`object_scale_error`); the last two
//! need the map of which object each pixel sees ([`make_prior_with_objects`]).

use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use super::render::{NO_OBJECT, ObjectMap};
use super::texture::value_noise;
use crate::raster::DepthMap;

common::settings! {
/// The errors a synthetic monocular prior is given against the exact depth (`mono_priors/`): a global scale and
/// shift, smooth relative fields and per-pixel noise; `Default` is the generator's.
pub struct PriorErrors {
    /// a₀ drawn from [1 − g, 1 + g]: the prior's unknown global scale.
    pub global_scale: f64 = 0.1 => with_global_scale,
    /// b₀ drawn from [−g, g] (fraction of the median depth).
    pub global_shift: f64 = 0.05 => with_global_shift,
    /// α: amplitude of the smooth relative scale error.
    pub scale_field: f64 = 0.05 => with_scale_field,
    /// β: amplitude of the smooth shift error (fraction of the median depth).
    pub shift_field: f64 = 0.02 => with_shift_field,
    /// σ: relative per-pixel noise.
    pub noise: f64 = 0.005 => with_noise,
    /// Number of structural errors.
    pub blobs: usize = 3 => with_blobs,
    /// Relative depth offset of a flattened blob.
    pub blob_error: f64 = 0.08 => with_blob_error,
    /// A: amplitude of a smooth multiplicative field with zero mean in log depth, g = A·f − mean(A·f) over the
    /// pixels with depth, f = sin(2π·(x cos θ + y sin θ)/max(W, H) + φ) (one period across the image, random θ
    /// and φ): a local error with no global one. 0: none.
    #[serde(skip_serializing_if = "is_zero")]
    pub log_field: f64 = 0.0 => with_log_field,
    /// k: each pixel takes the nearest depth of another object within k pixels (Euclidean) where that is
    /// nearer than its own, so the foreground bleeds k pixels into the background across its edges. 0: none.
    #[serde(skip_serializing_if = "is_zero_px")]
    pub edge_bleed_px: usize = 0 => with_edge_bleed_px,
    /// e: the depth times (1 + e) on the odd-numbered objects (in the scene's order; 0 is the ground) and exact
    /// on the even-numbered ones. 0: none.
    #[serde(skip_serializing_if = "is_zero")]
    pub object_scale_error: f64 = 0.0 => with_object_scale_error,
}
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}
fn is_zero_px(v: &usize) -> bool {
    *v == 0
}

impl PriorErrors {
    /// No error at all: the prior is the depth (tests, upper bounds).
    pub fn exact() -> Self {
        Self {
            global_scale: 0.0,
            global_shift: 0.0,
            scale_field: 0.0,
            shift_field: 0.0,
            noise: 0.0,
            blobs: 0,
            blob_error: 0.0,
            log_field: 0.0,
            edge_bleed_px: 0,
            object_scale_error: 0.0,
        }
    }

    /// Whether these errors depend on which object each pixel sees (`edge_bleed_px`, `object_scale_error`).
    pub fn uses_objects(&self) -> bool {
        self.edge_bleed_px > 0 || self.object_scale_error != 0.0
    }
}

/// A standard normal draw (Box–Muller).
fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

fn uniform(rng: &mut ChaCha8Rng, a: f64) -> f64 {
    if a > 0.0 { rng.random_range(-a..a) } else { 0.0 }
}

/// The prior of one view at the depth map's resolution.
pub fn make_prior(depth: &DepthMap, errors: &PriorErrors, rng: &mut ChaCha8Rng) -> DepthMap {
    make_prior_with_objects(depth, None, errors, rng)
}

/// The depth with the object-dependent errors (`object_scale_error`, then `edge_bleed_px`); `None` where a pixel
/// has neither depth nor a bled one.
fn structural_depth(depth: &DepthMap, objects: &ObjectMap, errors: &PriorErrors) -> Vec<Option<f64>> {
    let (w, h) = (depth.width, depth.height);
    let scaled: Vec<Option<f64>> = (0..w * h)
        .map(|i| {
            let d = depth.data[i] as f64;
            let object = objects.data[i];
            let odd = object != NO_OBJECT && object % 2 == 1;
            let factor = if odd { 1.0 + errors.object_scale_error } else { 1.0 };
            (d.is_finite() && d > 0.0).then_some(d * factor)
        })
        .collect();
    // More than the image's size bleeds nothing more.
    let k = errors.edge_bleed_px.min(w.max(h));
    if k == 0 {
        return scaled;
    }
    let r2 = (k * k) as isize;
    let k = k as isize;
    (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as isize, (i / w) as isize);
            let (own, object) = (scaled[i], objects.data[i]);
            let mut best = own;
            for dy in -k..=k {
                for dx in -k..=k {
                    let (qx, qy) = (x + dx, y + dy);
                    if dx * dx + dy * dy > r2 || qx < 0 || qy < 0 || qx >= w as isize || qy >= h as isize {
                        continue;
                    }
                    let j = qy as usize * w + qx as usize;
                    if let Some(q) = scaled[j]
                        && objects.data[j] != object
                        && best.is_none_or(|b| q < b)
                    {
                        best = Some(q);
                    }
                }
            }
            best
        })
        .collect()
}

/// [`make_prior`] with the map of which object each pixel sees (at the depth map's resolution, [`NO_OBJECT`]
/// where none), needed by the object-dependent errors; without it (`None`) those errors are left out.
pub fn make_prior_with_objects(
    depth: &DepthMap,
    objects: Option<&ObjectMap>,
    errors: &PriorErrors,
    rng: &mut ChaCha8Rng,
) -> DepthMap {
    let (w, h) = (depth.width, depth.height);
    let mut valid: Vec<f32> = depth.data.iter().copied().filter(|d| d.is_finite() && *d > 0.0).collect();
    if valid.is_empty() {
        return DepthMap::new(w, h, 1.0);
    }
    valid.sort_by(f32::total_cmp);
    let median = valid[valid.len() / 2] as f64;
    let far = valid[valid.len() - 1] as f64 * 1.15;
    let a0 = 1.0 + uniform(rng, errors.global_scale);
    let b0 = uniform(rng, errors.global_shift);
    let (seed1, seed2, seed3): (u32, u32, u32) = (rng.random(), rng.random(), rng.random());
    let cells = 3.0 / w.max(h) as f64;
    let field =
        |x: usize, y: usize, seed: u32| 2.0 * value_noise([x as f64 * cells, y as f64 * cells, 0.5], seed) - 1.0;
    let has_depth = |d: f32| d.is_finite() && d > 0.0;
    // The zero-mean log-depth field (its direction and phase are drawn only when it is on).
    let log_field: Option<Vec<f64>> = (errors.log_field != 0.0).then(|| {
        let (theta, phi) = (rng.random_range(0.0..std::f64::consts::TAU), rng.random_range(0.0..std::f64::consts::TAU));
        let period = w.max(h) as f64;
        let g: Vec<f64> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f64, (i / w) as f64);
                let t = std::f64::consts::TAU * (x * theta.cos() + y * theta.sin()) / period + phi;
                errors.log_field * t.sin()
            })
            .collect();
        let (sum, n) =
            (0..w * h).filter(|&i| has_depth(depth.data[i])).fold((0.0, 0usize), |(s, n), i| (s + g[i], n + 1));
        let mean = sum / n as f64;
        g.into_iter().map(|v| v - mean).collect()
    });
    let structural = match objects {
        Some(objects) if errors.uses_objects() && objects.width == w && objects.height == h => {
            Some(structural_depth(depth, objects, errors))
        }
        _ => None,
    };
    let mut out = DepthMap::new(w, h, 0.0);
    for y in 0..h {
        for x in 0..w {
            let raw = depth.at(x, y);
            let d = match &structural {
                Some(s) => s[y * w + x],
                None => has_depth(raw).then_some(raw as f64),
            };
            let d = d.unwrap_or_else(|| far * (1.0 + 0.03 * field(x, y, seed3)));
            let d = match &log_field {
                Some(g) => d * g[y * w + x].exp(),
                None => d,
            };
            let a = a0 * (1.0 + errors.scale_field * field(x, y, seed1));
            let b = (b0 + errors.shift_field * field(x, y, seed2)) * median;
            out.set(x, y, (a * d + b) as f32);
        }
    }
    for _ in 0..errors.blobs {
        let (cx, cy) = (rng.random_range(0.0..w as f64), rng.random_range(0.0..h as f64));
        let r = rng.random_range(0.06..0.14) * w.min(h) as f64;
        let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let flat = out.at((cx as usize).min(w - 1), (cy as usize).min(h - 1)) as f64 * (1.0 + sign * errors.blob_error);
        let (x0, x1) = ((cx - r).max(0.0) as usize, ((cx + r).ceil() as usize).min(w));
        let (y0, y1) = ((cy - r).max(0.0) as usize, ((cy + r).ceil() as usize).min(h));
        for y in y0..y1 {
            for x in x0..x1 {
                let q = ((x as f64 - cx).powi(2) + (y as f64 - cy).powi(2)) / (r * r);
                if q < 1.0 {
                    let wgt = (1.0 - q).powi(2);
                    let v = out.at(x, y) as f64;
                    out.set(x, y, ((1.0 - wgt) * v + wgt * flat) as f32);
                }
            }
        }
    }
    if errors.noise > 0.0 {
        for v in &mut out.data {
            *v = (*v as f64 * (1.0 + errors.noise * normal(rng))) as f32;
        }
    }
    for v in &mut out.data {
        *v = v.max(1e-3 * median as f32);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn slanted(w: usize, h: usize) -> DepthMap {
        let mut d = DepthMap::new(w, h, 0.0);
        for y in 0..h {
            for x in 0..w {
                d.set(x, y, 500.0 + 2.0 * x as f32 + y as f32);
            }
        }
        d.set(0, 0, 0.0);
        d
    }

    /// 20×16: object 1 at depth 100 left of column 10, object 0 (the ground) at 200 right of it, in rows 1 … 8;
    /// objects 2 and 3 in rows 9 … 15 at 300 and 400 (columns < 10 and ≥ 10); row 0 sees nothing.
    fn two_planes() -> (DepthMap, ObjectMap) {
        let (w, h) = (20, 16);
        let (mut depth, mut objects) = (DepthMap::new(w, h, 0.0), ObjectMap::new(w, h, NO_OBJECT));
        for y in 1..h {
            for x in 0..w {
                let (d, o) = match (y >= 9, x < 10) {
                    (false, true) => (100.0, 1),
                    (false, false) => (200.0, 0),
                    (true, true) => (300.0, 2),
                    (true, false) => (400.0, 3),
                };
                depth.set(x, y, d);
                objects.set(x, y, o);
            }
        }
        (depth, objects)
    }

    #[test]
    fn a_local_field_has_zero_mean_in_log_depth_and_no_global_error() {
        let depth = slanted(80, 60);
        let a = 1.1f64.ln();
        let errors = PriorErrors { log_field: a, ..PriorErrors::exact() };
        let prior = make_prior(&depth, &errors, &mut ChaCha8Rng::seed_from_u64(5));
        let g: Vec<f64> = (1..depth.data.len()).map(|i| (prior.data[i] as f64 / depth.data[i] as f64).ln()).collect();
        let n = g.len() as f64;
        let mean = g.iter().sum::<f64>() / n;
        assert!(mean.abs() < 1e-6, "zero mean in log depth: {mean}");
        // A sine of amplitude A less its mean: within ±2A, spread A/√2 when the image holds about one period.
        let sd = (g.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
        assert!(g.iter().all(|v| v.abs() <= 2.0 * a + 1e-6));
        assert!((sd / (a / 2f64.sqrt()) - 1.0).abs() < 0.35, "{sd}");
        // Smooth: neighbours differ by at most the sine's slope, 2πA per image width.
        let slope = std::f64::consts::TAU * a / 80.0;
        for y in 1..60 {
            for x in 1..80 {
                let i = y * 80 + x - 1;
                assert!((g[i] - g[i - 1]).abs() <= slope + 1e-6, "{x},{y}");
            }
        }
        // With the family's 1 % noise: zero mean up to the noise.
        let noisy = PriorErrors { noise: 0.01, ..errors };
        let prior = make_prior(&depth, &noisy, &mut ChaCha8Rng::seed_from_u64(5));
        let mean = (1..depth.data.len()).map(|i| (prior.data[i] as f64 / depth.data[i] as f64).ln()).sum::<f64>() / n;
        assert!(mean.abs() < 4.0 * 0.01 / n.sqrt() + 1e-4, "{mean}");
    }

    #[test]
    fn edge_bleed_carries_the_foreground_k_pixels_into_the_background() {
        let (depth, objects) = two_planes();
        let errors = PriorErrors { edge_bleed_px: 3, ..PriorErrors::exact() };
        let prior = make_prior_with_objects(&depth, Some(&objects), &errors, &mut ChaCha8Rng::seed_from_u64(1));
        // Rows 1..=5: only the vertical edge at column 10 is within 3 px (the bottom objects start at row 9).
        for y in 1..=5 {
            for x in 0..20 {
                let expected = if x < 13 { 100.0 } else { 200.0 };
                assert_eq!(prior.at(x, y), expected, "{x},{y}");
            }
        }
        // Object 2 (300, bottom left) lies below the foreground: its rows 9 … 11 take 100 (within 3 px of row 8).
        assert_eq!(prior.at(0, 9), 100.0);
        assert_eq!(prior.at(0, 11), 100.0);
        assert_eq!(prior.at(0, 12), 300.0);
        // Row 6, column 15: 3 px above object 3 (farther) and 5 px right of the foreground: exact.
        assert_eq!(prior.at(15, 6), 200.0);
        // Object 3 (400) bleeds nothing into the nearer objects but takes the ground's 200 under its edge.
        assert_eq!(prior.at(15, 9), 200.0);
        assert_eq!(prior.at(15, 11), 200.0);
        assert_eq!(prior.at(15, 12), 400.0);
        // Object 2 (300) is nearer than object 3: it bleeds 3 px right across their edge at column 10.
        assert_eq!(prior.at(12, 14), 300.0);
        assert_eq!(prior.at(13, 14), 400.0);
        // Without the object map the bleeding is left out.
        let plain = make_prior(&depth, &errors, &mut ChaCha8Rng::seed_from_u64(1));
        assert_eq!(plain.at(11, 3), 200.0);
    }

    #[test]
    fn a_per_object_prior_is_exact_on_one_object_and_scaled_on_the_other() {
        let (depth, objects) = two_planes();
        let errors = PriorErrors { object_scale_error: 0.2, ..PriorErrors::exact() };
        let prior = make_prior_with_objects(&depth, Some(&objects), &errors, &mut ChaCha8Rng::seed_from_u64(1));
        for i in 20..depth.data.len() {
            let ratio = prior.data[i] / depth.data[i];
            let expected = if objects.data[i] % 2 == 1 { 1.2 } else { 1.0 };
            assert!((ratio - expected).abs() < 1e-6, "pixel {i}: object {} ratio {ratio}", objects.data[i]);
        }
        assert_eq!(prior.at(0, 3) / depth.at(0, 3), 1.2);
        assert_eq!(prior.at(15, 3), depth.at(15, 3));
    }

    #[test]
    fn global_scale_and_shift_alone_are_one_affine_map() {
        // prior = a₀·D + b₀·median(D), a₀ ∈ [0.9, 1.1], b₀ ∈ [−0.05, 0.05]: two pixels give a₀ and the shift,
        // every other pixel then follows exactly.
        let depth = slanted(40, 30);
        let errors = PriorErrors { global_scale: 0.1, global_shift: 0.05, ..PriorErrors::exact() };
        let (d1, d2) = (depth.data[1] as f64, depth.data[1199] as f64);
        for seed in 0..5 {
            let prior = make_prior(&depth, &errors, &mut ChaCha8Rng::seed_from_u64(seed));
            let (p1, p2) = (prior.data[1] as f64, prior.data[1199] as f64);
            let a = (p2 - p1) / (d2 - d1);
            let shift = p1 - a * d1;
            // The median depth lies between the map's 502 and 607.
            assert!((a - 1.0).abs() <= 0.1 && shift.abs() <= 0.05 * 607.0, "{a} {shift}");
            assert!((a - 1.0).abs() > 1e-4, "a global error is drawn");
            for i in 1..depth.data.len() {
                let expected = a * depth.data[i] as f64 + shift;
                assert!((prior.data[i] as f64 / expected - 1.0).abs() < 1e-5, "{i}");
            }
        }
    }

    #[test]
    fn an_object_map_changes_nothing_when_no_error_uses_it() {
        let (depth, objects) = two_planes();
        let with =
            make_prior_with_objects(&depth, Some(&objects), &PriorErrors::default(), &mut ChaCha8Rng::seed_from_u64(2));
        assert_eq!(with, make_prior(&depth, &PriorErrors::default(), &mut ChaCha8Rng::seed_from_u64(2)));
        assert!(!PriorErrors::default().uses_objects());
    }

    #[test]
    fn exact_errors_reproduce_the_depth_and_fill_the_background() {
        let depth = slanted(40, 30);
        let prior = make_prior(&depth, &PriorErrors::exact(), &mut ChaCha8Rng::seed_from_u64(0));
        for i in 1..depth.data.len() {
            assert!((prior.data[i] - depth.data[i]).abs() < 1e-3);
        }
        assert!(prior.data[0] > 600.0, "background gets a far value");
    }

    #[test]
    fn default_errors_stay_within_their_budget() {
        let depth = slanted(80, 60);
        let prior = make_prior(&depth, &PriorErrors::default(), &mut ChaCha8Rng::seed_from_u64(3));
        let rel: Vec<f64> = (1..depth.data.len()).map(|i| (prior.data[i] / depth.data[i]) as f64 - 1.0).collect();
        // Median relative error below the scale + shift budget, but not zero: the prior must be wrong.
        let mut abs: Vec<f64> = rel.iter().map(|r| r.abs()).collect();
        abs.sort_by(f64::total_cmp);
        let med = abs[abs.len() / 2];
        assert!(med > 1e-3 && med < 0.1 + 0.05 + 0.05 + 0.02 + 0.02, "{med}");
        // After the best affine fit (what the network's scale–shift alignment recovers) the residual is small
        // except in the structural-error blobs.
        let (n, sx, sy, sxx, sxy) = (1..depth.data.len()).fold((0.0, 0.0, 0.0, 0.0, 0.0), |acc, i| {
            let (x, y) = (prior.data[i] as f64, depth.data[i] as f64);
            (acc.0 + 1.0, acc.1 + x, acc.2 + y, acc.3 + x * x, acc.4 + x * y)
        });
        let s = (n * sxy - sx * sy) / (n * sxx - sx * sx);
        let t = (sy - s * sx) / n;
        let good = (1..depth.data.len())
            .filter(|&i| ((s * prior.data[i] as f64 + t) / depth.data[i] as f64 - 1.0).abs() < 0.03)
            .count();
        assert!(good as f64 / n > 0.8, "{}", good as f64 / n);
        // Reproducible from the seed.
        assert_eq!(prior, make_prior(&depth, &PriorErrors::default(), &mut ChaCha8Rng::seed_from_u64(3)));
    }
}
