//! Pre-processing for the DFM (paper §III): the official `infer_image` path (cv2 bicubic resize to a multiple of
//! 14 with the short side ≥ 518, ImageNet normalisation, predict, bilinear resize back) and the M2Depth path
//! (⌊H/14⌋·14 × ⌊W/14⌋·14, bilinear, align_corners = true, as MonoMVSNet).

use burn::tensor::{Device, Tensor, TensorData};

use super::depth_anything::DepthAnything;
use super::error::DfmError;
use kernels::resize::bilinear_resize;

/// ImageNet channel means (RGB).
pub const IMAGENET_MEAN: [f64; 3] = [0.485, 0.456, 0.406];
/// ImageNet channel standard deviations (RGB).
pub const IMAGENET_STD: [f64; 3] = [0.229, 0.224, 0.225];

/// The official input size for an h×w image: the official `Resize(input_size, input_size,
/// keep_aspect_ratio=True, ensure_multiple_of=14, resize_method="lower_bound").get_size`, returned as (h', w').
///
/// One scale s = max(input/h, input/w) for both sides; each side is s·side rounded (half to even, as
/// `np.round`) to a multiple of 14, or rounded up when that falls below `input_size`.
pub fn official_input_size(height: usize, width: usize, input_size: usize, multiple: usize) -> (usize, usize) {
    let scale = (input_size as f64 / height as f64).max(input_size as f64 / width as f64);
    let constrain = |x: f64| {
        let m = multiple as f64;
        let y = (x / m).round_ties_even() * m;
        if y < input_size as f64 { (x / m).ceil() * m } else { y }
    };
    (constrain(scale * height as f64) as usize, constrain(scale * width as f64) as usize)
}

/// OpenCV's `interpolateCubic` (A = −0.75), in f32 as OpenCV computes it.
fn cv_cubic_coeffs(x: f32) -> [f32; 4] {
    const A: f32 = -0.75;
    let c0 = ((A * (x + 1.0) - 5.0 * A) * (x + 1.0) + 8.0 * A) * (x + 1.0) - 4.0 * A;
    let c1 = ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0;
    let c2 = ((A + 2.0) * (1.0 - x) - (A + 3.0)) * (1.0 - x) * (1.0 - x) + 1.0;
    [c0, c1, c2, 1.0 - c0 - c1 - c2]
}

/// Source index and the four tap weights per output position, as OpenCV's `resize` builds them: scale =
/// 1/(out/in) in f64, f = (float)((d + ½)·scale − ½), s = ⌊f⌋, weights of f − s.
fn cv_taps(input: usize, output: usize) -> Vec<(i64, [f32; 4])> {
    let scale = 1.0 / (output as f64 / input as f64);
    (0..output)
        .map(|d| {
            let f = ((d as f64 + 0.5) * scale - 0.5) as f32;
            let s = f.floor();
            (s as i64, cv_cubic_coeffs(f - s))
        })
        .collect()
}

