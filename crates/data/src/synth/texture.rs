//! Procedural solid textures: a colour is a function of the 3D surface point, so every view sees the same
//! pattern on the same surface (photo-consistent by construction). Value-noise fBm from a feature size near the
//! pixel footprint up to ~30× it gives detail to match at every cascade stage.

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

/// Integer lattice hash → [0, 1).
fn hash(x: i64, y: i64, z: i64, seed: u32) -> f64 {
    let mut h = (x as u64).wrapping_mul(0x8DA6_B343)
        ^ (y as u64).wrapping_mul(0xD816_3841)
        ^ (z as u64).wrapping_mul(0xCB1A_B31F)
        ^ (seed as u64).wrapping_mul(0x1656_67B1);
    h ^= h >> 33;
    h = h.wrapping_mul(0xFF51_AFD7_ED55_8CCD);
    h ^= h >> 33;
    h = h.wrapping_mul(0xC4CE_B9FE_1A85_EC53);
    h ^= h >> 33;
    (h >> 11) as f64 / (1u64 << 53) as f64
}

fn smooth(t: f64) -> f64 {
    t * t * (3.0 - 2.0 * t)
}

/// Trilinear value noise in [0, 1] with smoothstep weights.
pub fn value_noise(p: [f64; 3], seed: u32) -> f64 {
    let i = p.map(f64::floor);
    let f = [smooth(p[0] - i[0]), smooth(p[1] - i[1]), smooth(p[2] - i[2])];
    let (x, y, z) = (i[0] as i64, i[1] as i64, i[2] as i64);
    let mut acc = 0.0;
    for dz in 0..2 {
        for dy in 0..2 {
            for dx in 0..2 {
                let w = (if dx == 1 { f[0] } else { 1.0 - f[0] })
                    * (if dy == 1 { f[1] } else { 1.0 - f[1] })
                    * (if dz == 1 { f[2] } else { 1.0 - f[2] });
                acc += w * hash(x + dx, y + dy, z + dz, seed);
            }
        }
    }
    acc
}

/// Fractal sum of `octaves` noise layers (each twice the frequency, half the amplitude), in [0, 1].
pub fn fbm(p: [f64; 3], octaves: usize, seed: u32) -> f64 {
    let (mut sum, mut amp, mut norm, mut freq) = (0.0, 1.0, 0.0, 1.0);
    for o in 0..octaves {
        sum += amp * value_noise([p[0] * freq, p[1] * freq, p[2] * freq], seed.wrapping_add(o as u32 * 7919));
        norm += amp;
        amp *= 0.5;
        freq *= 2.0;
    }
    sum / norm
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Pattern {
    /// Two colours blended by fBm.
    Noise,
    /// A 3D checkerboard whose squares are shaded by fine noise.
    Checker,
    /// Bands along one axis, warped by noise.
    Stripes,
    /// `colour_a` everywhere: no texture at all (the stress family `textureless`).
    Constant,
    /// A strict 3D checkerboard of period `coarse` along each world axis (squares of `coarse`/2, two colours, no
    /// noise and no speckle): albedo(p + coarse·eᵢ) = albedo(p) (the stress families `repetitive_texture` and
    /// `subpixel_texture`).
    Periodic,
}

/// A solid texture: albedo in [0.1, 0.9] per channel.
#[derive(Clone, Debug, PartialEq)]
pub struct Texture {
    pub pattern: Pattern,
    pub colour_a: [f32; 3],
    pub colour_b: [f32; 3],
    /// Size of the finest detail, in world units (about 1.5 pixels at the scene's typical depth).
    pub fine: f64,
    /// Size of the coarsest structure (checker squares, stripe period, noise blobs).
    pub coarse: f64,
    pub seed: u32,
}

impl Texture {
    pub fn albedo(&self, p: &Point3<f64>) -> [f32; 3] {
        let clamp = |c: [f32; 3]| c.map(|v| v.clamp(0.1, 0.9));
        match self.pattern {
            Pattern::Constant => return clamp(self.colour_a),
            Pattern::Periodic => {
                let h = self.coarse / 2.0;
                let parity = ((p.x / h).floor() + (p.y / h).floor() + (p.z / h).floor()).rem_euclid(2.0);
                return clamp(if parity < 0.5 { self.colour_a } else { self.colour_b });
            }
            _ => {}
        }
        let q = [p.x / self.coarse, p.y / self.coarse, p.z / self.coarse];
        let octaves = ((self.coarse / self.fine).log2().ceil() as usize).clamp(1, 8);
        let detail = fbm(q, octaves, self.seed);
        let t = match self.pattern {
            Pattern::Noise => detail,
            Pattern::Checker => {
                let parity = (q[0].floor() + q[1].floor() + q[2].floor()).rem_euclid(2.0);
                0.7 * parity + 0.3 * detail
            }
            Pattern::Stripes => {
                let s = (q[0] * 2.0 + 3.0 * (detail - 0.5)).sin() * 0.5 + 0.5;
                0.6 * s + 0.4 * detail
            }
            Pattern::Constant | Pattern::Periodic => 0.0,
        } as f32;
        // Fine speckle keeps every pixel distinctive even inside a checker square.
        let speckle =
            (value_noise([p.x / self.fine, p.y / self.fine, p.z / self.fine], self.seed ^ 0xABCD) as f32 - 0.5) * 0.25;
        std::array::from_fn(|c| ((1.0 - t) * self.colour_a[c] + t * self.colour_b[c] + speckle).clamp(0.1, 0.9))
    }
}

/// What a stress family does to every surface's texture, applied after the scene is drawn (so the scene's random
/// draws, objects and colours included, are those of the drawn textures).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum SurfaceTexture {
    /// The drawn textures (noise, checker or stripes with fine speckle).
    #[default]
    Drawn,
    /// One constant albedo per object (its drawn `colour_a`): nothing to match.
    Constant,
    /// A strict checkerboard ([`Pattern::Periodic`]) of `period_px` pixels per period at the rig's distance, in
    /// a dark and a light version of the object's drawn colours.
    Periodic {
        /// Period over the pixel footprint at the rig's distance.
        period_px: f64,
    },
}

