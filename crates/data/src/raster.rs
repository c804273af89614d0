//! Host-side rasters (planar images, depth maps, masks) and the pixel-grid maps that resize and crop them in
//! the MVSNet convention (DESIGN.md "Conventions"): resizing by s sends pixel u to s·u (no half-pixel shift),
//! cropping at x0 sends u to u − x0. The same [`PixelMap`] updates the camera, so image content and projection
//! stay together.

use geometry::Camera;

use crate::error::{DataError, OptionsError};

/// A planar float image `[C, H, W]`.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageF32 {
    /// C (3 for RGB).
    pub channels: usize,
    /// H, in pixels.
    pub height: usize,
    /// W, in pixels.
    pub width: usize,
    /// `channels · height · width` values, channel-major, rows top to bottom.
    pub data: Vec<f32>,
}

impl ImageF32 {
    /// A `[channels, height, width]` image with every value `fill`.
    pub fn new(channels: usize, height: usize, width: usize, fill: f32) -> Self {
        Self { channels, height, width, data: vec![fill; channels * height * width] }
    }

    /// The value of channel `c` at pixel (x, y).
    #[inline]
    pub fn at(&self, c: usize, y: usize, x: usize) -> f32 {
        self.data[(c * self.height + y) * self.width + x]
    }

    /// Sets channel `c` at pixel (x, y) to `v`.
    #[inline]
    pub fn set(&mut self, c: usize, y: usize, x: usize, v: f32) {
        self.data[(c * self.height + y) * self.width + x] = v;
    }

    /// One channel as a `[H, W]` slice.
    pub fn plane(&self, c: usize) -> &[f32] {
        let n = self.height * self.width;
        &self.data[c * n..(c + 1) * n]
    }

    /// Bilinear sample of channel `c` at continuous pixel (x, y), clamped to the border.
    pub fn bilinear(&self, c: usize, x: f64, y: f64) -> f32 {
        bilinear_clamped(self.plane(c), self.width, self.height, x, y)
    }
}

/// A single-channel `[H, W]` raster: depth (dataset units, 0 = invalid), mask, prior.
#[derive(Clone, Debug, PartialEq)]
pub struct Map<T> {
    /// H, in pixels.
    pub height: usize,
    /// W, in pixels.
    pub width: usize,
    /// Row-major, rows top to bottom.
    pub data: Vec<T>,
}

/// Depth in dataset units; 0 (or any non-positive value) marks a pixel without ground truth.
pub type DepthMap = Map<f32>;
/// Validity of a depth map's pixels.
pub type MaskMap = Map<bool>;

impl<T: Copy> Map<T> {
    /// A `width`×`height` map with every pixel `fill` (note the order: W first, unlike [`ImageF32::new`]).
    pub fn new(width: usize, height: usize, fill: T) -> Self {
        Self { height, width, data: vec![fill; width * height] }
    }

    /// The value at pixel (x, y).
    #[inline]
    pub fn at(&self, x: usize, y: usize) -> T {
        self.data[y * self.width + x]
    }

    /// Sets pixel (x, y) to `v`.
    #[inline]
    pub fn set(&mut self, x: usize, y: usize, v: T) {
        self.data[y * self.width + x] = v;
    }

    /// Nearest down-sampling by an integer factor: output pixel x takes input pixel f·x (cv2 INTER_NEAREST
    /// to (W/f, H/f) when f divides W and H; the MVSNet family's per-stage ground truth).
    pub fn downsample_nearest(&self, factor: usize) -> Self {
        let (w, h) = (self.width / factor, self.height / factor);
        let mut data = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                data.push(self.at(x * factor, y * factor));
            }
        }
        Self { height: h, width: w, data }
    }

    /// The `w`×`h` window whose top-left pixel is (x0, y0); the caller guarantees it lies inside.
    pub fn crop(&self, x0: usize, y0: usize, w: usize, h: usize) -> Self {
        let mut data = Vec::with_capacity(w * h);
        for y in y0..y0 + h {
            data.extend_from_slice(&self.data[y * self.width + x0..y * self.width + x0 + w]);
        }
        Self { height: h, width: w, data }
    }

    /// The same grid with `f` applied to every value.
    pub fn map<U>(&self, f: impl Fn(T) -> U) -> Map<U> {
        Map { height: self.height, width: self.width, data: self.data.iter().map(|&v| f(v)).collect() }
    }
}