/// `cv2.resize(src, (out_w, out_h), interpolation=cv2.INTER_CUBIC)` on an f64 image with `c` interleaved
/// channels (`src` is `[h, w, c]` row-major): separable, horizontal pass first, f32 weights, f64 sums, taps
/// clamped to the border (OpenCV's replicate), no antialiasing when shrinking.
pub fn resize_cubic_cv2(src: &[f64], h: usize, w: usize, c: usize, out_h: usize, out_w: usize) -> Vec<f64> {
    assert_eq!(src.len(), h * w * c, "resize_cubic_cv2: buffer of {} values for {h}×{w}×{c}", src.len());
    if (h, w) == (out_h, out_w) {
        return src.to_vec();
    }
    let clamp = |i: i64, n: usize| i.clamp(0, n as i64 - 1) as usize;
    let xt = cv_taps(w, out_w);
    let yt = cv_taps(h, out_h);
    // Horizontal pass over every source row: [h, out_w, c].
    let mut rows = vec![0f64; h * out_w * c];
    for y in 0..h {
        let s = &src[y * w * c..(y + 1) * w * c];
        for (dx, (sx, a)) in xt.iter().enumerate() {
            for k in 0..c {
                let mut v = 0f64;
                for (j, aj) in a.iter().enumerate() {
                    v += s[clamp(sx + j as i64 - 1, w) * c + k] * *aj as f64;
                }
                rows[(y * out_w + dx) * c + k] = v;
            }
        }
    }
    // Vertical pass.
    let mut dst = vec![0f64; out_h * out_w * c];
    for (dy, (sy, b)) in yt.iter().enumerate() {
        let r: [usize; 4] = std::array::from_fn(|j| clamp(sy + j as i64 - 1, h));
        for x in 0..out_w * c {
            dst[dy * out_w * c + x] = rows[r[0] * out_w * c + x] * b[0] as f64
                + rows[r[1] * out_w * c + x] * b[1] as f64
                + rows[r[2] * out_w * c + x] * b[2] as f64
                + rows[r[3] * out_w * c + x] * b[3] as f64;
        }
    }
    dst
}

/// The official `image2tensor`: RGB bytes `[h, w, 3]` (row-major, interleaved) → `[1, 3, h', w']` f32,
/// resized with `official_input_size` by cv2 INTER_CUBIC in f64, then ImageNet-normalised.
pub fn official_input(
    rgb: &[u8],
    height: usize,
    width: usize,
    input_size: usize,
    device: &Device,
) -> Result<Tensor<4>, DfmError> {
    if height == 0 || width == 0 || rgb.len() != height * width * 3 {
        return Err(DfmError::InputSize {
            field: "image",
            height,
            width,
            reason: "empty image, or the pixel buffer does not hold height·width RGB pixels",
        });
    }
    let (oh, ow) = official_input_size(height, width, input_size, 14);
    let src: Vec<f64> = rgb.iter().map(|&v| v as f64 / 255.0).collect();
    let resized = resize_cubic_cv2(&src, height, width, 3, oh, ow);
    let mut planar = vec![0f32; 3 * oh * ow];
    for (i, px) in resized.chunks_exact(3).enumerate() {
        for ch in 0..3 {
            planar[ch * oh * ow + i] = ((px[ch] - IMAGENET_MEAN[ch]) / IMAGENET_STD[ch]) as f32;
        }
    }
    Ok(Tensor::from_data(TensorData::new(planar, [1, 3, oh, ow]), device))
}

/// The official `infer_image`: relative inverse depth at the image's own size, `[h, w]`.
/// `rgb` as for `official_input`; `input_size` is 518 in the official code.
pub fn infer_image(
    model: &DepthAnything,
    rgb: &[u8],
    height: usize,
    width: usize,
    input_size: usize,
) -> Result<Tensor<2>, DfmError> {
    let device = model.pretrained.pos_embed.val().device();
    let input = official_input(rgb, height, width, input_size, &device)?;
    let depth = model.forward(input); // [1, 1, h', w']
    Ok(bilinear_resize(depth, height, width, true).reshape([height, width]))
}

