//! Bilinear resizing that differentiates on every backend.
//!
//! burn's `interpolate` has no bilinear backward on ndarray and CubeCL (burn issue #3863), and the trainable
//! graph resizes in the FPN decoder, the side-view attention and MDR. Each axis is resized by its two taps:
//! `y[i] = (1 − f_i)·x[i0] + f_i·x[i1]`, two `select`s (gathers, whose backward is a scatter-add on every
//! backend) and a weighted sum, so the cost is linear in the output size. The taps are those of
//! [`linear_weights`], the same values as PyTorch's `F.interpolate(mode="bilinear")`. Where no gradient is
//! needed on the CPU backends, one pass over the host data gives the same values faster.

use burn::tensor::{Device, Int, Tensor, TensorData};
use rayon::prelude::*;

use crate::dispatch::{Kernel, Placement, ran};

/// The 1-D interpolation matrix `[out, in]` of PyTorch's linear resize along one axis.
///
/// `align_corners = true`: output i samples input i·(in−1)/(out−1). `false`: (i + 0.5)·in/out − 0.5, clamped
/// at 0 (PyTorch's `area_pixel_compute_source_index` for linear modes), with `scale = in/out` unless given.
pub fn linear_weights(input: usize, output: usize, align_corners: bool, scale: Option<f64>) -> Vec<f32> {
    let mut w = vec![0f32; output * input];
    for i in 0..output {
        let src = if align_corners {
            if output > 1 { i as f64 * (input as f64 - 1.0) / (output as f64 - 1.0) } else { 0.0 }
        } else {
            let s = scale.map(|s| 1.0 / s).unwrap_or(input as f64 / output as f64);
            ((i as f64 + 0.5) * s - 0.5).max(0.0)
        };
        let i0 = (src.floor() as usize).min(input - 1);
        let i1 = (i0 + 1).min(input - 1);
        let frac = (src - i0 as f64) as f32;
        w[i * input + i0] += 1.0 - frac;
        w[i * input + i1] += frac;
    }
    w
}

/// The two taps (i0, i1, 1 − f, f) of every output index along one axis, read off [`linear_weights`].
fn linear_taps(input: usize, output: usize, align_corners: bool) -> (Vec<i64>, Vec<i64>, Vec<f32>, Vec<f32>) {
    let w = linear_weights(input, output, align_corners, None);
    let (mut i0, mut i1, mut w0, mut w1) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for row in w.chunks(input) {
        let taps: Vec<(usize, f32)> = row.iter().copied().enumerate().filter(|(_, v)| *v != 0.0).collect();
        let (a, wa) = taps.first().copied().unwrap_or((0, 0.0));
        let (b, wb) = if taps.len() > 1 { taps[1] } else { (a, 0.0) };
        i0.push(a as i64);
        i1.push(b as i64);
        w0.push(wa);
        w1.push(wb);
    }
    (i0, i1, w0, w1)
}

/// Linear resize of axis `dim` (2 = H or 3 = W) of `[B, C, H, W]` to `output` samples.
fn resize_axis(x: Tensor<4>, dim: usize, output: usize, align_corners: bool, device: &Device) -> Tensor<4> {
    let input = x.dims()[dim];
    if input == output {
        return x;
    }
    if dim == 3 {
        // Gathers along the last axis are an order of magnitude slower on the CPU backends than along an outer
        // one: resize W as the row axis of the transposed map.
        return resize_axis(x.swap_dims(2, 3), 2, output, align_corners, device).swap_dims(2, 3);
    }
    let (i0, i1, w0, w1) = linear_taps(input, output, align_corners);
    let index = |i: Vec<i64>| Tensor::<1, Int>::from_data(TensorData::new(i, [output]), device);
    let weight = |w: Vec<f32>| Tensor::<4>::from_data(TensorData::new(w, [1, 1, output, 1]), device);
    x.clone().select(dim, index(i0)).mul(weight(w0)) + x.select(dim, index(i1)).mul(weight(w1))
}