impl DepthMap {
    /// Valid where the depth is finite and positive.
    pub fn valid_mask(&self) -> MaskMap {
        self.map(|d| d.is_finite() && d > 0.0)
    }

    /// Bilinear sample at continuous pixel (x, y), clamped to the border.
    pub fn bilinear(&self, x: f64, y: f64) -> f32 {
        bilinear_clamped(&self.data, self.width, self.height, x, y)
    }
}

fn bilinear_clamped(plane: &[f32], w: usize, h: usize, x: f64, y: f64) -> f32 {
    let x = x.clamp(0.0, (w - 1) as f64);
    let y = y.clamp(0.0, (h - 1) as f64);
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
    let top = plane[y0 * w + x0] * (1.0 - fx) + plane[y0 * w + x1] * fx;
    let bottom = plane[y1 * w + x0] * (1.0 - fx) + plane[y1 * w + x1] * fx;
    top * (1.0 - fy) + bottom * fy
}

/// Bilinear taps (i0, i1, fraction) of each output coordinate along one axis of the map u_out = s·u_in − o:
/// one tap at (u + o)/s, or n = ⌈1/s⌉ taps spread over the footprint when shrinking; clamped to [0, len − 1].
fn taps(s: f64, o: f64, out_len: usize, in_len: usize) -> Vec<Vec<(usize, usize, f32)>> {
    let f = 1.0 / s;
    let n = f.ceil().max(1.0) as usize;
    let last = (in_len - 1) as f64;
    (0..out_len)
        .map(|u| {
            let centre = (u as f64 + o) / s;
            (0..n)
                .map(|i| {
                    let p = if n == 1 { centre } else { centre + ((i as f64 + 0.5) / n as f64 - 0.5) * f };
                    let p = p.clamp(0.0, last);
                    let i0 = p.floor() as usize;
                    (i0, (i0 + 1).min(in_len - 1), (p - i0 as f64) as f32)
                })
                .collect()
        })
        .collect()
}

/// A per-axis affine map of pixel coordinates, u_out = sx·u_in − ox (resize by sx, then crop at ox).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PixelMap {
    /// Horizontal scale.
    pub sx: f64,
    /// Vertical scale.
    pub sy: f64,
    /// Horizontal offset subtracted after scaling (the crop's left column), in output pixels.
    pub ox: f64,
    /// Vertical offset subtracted after scaling (the crop's top row), in output pixels.
    pub oy: f64,
}

impl PixelMap {
    /// The map that changes nothing.
    pub const IDENTITY: Self = Self { sx: 1.0, sy: 1.0, ox: 0.0, oy: 0.0 };

    /// A resize by `sx` horizontally and `sy` vertically.
    pub fn resize(sx: f64, sy: f64) -> Self {
        Self { sx, sy, ox: 0.0, oy: 0.0 }
    }

    /// A crop whose top-left pixel is (x0, y0).
    pub fn crop(x0: f64, y0: f64) -> Self {
        Self { sx: 1.0, sy: 1.0, ox: x0, oy: y0 }
    }

    /// `self` followed by `next`.
    pub fn then(self, next: PixelMap) -> Self {
        Self {
            sx: next.sx * self.sx,
            sy: next.sy * self.sy,
            ox: next.sx * self.ox + next.ox,
            oy: next.sy * self.oy + next.oy,
        }
    }

    /// Output pixel → input pixel.
    pub fn to_input(&self, u: f64, v: f64) -> (f64, f64) {
        ((u + self.ox) / self.sx, (v + self.oy) / self.sy)
    }

    /// Input pixel → output pixel.
    pub fn to_output(&self, u: f64, v: f64) -> (f64, f64) {
        (self.sx * u - self.ox, self.sy * v - self.oy)
    }

    /// The camera of the mapped image (first two rows of K scaled, then the offset subtracted from cx, cy).
    pub fn camera(&self, cam: &Camera) -> Camera {
        cam.scaled(self.sx, self.sy).cropped(self.ox, self.oy)
    }