impl SurfaceTexture {
    /// `texture` as this override makes it; `footprint` is one pixel's size in world units at the rig's distance.
    pub fn apply(self, texture: &Texture, footprint: f64) -> Texture {
        match self {
            Self::Drawn => texture.clone(),
            Self::Constant => Texture { pattern: Pattern::Constant, colour_b: texture.colour_a, ..texture.clone() },
            Self::Periodic { period_px } => Texture {
                pattern: Pattern::Periodic,
                // Dark in [0.23, 0.37], light in [0.645, 0.855]: contrast whatever the drawn colours.
                colour_a: texture.colour_a.map(|c| 0.2 + 0.2 * c),
                colour_b: texture.colour_b.map(|c| 0.6 + 0.3 * c),
                fine: period_px * footprint,
                coarse: period_px * footprint,
                seed: texture.seed,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn noise_is_bounded_continuous_and_seeded() {
        let mut prev = value_noise([0.0, 0.3, 0.7], 1);
        for i in 1..200 {
            let v = value_noise([i as f64 * 0.01, 0.3, 0.7], 1);
            assert!((0.0..=1.0).contains(&v));
            assert!((v - prev).abs() < 0.05, "continuous");
            prev = v;
        }
        assert_ne!(value_noise([0.5, 0.5, 0.5], 1), value_noise([0.5, 0.5, 0.5], 2));
        // Lattice points take the hash value exactly.
        assert_eq!(value_noise([3.0, 4.0, 5.0], 9), hash(3, 4, 5, 9));
    }

    #[test]
    fn a_constant_texture_has_zero_variance_and_a_periodic_one_repeats() {
        let drawn = Texture {
            pattern: Pattern::Noise,
            colour_a: [0.2, 0.4, 0.8],
            colour_b: [0.7, 0.6, 0.1],
            fine: 1.0,
            coarse: 16.0,
            seed: 3,
        };
        let point = |i: usize| Point3::new(i as f64 * 1.37, (i * i) as f64 * 0.11 % 97.0, i as f64 * -0.53);
        let flat = SurfaceTexture::Constant.apply(&drawn, 2.0);
        assert!((0..500).all(|i| flat.albedo(&point(i)) == [0.2, 0.4, 0.8]), "zero variance: colour_a everywhere");
        // A period of 3.5 pixels of 2 world units: 7 units; squares of 3.5.
        let checker = SurfaceTexture::Periodic { period_px: 3.5 }.apply(&drawn, 2.0);
        assert_eq!(checker.coarse, 7.0);
        let (dark, light) = ([0.24f32, 0.28, 0.36], [0.81f32, 0.78, 0.63]);
        for i in 0..500 {
            let p = point(i);
            let a = checker.albedo(&p);
            assert!(
                a.iter().zip(dark.iter().zip(&light)).all(|(v, (d, l))| (v - d).abs() < 1e-6 || (v - l).abs() < 1e-6)
            );
            for axis in [Vector3::x(), Vector3::y(), Vector3::z()] {
                assert_eq!(checker.albedo(&(p + axis * 7.0)), a, "albedo(p + period) = albedo(p)");
                assert_ne!(checker.albedo(&(p + axis * 3.5)), a, "half a period flips the square");
            }
        }
        assert_eq!(SurfaceTexture::Drawn.apply(&drawn, 2.0), drawn);
    }

    #[test]
    fn textures_have_contrast_at_the_fine_scale() {
        let tex = Texture {
            pattern: Pattern::Checker,
            colour_a: [0.2, 0.3, 0.6],
            colour_b: [0.8, 0.6, 0.2],
            fine: 1.0,
            coarse: 16.0,
            seed: 3,
        };
        // Neighbouring samples one fine step apart differ noticeably on average: something to match.
        let mut diff = 0.0;
        for i in 0..400 {
            let a = tex.albedo(&Point3::new(i as f64, 0.37 * i as f64, 0.0));
            let b = tex.albedo(&Point3::new(i as f64 + 1.0, 0.37 * i as f64, 0.0));
            diff += (0..3).map(|c| (a[c] - b[c]).abs()).sum::<f32>() / 3.0;
            assert!(a.iter().all(|v| (0.1..=0.9).contains(v)));
        }
        assert!(diff / 400.0 > 0.02, "{}", diff / 400.0);
    }
}