/// Bilinear resize of `[B, C, H, W]` to `[B, C, out_h, out_w]`, equal to PyTorch's
/// `F.interpolate(x, size=(out_h, out_w), mode="bilinear", align_corners=align_corners)`.
pub fn bilinear_resize(x: Tensor<4>, out_h: usize, out_w: usize, align_corners: bool) -> Tensor<4> {
    let placement = Placement::of(&x);
    if placement.untracked_host() {
        return bilinear_resize_on_host(x, out_h, out_w, align_corners);
    }
    if placement.tracked_flex() {
        return crate::flex_autodiff::host_resize(x, [out_h, out_w], align_corners);
    }
    bilinear_resize_with_gathers(x, out_h, out_w, align_corners)
}

/// The differentiable form: two gathers and a weighted sum per axis.
fn bilinear_resize_with_gathers(x: Tensor<4>, out_h: usize, out_w: usize, align_corners: bool) -> Tensor<4> {
    let device = x.device();
    // A shrinking H first keeps the intermediate small; otherwise W first, so its transposes touch the
    // smaller map.
    let [_, _, h, _] = x.dims();
    if out_h < h {
        let x = resize_axis(x, 2, out_h, align_corners, &device);
        resize_axis(x, 3, out_w, align_corners, &device)
    } else {
        let x = resize_axis(x, 3, out_w, align_corners, &device);
        resize_axis(x, 2, out_h, align_corners, &device)
    }
}

/// The same values in one pass over the host data (inference on the CPU backends: the gathers' four full-size
/// temporaries per axis cost ~10× more at the FPN decoder's full-resolution, 64-channel maps). The taps are summed in
/// the order of [`bilinear_resize_with_gathers`] (W then H, or H then W when H shrinks), so the results are equal.
fn bilinear_resize_on_host(x: Tensor<4>, out_h: usize, out_w: usize, align_corners: bool) -> Tensor<4> {
    ran(Kernel::Resize);
    let [b, c, h, w] = x.dims();
    let device = x.device();
    let data = x.into_data();
    let src = data.as_slice::<f32>().expect("f32, checked by Placement::of");
    let out = resize_planes(src, [h, w], [out_h, out_w], align_corners);
    Tensor::from_data(TensorData::new(out, [b, c, out_h, out_w]), &device)
}

/// [`bilinear_resize_on_host`] on host planes: `src` holds `[h, w]` planes one after the other → `[out_h, out_w]`
/// planes.
pub fn resize_planes(src: &[f32], [h, w]: [usize; 2], [out_h, out_w]: [usize; 2], align: bool) -> Vec<f32> {
    let (r0, r1, rw0, rw1) = axis_taps(h, out_h, align);
    let (c0, c1, cw0, cw1) = axis_taps(w, out_w, align);
    let mut out = vec![0.0f32; src.len() / (h * w) * out_h * out_w];
    let rows_first = out_h < h;
    out.par_chunks_mut(out_h * out_w).zip(src.par_chunks(h * w)).for_each(|(dst, plane)| {
        for (i, row) in dst.chunks_exact_mut(out_w).enumerate() {
            let (top, bottom) = (&plane[r0[i] * w..][..w], &plane[r1[i] * w..][..w]);
            let (wt, wb) = (rw0[i], rw1[i]);
            for (j, y) in row.iter_mut().enumerate() {
                let (p, q, wp, wq) = (c0[j], c1[j], cw0[j], cw1[j]);
                *y = if rows_first {
                    wp * (wt * top[p] + wb * bottom[p]) + wq * (wt * top[q] + wb * bottom[q])
                } else {
                    wt * (wp * top[p] + wq * top[q]) + wb * (wp * bottom[p] + wq * bottom[q])
                };
            }
        }
    });
    out
}