/// The M2Depth input of the DFM (our choice, as MonoMVSNet): the ImageNet-normalised reference image
/// resized to ⌊H/14⌋·14 × ⌊W/14⌋·14, bilinear with align_corners = true. `[B, 3, H, W] -> [B, 3, 14⌊H/14⌋, 14⌊W/14⌋]`.
/// (Resizing after normalising equals normalising after resizing: bilinear weights sum to one.)
pub fn resize_for_dfm(images: Tensor<4>) -> Result<Tensor<4>, DfmError> {
    let [_, _, h, w] = images.dims();
    if h < 14 || w < 14 {
        return Err(DfmError::InputSize {
            field: "reference image",
            height: h,
            width: w,
            reason: "the DFM needs at least one 14×14 patch",
        });
    }
    Ok(bilinear_resize(images, h / 14 * 14, w / 14 * 14, true))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn official_sizes_match_the_python_rule() {
        // Values from depth_anything_v2.util.transform.Resize.get_size (lower_bound, multiple 14, 518).
        assert_eq!(official_input_size(518, 518, 518, 14), (518, 518));
        // 480×640: s = 518/480; 640·s = 690.67 → round(49.33)·14 = 686; height 518.
        assert_eq!(official_input_size(480, 640, 518, 14), (518, 686));
        // 40×57: s = 12.95; 57·s = 738.15 → 53·14 = 742.
        assert_eq!(official_input_size(40, 57, 518, 14), (518, 742));
        // Portrait: 1000×520 → s = 518/520, 996.15 → 71·14.
        assert_eq!(official_input_size(1000, 520, 518, 14), (994, 518));
        // Half to even: 525/14 = 37.5 rounds to 38 → 532 (np.round), not 37.
        assert_eq!(official_input_size(518, 525, 518, 14), (518, 532));
        assert_eq!(official_input_size(333, 1000, 518, 14), (518, 1554));
        assert_eq!(official_input_size(392, 518, 518, 14), (518, 686));
    }

    #[test]
    fn cubic_kernel_is_a_partition_of_unity_and_matches_opencv_at_half() {
        for t in [0.0f32, 0.1, 0.5, 0.77, 0.999] {
            let c = cv_cubic_coeffs(t);
            assert!((c.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        }
        // t = ½ with A = −0.75: (−0.09375, 0.59375, 0.59375, −0.09375).
        let c = cv_cubic_coeffs(0.5);
        for (a, b) in c.iter().zip([-0.09375f32, 0.59375, 0.59375, -0.09375]) {
            assert!((a - b).abs() < 1e-7);
        }
    }

    #[test]
    fn cubic_resize_of_a_ramp_matches_the_hand_computed_taps() {
        // 8 → 16 and 6 → 12: output 8 samples source (8.5)·0.5 − 0.5 = 3.75 on both axes, taps 2..5 with
        // t = 0.75: weights (−0.03515625, 0.26171875, 0.87890625, −0.10546875). With A = −0.75 the kernel does
        // not reproduce linear functions exactly: its first moment is 0.703125, not 0.75, so the ramp
        // 2x + 3y gives 5·(3 + 0.703125) = 18.515625 (cv2 does the same).
        let (h, w) = (6, 8);
        let ramp: Vec<f64> = (0..h).flat_map(|y| (0..w).map(move |x| 2.0 * x as f64 + 3.0 * y as f64)).collect();
        let out = resize_cubic_cv2(&ramp, h, w, 1, 12, 16);
        assert!((out[8 * 16 + 8] - 18.515625).abs() < 1e-9, "{}", out[8 * 16 + 8]);
        let c = cv_cubic_coeffs(0.75);
        for (a, b) in c.iter().zip([-0.03515625f32, 0.26171875, 0.87890625, -0.10546875]) {
            assert!((a - b).abs() < 1e-7);
        }
        // Constants are reproduced everywhere, borders included (the weights sum to one).
        let ones = vec![1.0; 5 * 7 * 3];
        for v in resize_cubic_cv2(&ones, 5, 7, 3, 9, 4) {
            assert!((v - 1.0).abs() < 1e-6);
        }
    }

    #[test]
    fn m2depth_path_floors_to_multiples_of_14() {
        for device in crate::dfm::test_devices() {
            let x = Tensor::<4>::ones([1, 3, 128, 192], &device);
            assert_eq!(resize_for_dfm(x).unwrap().dims(), [1, 3, 126, 182]);
            let tiny = Tensor::<4>::ones([1, 3, 13, 64], &device);
            assert!(matches!(resize_for_dfm(tiny), Err(DfmError::InputSize { .. })));
        }
    }
}
