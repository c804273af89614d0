//! Pictures for TensorBoard: the reference image, depth maps on a shared Turbo scale (`common::colormap`), and
//! confidence maps.

use common::colormap::turbo_u8;

/// An 8-bit RGB picture, row-major, interleaved.
#[derive(Clone, Debug, PartialEq)]
pub struct Picture {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// `height × width × 3` bytes.
    pub rgb: Vec<u8>,
}

/// A planar `[3, H, W]` image in [0, 1] as a picture.
pub fn rgb_picture(chw: &[f32], height: usize, width: usize) -> Picture {
    let plane = height * width;
    assert_eq!(chw.len(), 3 * plane, "rgb_picture: {} values for 3×{height}×{width}", chw.len());
    let rgb = (0..plane)
        .flat_map(|i| (0..3).map(move |c| (chw[c * plane + i].clamp(0.0, 1.0) * 255.0).round() as u8))
        .collect();
    Picture { width: width as u32, height: height as u32, rgb }
}

/// A depth map coloured with Turbo over `[lo, hi]` (near = blue, far = red); pixels ≤ 0 or not finite are black,
/// so GT holes show as holes. Use one range for GT and predictions to make them comparable.
pub fn depth_picture(depth: &[f32], height: usize, width: usize, (lo, hi): (f32, f32)) -> Picture {
    assert_eq!(depth.len(), height * width, "depth_picture: {} values for {height}×{width}", depth.len());
    let span = (hi - lo).max(f32::EPSILON);
    let rgb = depth
        .iter()
        .flat_map(|&d| if d.is_finite() && d > 0.0 { turbo_u8((d - lo) / span) } else { [0, 0, 0] })
        .collect();
    Picture { width: width as u32, height: height as u32, rgb }
}

/// A map in [0, 1] (confidence) with Turbo.
pub fn unit_picture(values: &[f32], height: usize, width: usize) -> Picture {
    assert_eq!(values.len(), height * width);
    let rgb = values.iter().flat_map(|&v| turbo_u8(v)).collect();
    Picture { width: width as u32, height: height as u32, rgb }
}

/// The range of the valid (positive, finite) values; `None` without one.
pub fn valid_range(values: &[f32]) -> Option<(f32, f32)> {
    let (lo, hi) = values
        .iter()
        .filter(|v| v.is_finite() && **v > 0.0)
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
    (lo <= hi).then_some((lo, hi))
}

/// Nearest upsampling of a `h × w` map by an integer factor (to show 1/8 maps beside full-size ones).
pub fn upsample_nearest(values: &[f32], height: usize, width: usize, factor: usize) -> Vec<f32> {
    let (oh, ow) = (height * factor, width * factor);
    (0..oh * ow).map(|i| values[(i / ow / factor) * width + (i % ow) / factor]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rgb_planes_interleave() {
        // 1×2 image: pixel 0 red, pixel 1 (0.5, 0, 1).
        let p = rgb_picture(&[1.0, 0.5, 0.0, 0.0, 0.0, 1.0], 1, 2);
        assert_eq!(p.rgb, vec![255, 0, 0, 128, 0, 255]);
    }

    #[test]
    fn depth_colours_share_the_range_and_holes_are_black() {
        let p = depth_picture(&[10.0, 0.0, 20.0, f32::NAN], 2, 2, (10.0, 20.0));
        assert_eq!(&p.rgb[0..3], &turbo_u8(0.0));
        assert_eq!(&p.rgb[3..6], &[0, 0, 0]);
        assert_eq!(&p.rgb[6..9], &turbo_u8(1.0));
        assert_eq!(&p.rgb[9..12], &[0, 0, 0]);
        assert_eq!(valid_range(&[0.0, 5.0, 3.0, f32::INFINITY]), Some((3.0, 5.0)));
        assert_eq!(valid_range(&[0.0]), None);
    }

    #[test]
    fn nearest_upsampling_repeats_pixels() {
        assert_eq!(upsample_nearest(&[1.0, 2.0], 1, 2, 2), vec![1.0, 1.0, 2.0, 2.0, 1.0, 1.0, 2.0, 2.0]);
    }
}
