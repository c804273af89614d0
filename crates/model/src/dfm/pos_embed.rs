//! Position-embedding interpolation of DINOv2 (paper §III), with PyTorch's bicubic semantics.
//!
//! The official `interpolate_pos_encoding` resizes the stored g×g grid with
//! `F.interpolate(scale_factor=((gh + 0.1)/g, (gw + 0.1)/g), mode="bicubic")` (align_corners=False, no antialias).
//! Because a scale factor is given, PyTorch maps output i to the source coordinate (i + ½)·(1/s) − ½ with s that
//! factor (not g/gh), so the 0.1 offset shifts every sample slightly: matching it is what output parity needs.
//! The bicubic kernel (A = −0.75, indices clamped at the border) is separable, so the resize is two matrix
//! products `A_h · P · A_wᵀ` with host-built weights, like `kernels::resize`, and it differentiates on every backend.

use burn::tensor::{Device, Tensor, TensorData};

/// PyTorch's `cubic_convolution1`: the kernel for |x| ≤ 1.
fn cubic1(x: f32, a: f32) -> f32 {
    ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0
}

/// PyTorch's `cubic_convolution2`: the kernel for 1 < |x| < 2.
fn cubic2(x: f32, a: f32) -> f32 {
    ((a * x - 5.0 * a) * x + 8.0 * a) * x - 4.0 * a
}

/// The 1-D bicubic interpolation matrix `[output, input]` of PyTorch's `upsample_bicubic2d` on CPU with
/// align_corners = false and an explicit `scale_factor` (output = ⌊input·scale_factor⌋ is the caller's choice).
///
/// Arithmetic in f32 as PyTorch's float kernel: scale = (float)(1/scale_factor), source = scale·(i + ½) − ½,
/// index = ⌊source⌋ (at most input − 1), t = source − index clamped to [0, 1], taps at index − 1 … index + 2
/// clamped into the grid (their weights add up where they coincide).
pub fn bicubic_weights(input: usize, output: usize, scale_factor: f64) -> Vec<f32> {
    const A: f32 = -0.75;
    let scale = (1.0 / scale_factor) as f32;
    let mut w = vec![0f32; output * input];
    for i in 0..output {
        let src = scale * (i as f32 + 0.5) - 0.5;
        let index = (src.floor() as i64).min(input as i64 - 1);
        let t = (src - index as f32).clamp(0.0, 1.0);
        let coeffs = [cubic2(t + 1.0, A), cubic1(t, A), cubic1(1.0 - t, A), cubic2(2.0 - t, A)];
        for (j, c) in coeffs.iter().enumerate() {
            let tap = (index - 1 + j as i64).clamp(0, input as i64 - 1) as usize;
            w[i * input + tap] += c;
        }
    }
    w
}

fn matrix(input: usize, output: usize, scale_factor: f64, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(bicubic_weights(input, output, scale_factor), [output, input]), device)
}

/// The position embedding for an input of h×w pixels, as DINOv2's `interpolate_pos_encoding`.
///
/// `pos_embed [1, 1 + g², D]` (cls first, then the g×g grid row-major) `-> [1, 1 + gh·gw, D]` with
/// gh = h/p, gw = w/p. Like the official code, it is returned unchanged when the token count already matches
/// and the input is square (518×518 for ViT-S/14).
pub fn interpolate_pos_embed(pos_embed: Tensor<3>, g: usize, h: usize, w: usize, p: usize, offset: f64) -> Tensor<3> {
    let (gh, gw) = (h / p, w / p);
    if gh * gw == g * g && h == w {
        return pos_embed;
    }
    let [_, _, d] = pos_embed.dims();
    let device = pos_embed.device();
    let cls = pos_embed.clone().slice([0..1, 0..1, 0..d]);
    // [1, g², D] -> [1, D, g, g]
    let grid = pos_embed.slice([0..1, 1..1 + g * g, 0..d]).reshape([1, g, g, d]).permute([0, 3, 1, 2]);
    // sqrt(N) = g exactly; output size ⌊g·(gh + 0.1)/g⌋ = gh.
    let a_h = matrix(g, gh, (gh as f64 + offset) / g as f64, &device).unsqueeze::<4>();
    let a_w_t = matrix(g, gw, (gw as f64 + offset) / g as f64, &device).transpose().unsqueeze::<4>();
    let resized = a_h.matmul(grid.matmul(a_w_t)); // [1, D, gh, gw]
    let patches = resized.permute([0, 2, 3, 1]).reshape([1, gh * gw, d]);
    Tensor::cat(vec![cls, patches], 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_match_pytorch() {
        // Columns of F.interpolate(torch.eye(4).view(4,1,1,4), scale_factor=(1.0, 6.1/4), mode="bicubic")
        // (torch 2.15, CPU): the 4 → 6 matrix with the scale-factor semantics, border taps clamped.
        let expect = [
            [1.088_479_8, -0.088_479_76, 0.0, 0.0],
            [0.518_440_37, 0.572_138_37, -0.090_578_794, 0.0],
            [-0.077_412_13, 0.959_694_2, 0.130_251_35, -0.012_533_426],
            [-0.025_040_15, 0.205_919_62, 0.916_275_4, -0.097_154_856],
            [0.0, -0.101974964, 0.657_243_4, 0.444_731_4],
            [0.0, 0.0, -0.063_793_66, 1.0637933],
        ];
        let w = bicubic_weights(4, 6, 6.1 / 4.0);
        for (i, row) in expect.iter().enumerate() {
            for (j, e) in row.iter().enumerate() {
                assert!((w[i * 4 + j] - e).abs() < 1e-6, "[{i},{j}]: {} vs {e}", w[i * 4 + j]);
            }
        }
        // The A = −0.75 kernel at t = ½: (−0.09375, 0.59375, 0.59375, −0.09375).
        let half = [cubic2(1.5, -0.75), cubic1(0.5, -0.75), cubic1(0.5, -0.75), cubic2(1.5, -0.75)];
        for (a, b) in half.iter().zip([-0.09375, 0.59375, 0.59375, -0.09375]) {
            assert!((a - b).abs() < 1e-7);
        }
    }

    #[test]
    fn identity_scale_reproduces_the_grid() {
        // Scale factor exactly 1: source = i, t = 0, weights (0, 1, 0, 0): the identity.
        let w = bicubic_weights(5, 5, 1.0);
        for i in 0..5 {
            for j in 0..5 {
                assert_eq!(w[i * 5 + j], if i == j { 1.0 } else { 0.0 });
            }
        }
    }

    #[test]
    fn square_full_grid_is_returned_unchanged_and_other_sizes_interpolate() {
        for device in crate::dfm::test_devices() {
            let (g, d) = (3, 2);
            let vals: Vec<f32> = (0..(1 + g * g) * d).map(|v| v as f32).collect();
            let pos = Tensor::<3>::from_data(TensorData::new(vals.clone(), [1, 1 + g * g, d]), &device);
            let same = interpolate_pos_embed(pos.clone(), g, 42, 42, 14, 0.1);
            assert_eq!(same.to_data().try_to_vec::<f32>().unwrap(), vals);
            // 3×3 → 2×4: cls kept first, then 8 tokens; a constant channel stays constant.
            let ones = Tensor::<3>::ones([1, 1 + g * g, d], &device);
            let out = interpolate_pos_embed(ones, g, 28, 56, 14, 0.1);
            assert_eq!(out.dims(), [1, 9, d]);
            for v in out.to_data().try_to_vec::<f32>().unwrap() {
                assert!((v - 1.0).abs() < 1e-6);
            }
        }
    }
}