    /// Resamples an image onto the `w`×`h` output grid: bilinear, averaged over the pixel footprint when the map
    /// shrinks the image (so down-sizing does not alias), border-clamped. The map is separable, so the taps are
    /// tabulated once per column and per row.
    pub fn warp_image(&self, img: &ImageF32, w: usize, h: usize) -> ImageF32 {
        let xs = taps(self.sx, self.ox, w, img.width);
        let ys = taps(self.sy, self.oy, h, img.height);
        let (iw, n) = (img.width, img.height * img.width);
        let mut out = ImageF32::new(img.channels, h, w, 0.0);
        for c in 0..img.channels {
            let plane = &img.data[c * n..(c + 1) * n];
            let out_plane = &mut out.data[c * w * h..(c + 1) * w * h];
            for (y, ty) in ys.iter().enumerate() {
                for (x, tx) in xs.iter().enumerate() {
                    let mut acc = 0.0f32;
                    for &(y0, y1, fy) in ty {
                        let (r0, r1) = (&plane[y0 * iw..(y0 + 1) * iw], &plane[y1 * iw..(y1 + 1) * iw]);
                        for &(x0, x1, fx) in tx {
                            let top = r0[x0] + (r0[x1] - r0[x0]) * fx;
                            let bottom = r1[x0] + (r1[x1] - r1[x0]) * fx;
                            acc += top + (bottom - top) * fy;
                        }
                    }
                    out_plane[y * w + x] = acc / (tx.len() * ty.len()) as f32;
                }
            }
        }
        out
    }

    /// Resamples a map by nearest neighbour onto the `w`×`h` grid; pixels mapping outside get `outside`.
    pub fn warp_nearest<T: Copy>(&self, map: &Map<T>, w: usize, h: usize, outside: T) -> Map<T> {
        let mut out = Map::new(w, h, outside);
        for y in 0..h {
            for x in 0..w {
                let (u, v) = self.to_input(x as f64, y as f64);
                let (xi, yi) = (u.round(), v.round());
                if xi >= 0.0 && yi >= 0.0 && (xi as usize) < map.width && (yi as usize) < map.height {
                    out.set(x, y, map.at(xi as usize, yi as usize));
                }
            }
        }
        out
    }
}