/// The adjoint of [`resize_planes`] (its backward pass): `dy` holds `[out_h, out_w]` planes → `[h, w]` planes,
/// `dx = R_hᵀ · dy · R_w` with the same taps, each output's gradient scattered onto its four inputs.
pub fn resize_planes_adjoint(dy: &[f32], [h, w]: [usize; 2], [out_h, out_w]: [usize; 2], align: bool) -> Vec<f32> {
    let (r0, r1, rw0, rw1) = axis_taps(h, out_h, align);
    let (c0, c1, cw0, cw1) = axis_taps(w, out_w, align);
    let mut dx = vec![0.0f32; dy.len() / (out_h * out_w) * h * w];
    dx.par_chunks_mut(h * w).zip(dy.par_chunks(out_h * out_w)).for_each_init(
        || vec![0.0f32; w],
        |row_grad, (dst, plane)| {
            for (i, dy_row) in plane.chunks_exact(out_w).enumerate() {
                // dy_row · R_w: the gradient of this output row's source row (both source rows share it).
                row_grad.fill(0.0);
                for (j, &g) in dy_row.iter().enumerate() {
                    row_grad[c0[j]] += cw0[j] * g;
                    row_grad[c1[j]] += cw1[j] * g;
                }
                let (wt, wb) = (rw0[i], rw1[i]);
                dst[r0[i] * w..][..w].iter_mut().zip(row_grad.iter()).for_each(|(d, g)| *d += wt * g);
                dst[r1[i] * w..][..w].iter_mut().zip(row_grad.iter()).for_each(|(d, g)| *d += wb * g);
            }
        },
    );
    dx
}

/// The taps of one axis as indices and weights; an axis that keeps its size is the identity (weights 1 and 0 on the
/// same sample), as [`resize_axis`] skips it.
fn axis_taps(input: usize, output: usize, align_corners: bool) -> (Vec<usize>, Vec<usize>, Vec<f32>, Vec<f32>) {
    if input == output {
        return ((0..input).collect(), (0..input).collect(), vec![1.0; input], vec![0.0; input]);
    }
    let (i0, i1, w0, w1) = linear_taps(input, output, align_corners);
    let index = |v: Vec<i64>| v.into_iter().map(|i| i as usize).collect();
    (index(i0), index(i1), w0, w1)
}

