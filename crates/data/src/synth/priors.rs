//! Monocular priors with controlled errors, standing in for a depth foundation model's output (paper §III) in the
//! `precomputed` prior source. Starting from the exact depth D:
//!
//! prior = (a(x) · D + b(x)) · (1 + σ·n(x)), then `blobs` structural errors,
//!
//! with a(x) = a₀ (1 + α·s₁(x)), b(x) = (b₀ + β·s₂(x)) · median(D) for smooth fields s₁, s₂ ∈ [−1, 1] (a few
//! cells across the image), white noise n, and blobs where the surface is flattened to a wrong depth (what
//! monocular models do to thin or ambiguous structures). Pixels without depth (background) get a far smooth
//! value, since monocular predictions are dense.

use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::texture::value_noise;
use crate::raster::DepthMap;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PriorErrors {
    /// a₀ drawn from [1 − g, 1 + g]: the prior's unknown global scale.
    pub global_scale: f64,
    /// b₀ drawn from [−g, g] (fraction of the median depth).
    pub global_shift: f64,
    /// α: amplitude of the smooth relative scale error.
    pub scale_field: f64,
    /// β: amplitude of the smooth shift error (fraction of the median depth).
    pub shift_field: f64,
    /// σ: relative per-pixel noise.
    pub noise: f64,
    /// Number of structural errors.
    pub blobs: usize,
    /// Relative depth offset of a flattened blob.
    pub blob_error: f64,
}

impl Default for PriorErrors {
    fn default() -> Self {
        Self {
            global_scale: 0.1,
            global_shift: 0.05,
            scale_field: 0.05,
            shift_field: 0.02,
            noise: 0.005,
            blobs: 3,
            blob_error: 0.08,
        }
    }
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
        }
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
    let mut out = DepthMap::new(w, h, 0.0);
    for y in 0..h {
        for x in 0..w {
            let d = depth.at(x, y) as f64;
            let d = if d.is_finite() && d > 0.0 { d } else { far * (1.0 + 0.03 * field(x, y, seed3)) };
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