/// ImageNet mean (RGB), subtracted in the normalisation of every image reaching the model.
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet standard deviation (RGB), divided by after the mean is subtracted.
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// `[3, H, W]` in [0, 1] → ImageNet-normalised.
pub fn normalise_imagenet(img: &ImageF32) -> ImageF32 {
    let mut out = img.clone();
    let n = img.height * img.width;
    for c in 0..img.channels.min(3) {
        for v in &mut out.data[c * n..(c + 1) * n] {
            *v = (*v - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
        }
    }
    out
}

/// `HxW` (also `HXW`, `H×W`) → [H, W], both positive: the text form of sizes on the command lines.
pub fn parse_hw(s: &str) -> Result<[usize; 2], DataError> {
    let (h, w) = s.split_once(['x', 'X', '×']).ok_or_else(|| OptionsError::NotHxW { text: s.into() })?;
    let num = |v: &str| {
        v.trim()
            .parse::<usize>()
            .ok()
            .filter(|&n| n > 0)
            .ok_or_else(|| DataError::from(OptionsError::NotPositive { text: s.into(), part: v.into() }))
    };
    Ok([num(h)?, num(w)?])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_and_bad_sizes_explain() {
        assert_eq!(parse_hw("128x160").unwrap(), [128, 160]);
        assert_eq!(parse_hw("64×80").unwrap(), [64, 80]);
        assert_eq!(parse_hw(" 8X16 ").unwrap(), [8, 16]);
        assert!(parse_hw("128").unwrap_err().to_string().contains("is not HxW"));
        assert!(parse_hw("ax8").unwrap_err().to_string().contains("\"a\" is not a positive"));
        assert!(parse_hw("0x8").unwrap_err().to_string().contains("\"0\""));
    }
    use approx::assert_relative_eq;
    use nalgebra::{Matrix3, Matrix4};

    fn ramp(w: usize, h: usize) -> ImageF32 {
        let mut img = ImageF32::new(1, h, w, 0.0);
        for y in 0..h {
            for x in 0..w {
                img.set(0, y, x, (x + 100 * y) as f32);
            }
        }
        img
    }

    #[test]
    fn nearest_downsampling_takes_every_fth_pixel() {
        let mut m = Map::new(8, 4, 0.0f32);
        for y in 0..4 {
            for x in 0..8 {
                m.set(x, y, (10 * y + x) as f32);
            }
        }
        let d = m.downsample_nearest(2);
        assert_eq!((d.width, d.height), (4, 2));
        assert_eq!(d.data, vec![0.0, 2.0, 4.0, 6.0, 20.0, 22.0, 24.0, 26.0]);
    }

    #[test]
    fn crop_takes_the_window() {
        let m = Map { width: 3, height: 3, data: (0..9).collect::<Vec<i32>>() };
        assert_eq!(m.crop(1, 1, 2, 2).data, vec![4, 5, 7, 8]);
    }

    #[test]
    fn composed_maps_agree_with_applying_both() {
        let a = PixelMap::resize(0.5, 0.25);
        let b = PixelMap::crop(3.0, 7.0);
        let c = PixelMap::resize(1.5, 1.5);
        let ab_c = a.then(b).then(c);
        let (u, v) = (123.0, 45.0);
        let (u1, v1) = a.to_output(u, v);
        let (u2, v2) = b.to_output(u1, v1);
        let (u3, v3) = c.to_output(u2, v2);
        let (w, z) = ab_c.to_output(u, v);
        assert_relative_eq!(w, u3, epsilon = 1e-12);
        assert_relative_eq!(z, v3, epsilon = 1e-12);
        let (bu, bv) = ab_c.to_input(w, z);
        assert_relative_eq!(bu, u, epsilon = 1e-9);
        assert_relative_eq!(bv, v, epsilon = 1e-9);
    }

    #[test]
    fn warped_image_keeps_content_at_the_mapped_pixel() {
        // A linear ramp is reproduced exactly by bilinear sampling: out(x) = in((x + ox)/sx).
        let img = ramp(40, 30);
        let pm = PixelMap::resize(1.5, 1.5).then(PixelMap::crop(4.0, 6.0));
        let out = pm.warp_image(&img, 20, 16);
        for (x, y) in [(0usize, 0usize), (7, 3), (19, 15)] {
            let (u, v) = pm.to_input(x as f64, y as f64);
            assert_relative_eq!(out.at(0, y, x), (u + 100.0 * v) as f32, epsilon = 1e-3);
        }
    }

    #[test]
    fn shrinking_averages_the_footprint() {
        // A 2-pixel checker averages to its mean when halved (footprint 2×2 around pixel 2x).
        let mut img = ImageF32::new(1, 8, 8, 0.0);
        for y in 0..8 {
            for x in 0..8 {
                img.set(0, y, x, ((x + y) % 2) as f32);
            }
        }
        let out = PixelMap::resize(0.5, 0.5).warp_image(&img, 4, 4);
        for y in 1..4 {
            for x in 1..4 {
                assert_relative_eq!(out.at(0, y, x), 0.5, epsilon = 1e-6);
            }
        }
    }

    #[test]
    fn nearest_warp_marks_outside_pixels() {
        let m = Map::new(4, 4, 1.0f32);
        let out = PixelMap::crop(2.0, 0.0).warp_nearest(&m, 4, 4, 0.0);
        assert_eq!(out.at(1, 0), 1.0);
        assert_eq!(out.at(2, 0), 0.0);
    }

    #[test]
    fn camera_follows_the_map() {
        let k = Matrix3::new(100.0, 0.0, 50.0, 0.0, 110.0, 40.0, 0.0, 0.0, 1.0);
        let cam = Camera::new(k, Matrix4::identity()).unwrap();
        let pm = PixelMap::resize(0.5, 0.5).then(PixelMap::crop(5.0, 2.0));
        let p = cam.unproject(30.0, 20.0, 3.0);
        let (uv, _) = pm.camera(&cam).project(&p).unwrap();
        let (u, v) = pm.to_output(30.0, 20.0);
        assert_relative_eq!(uv.x, u, epsilon = 1e-9);
        assert_relative_eq!(uv.y, v, epsilon = 1e-9);
    }

    #[test]
    fn imagenet_normalisation() {
        let img = ImageF32::new(3, 1, 1, 0.485);
        let n = normalise_imagenet(&img);
        assert_relative_eq!(n.data[0], 0.0);
        assert_relative_eq!(n.data[1], (0.485 - 0.456) / 0.224, epsilon = 1e-6);
    }
}
