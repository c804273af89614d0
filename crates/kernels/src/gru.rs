//! The gate arithmetic of a convolutional GRU, around its candidate convolution: on the CPU backends where no
//! gradient is kept, two passes over the host data (z and r ⊙ h; then h') instead of a dozen burn ops over
//! full-size maps, the same formulas in the same order, so the same values up to the rounding of `exp`/`tanh`
//! ([`crate::fast_math`]); tracked on flex, the same passes (the same values bit for bit) and the candidate
//! convolution as one op with its own backward pass ([`crate::flex_autodiff`]'s `host_gru`: two passes back
//! around the convolution's input gradient, where burn's autodiff runs each of the dozen ops' backward over
//! full-size maps), which gives burn's values and gradients up to that rounding; burn's ops elsewhere.

use burn::nn::PaddingConfig2d;
use burn::nn::conv::Conv2d;
use burn::tensor::activation::{sigmoid, tanh};
use burn::tensor::{Tensor, TensorData};
use rayon::prelude::*;

use crate::conv::Convolve;
use crate::dispatch::{Kernel, Placement, all_untracked_host, host_values, ran};
use crate::fast_math::{sigmoid_approx, tanh_approx, wide_simd};

/// h' of a ConvGRU with `n` hidden channels from its gates' pre-activations: `h [B, n, H, W]`, `from_x [B, 3n, H,
/// W]` (the input's part of z, r and h̃, biases included), `from_h [B, 2n, H, W]` (the hidden state's part of z and
/// r), and `candidate`, the hidden state's convolution for h̃ (`n` → `n` channels, same size, applied to r ⊙ h):
///
/// z = σ(from_h_z + from_x_z), r = σ(from_h_r + from_x_r), h' = h − z ⊙ h + z ⊙ tanh(candidate(r ⊙ h) + from_x_h).
pub fn gru_update(h: Tensor<4>, from_x: Tensor<4>, from_h: Tensor<4>, candidate: &Conv2d) -> Tensor<4> {
    let n = h.dims()[1];
    if all_untracked_host(&[&h, &from_x, &from_h]) {
        ran(Kernel::GruGates);
        return gates_on_host(h, from_x, from_h, |reset_hidden| candidate.convolve(reset_hidden));
    }
    if let Some(weight) = fused_candidate(&[&h, &from_x, &from_h], candidate) {
        ran(Kernel::TrackedGru);
        return crate::flex_autodiff::host_gru(h, from_x, from_h, weight);
    }
    let z = sigmoid(from_h.clone().narrow(1, 0, n) + from_x.clone().narrow(1, 0, n));
    let r = sigmoid(from_h.narrow(1, n, n) + from_x.clone().narrow(1, n, n));
    let candidate = tanh(candidate.convolve(r * h.clone()) + from_x.narrow(1, 2 * n, n));
    h.clone() - z.clone() * h + z * candidate
}

/// The candidate convolution's kernel where the tracked op on flex takes the cell: every tensor f32 on flex (the
/// inputs and the kernel), a square odd kernel with "same" padding, stride 1, no dilation, no groups, no bias.
fn fused_candidate(inputs: &[&Tensor<4>], candidate: &Conv2d) -> Option<Tensor<4>> {
    let weight = candidate.weight.val();
    let [_, _, kh, kw] = weight.dims();
    let p = kh / 2;
    let same = matches!(candidate.padding, PaddingConfig2d::Explicit(a, b, c, d) if [a, b, c, d] == [p; 4]);
    let plain = candidate.stride == [1, 1] && candidate.dilation == [1, 1] && candidate.groups == 1;
    let on_flex = inputs.iter().all(|x| Placement::of(x).flex()) && Placement::of(&weight).flex();
    (on_flex && same && plain && kh == kw && kh % 2 == 1 && candidate.bias.is_none()).then_some(weight)
}