/// ×2 bilinear upsampling with `align_corners = true` (the FPN decoder, MDR's D_mono hand-over).
pub fn upsample2x(x: Tensor<4>) -> Tensor<4> {
    let [_, _, h, w] = x.dims();
    bilinear_resize(x, 2 * h, 2 * w, true)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn devices() -> Vec<Device> {
        crate::test_support::devices()
    }

    #[test]
    fn the_host_pass_equals_the_gathers() {
        // Up, down, mixed, same size on one axis; both corner modes. Values equal to the last bit: same taps, same
        // summation order.
        let device = Device::flex();
        let mut rng = crate::test_support::Rng::new(3);
        let x = rng.tensor([2, 3, 7, 9], -2.0, 2.0, &device);
        for (oh, ow) in [(14, 18), (3, 4), (13, 5), (7, 20), (4, 9)] {
            for align in [true, false] {
                let host = bilinear_resize_on_host(x.clone(), oh, ow, align);
                let gathers = bilinear_resize_with_gathers(x.clone(), oh, ow, align);
                assert_eq!(host.dims(), [2, 3, oh, ow]);
                assert_eq!(
                    crate::test_support::to_vec(&host),
                    crate::test_support::to_vec(&gathers),
                    "{oh}x{ow} {align}"
                );
            }
        }
        // The public entry takes the host pass here (the probe counts it), the gathers with the host kernels off.
        let before = crate::host_runs(Kernel::Resize);
        let entry = crate::test_support::to_vec(&bilinear_resize(x.clone(), 14, 18, true));
        assert_eq!(crate::host_runs(Kernel::Resize), before + 1, "the host pass ran");
        let off = crate::without_host_kernels(|| bilinear_resize(x.clone(), 14, 18, true));
        assert_eq!(crate::host_runs(Kernel::Resize), before + 1, "switched off: the gathers");
        assert_eq!(entry, crate::test_support::to_vec(&off));
        let tracked = x.clone().autodiff().require_grad();
        assert!(!Placement::of(&tracked).untracked_host() && Placement::of(&x).untracked_host());
    }

    #[test]
    fn align_corners_weights_match_hand_computed() {
        // in 3 → out 5 with aligned corners: sources 0, 0.5, 1, 1.5, 2.
        let w = linear_weights(3, 5, true, None);
        let expect = [1.0, 0.0, 0.0, 0.5, 0.5, 0.0, 0.0, 1.0, 0.0, 0.0, 0.5, 0.5, 0.0, 0.0, 1.0];
        assert_eq!(w, expect);
    }

    #[test]
    fn half_pixel_weights_match_pytorch() {
        // PyTorch: F.interpolate(torch.arange(4.).view(1,1,1,4), size=(1,2), mode="bilinear") = [0.5, 2.5].
        let w = linear_weights(4, 2, false, None);
        let x = [0.0f32, 1.0, 2.0, 3.0];
        let y: Vec<f32> = (0..2).map(|i| (0..4).map(|j| w[i * 4 + j] * x[j]).sum()).collect();
        assert_eq!(y, vec![0.5, 2.5]);
        // Upsampling 2 → 4: sources −0.25 (clamped to 0), 0.25, 0.75, 1.25 (clamped by the edge) → [0, .25, .75, 1].
        let w = linear_weights(2, 4, false, None);
        let y: Vec<f32> = (0..4).map(|i| w[i * 2 + 1]).collect();
        assert_eq!(y, vec![0.0, 0.25, 0.75, 1.0]);
    }

    #[test]
    fn resize_of_a_ramp_is_a_ramp_and_gradients_flow() {
        for device in devices() {
            let device = device.autodiff();
            // x[h, w] = 10h + w on a 2×3 grid → 3×5 with aligned corners gives 5h' + w'/2·… exactly linear.
            let vals: Vec<f32> = (0..2).flat_map(|h| (0..3).map(move |w| (10 * h + w) as f32)).collect();
            let x = Tensor::<4>::from_data(TensorData::new(vals, [1, 1, 2, 3]), &device).require_grad();
            let y = bilinear_resize(x.clone(), 3, 5, true);
            let got: Vec<f32> = y.to_data().try_to_vec().unwrap();
            for h in 0..3 {
                for w in 0..5 {
                    let expect = 10.0 * (h as f32 * 0.5) + w as f32 * 0.5;
                    assert!((got[h * 5 + w] - expect).abs() < 1e-5, "{h},{w}: {} vs {expect}", got[h * 5 + w]);
                }
            }
            let grads = y.sum().backward();
            let g: Vec<f32> = x.grad(&grads).unwrap().to_data().try_to_vec().unwrap();
            // Each output distributes weight 1 over the inputs: total gradient mass = 15 outputs.
            assert!((g.iter().sum::<f32>() - 15.0).abs() < 1e-4);
            assert!(g.iter().all(|v| *v > 0.0));
        }
    }
    #[test]
    fn two_tap_resize_equals_the_dense_interpolation_matrices() {
        // Reference: y = A_h · x · A_wᵀ on the host, for up- and down-sizing, both corner conventions.
        for device in devices() {
            for &(h, w, oh, ow, ac) in
                &[(5, 7, 10, 14, true), (9, 6, 4, 11, false), (8, 8, 3, 3, true), (4, 6, 4, 9, false)]
            {
                let x: Vec<f32> = (0..2 * h * w).map(|i| ((i * 37) % 11) as f32 - 5.0).collect();
                let got: Vec<f32> = bilinear_resize(
                    Tensor::<4>::from_data(TensorData::new(x.clone(), [1, 2, h, w]), &device),
                    oh,
                    ow,
                    ac,
                )
                .to_data()
                .convert::<f32>()
                .try_to_vec()
                .unwrap();
                let (ah, aw) = (linear_weights(h, oh, ac, None), linear_weights(w, ow, ac, None));
                for c in 0..2 {
                    for i in 0..oh {
                        for j in 0..ow {
                            let mut e = 0f32;
                            for p in 0..h {
                                for q in 0..w {
                                    e += ah[i * h + p] * x[(c * h + p) * w + q] * aw[j * w + q];
                                }
                            }
                            let g = got[(c * oh + i) * ow + j];
                            assert!((g - e).abs() < 1e-4, "{h}x{w}→{oh}x{ow} ({ac}) at {c},{i},{j}: {g} vs {e}");
                        }
                    }
                }
            }
        }
    }
}