/// [`gru_update`] on the host.
fn gates_on_host(
    h: Tensor<4>,
    from_x: Tensor<4>,
    from_h: Tensor<4>,
    candidate: impl FnOnce(Tensor<4>) -> Tensor<4>,
) -> Tensor<4> {
    let [b, n, height, width] = h.dims();
    let plane = height * width;
    let device = h.device();
    let host = host_values::<4>;
    let (h, from_x, from_h) = (host(h), host(from_x), host(from_h));
    // Per item: z and r ⊙ h from [W_zh; W_rh]·h and the x gates' z and r parts.
    let mut z = vec![0.0f32; b * n * plane];
    let mut rh = vec![0.0f32; b * n * plane];
    z.par_chunks_mut(plane).zip(rh.par_chunks_mut(plane)).enumerate().for_each(|(bc, (z, rh))| {
        let (hz, hr) = (gate_plane(&from_h, plane, 2, n, bc, 0), gate_plane(&from_h, plane, 2, n, bc, 1));
        let (xz, xr) = (gate_plane(&from_x, plane, 3, n, bc, 0), gate_plane(&from_x, plane, 3, n, bc, 1));
        update_and_reset(z, rh, [hz, xz, hr, xr, plane_of(&h, plane, bc)]);
    });
    let rh = Tensor::<4>::from_data(TensorData::new(rh, [b, n, height, width]), &device);
    let candidate = host(candidate(rh));
    // h' = h − z ⊙ h + z ⊙ tanh(W_hh·(r ⊙ h) + x's candidate part), in the burn path's order.
    let mut out = vec![0.0f32; b * n * plane];
    out.par_chunks_mut(plane).enumerate().for_each(|(bc, o)| {
        let at = |v| plane_of(v, plane, bc);
        blend(o, [at(&h), at(&z), at(&candidate), gate_plane(&from_x, plane, 3, n, bc, 2)]);
    });
    Tensor::from_data(TensorData::new(out, [b, n, height, width]), &device)
}

/// Plane `bc` (item · channels + channel) of a `[B, channels, plane]` buffer.
pub(crate) fn plane_of(values: &[f32], plane: usize, bc: usize) -> &[f32] {
    &values[bc * plane..][..plane]
}

/// Gate `gate` (0, 1, 2 for z, r, h̃) of hidden channel `bc % n` of item `bc / n` in a `[B, gates·n, plane]` buffer.
pub(crate) fn gate_plane(values: &[f32], plane: usize, gates: usize, n: usize, bc: usize, gate: usize) -> &[f32] {
    let (i, c) = (bc / n, bc % n);
    plane_of(values, plane, (i * gates + gate) * n + c)
}

wide_simd! {
/// One plane of the update gate `z = σ(h_z + x_z)` and the reset hidden state `r ⊙ h = σ(h_r + x_r) ⊙ h`.
fn update_and_reset(z: &mut [f32], rh: &mut [f32], inputs: [&[f32]; 5]) {
    let [hz, xz, hr, xr, h] = inputs;
    // Every slice cut to one length, so the loop has no bounds checks and vectorises.
    let n = z.len();
    let (rh, hz, xz, hr, xr, h) = (&mut rh[..n], &hz[..n], &xz[..n], &hr[..n], &xr[..n], &h[..n]);
    for p in 0..n {
        z[p] = sigmoid_approx(hz[p] + xz[p]);
        rh[p] = sigmoid_approx(hr[p] + xr[p]) * h[p];
    }
}
}

wide_simd! {
/// One plane of `h' = h − z ⊙ h + z ⊙ tanh(candidate + x's candidate part)`.
fn blend(out: &mut [f32], inputs: [&[f32]; 4]) {
    let [h, z, candidate, x] = inputs;
    let n = out.len();
    let (h, z, candidate, x) = (&h[..n], &z[..n], &candidate[..n], &x[..n]);
    for p in 0..n {
        out[p] = h[p] - z[p] * h[p] + z[p] * tanh_approx(candidate[p] + x[p]);
    }
}
}

wide_simd! {
/// One plane of z = σ(h_z + x_z), r = σ(h_r + x_r) and r ⊙ h, kept for the backward pass: `out = [z, r, r ⊙ h]`,
/// the values of [`update_and_reset`] bit for bit (the same vectorised σ): the network trains on the function it
/// runs at test time. (burn's σ, the C library's `expf` one value at a time, cost ≈ 2.5 % of a training step of
/// the `mdr` variant at 512×640 in `perf`.)
pub(crate) fn update_and_reset_keeping(out: [&mut [f32]; 3], inputs: [&[f32]; 5]) {
    let [z, r, rh] = out;
    let [hz, xz, hr, xr, h] = inputs;
    let n = z.len();
    let (r, rh, hz, xz, hr, xr, h) = (&mut r[..n], &mut rh[..n], &hz[..n], &xz[..n], &hr[..n], &xr[..n], &h[..n]);
    for p in 0..n {
        z[p] = sigmoid_approx(hz[p] + xz[p]);
        r[p] = sigmoid_approx(hr[p] + xr[p]);
        rh[p] = r[p] * h[p];
    }
}
}

wide_simd! {
/// One plane of `h' = h − z ⊙ h + z ⊙ c` with c = tanh(candidate + x's candidate part) kept for the backward
/// pass: the values of [`blend`] bit for bit (the same vectorised tanh).
pub(crate) fn blend_keeping(out: &mut [f32], c: &mut [f32], inputs: [&[f32]; 4]) {
    let [h, z, candidate, x] = inputs;
    let n = out.len();
    let (c, h, z, candidate, x) = (&mut c[..n], &h[..n], &z[..n], &candidate[..n], &x[..n]);
    for p in 0..n {
        c[p] = tanh_approx(candidate[p] + x[p]);
        out[p] = h[p] - z[p] * h[p] + z[p] * c[p];
    }
}
}

wide_simd! {
/// The blend's backward pass for ∂L/∂h' = g: `out = [∂z, ∂pre]` with pre the candidate's pre-activation:
/// ∂z = g·c − g·h, ∂pre = g·z·(1 − c²) (burn's mul and tanh backward).
pub(crate) fn blend_backward(out: [&mut [f32]; 2], inputs: [&[f32]; 4]) {
    let [dz, dpre] = out;
    let [g, h, z, c] = inputs;
    let n = dz.len();
    let (dpre, g, h, z, c) = (&mut dpre[..n], &g[..n], &h[..n], &z[..n], &c[..n]);
    for p in 0..n {
        dz[p] = g[p] * c[p] - g[p] * h[p];
        dpre[p] = g[p] * z[p] * (1.0 - c[p] * c[p]);
    }
}
}

wide_simd! {
/// ∂L/∂(from_x_z) = ∂z·z·(1 − z), the sigmoid's backward pass (flex's order).
pub(crate) fn update_gate_backward(out: &mut [f32], inputs: [&[f32]; 2]) {
    let [dz, z] = inputs;
    let n = out.len();
    let (dz, z) = (&dz[..n], &z[..n]);
    for p in 0..n {
        out[p] = dz[p] * z[p] * (1.0 - z[p]);
    }
}
}

wide_simd! {
/// ∂L/∂(from_x_r) = (∂(r ⊙ h)·h)·r·(1 − r).
pub(crate) fn reset_gate_backward(out: &mut [f32], inputs: [&[f32]; 3]) {
    let [drh, h, r] = inputs;
    let n = out.len();
    let (drh, h, r) = (&drh[..n], &h[..n], &r[..n]);
    for p in 0..n {
        out[p] = drh[p] * h[p] * r[p] * (1.0 - r[p]);
    }
}
}

wide_simd! {
/// ∂L/∂h = g + ∂(r ⊙ h)·r − g·z: the sub's, the reset product's and the update product's terms, summed in the order
/// burn's autodiff registers them.
pub(crate) fn hidden_backward(dh: &mut [f32], inputs: [&[f32]; 4]) {
    let [g, drh, r, z] = inputs;
    let n = dh.len();
    let (g, drh, r, z) = (&g[..n], &drh[..n], &r[..n], &z[..n]);
    for p in 0..n {
        dh[p] = g[p] + drh[p] * r[p] - g[p] * z[p];
    }
}
}
