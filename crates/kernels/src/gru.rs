//! The gate arithmetic of a convolutional GRU, around its candidate convolution: on the CPU backends where no
//! gradient is kept, two passes over the host data (z and r ⊙ h; then h') instead of a dozen burn ops over
//! full-size maps; burn's ops elsewhere. Same formulas in the same order, so the same values up to the rounding of
//! `exp`/`tanh` ([`crate::fast_math`]).

use burn::tensor::activation::{sigmoid, tanh};
use burn::tensor::{Tensor, TensorData};
use rayon::prelude::*;

use crate::dispatch::{Kernel, all_untracked_host, host_values, ran};
use crate::fast_math::{sigmoid_approx, tanh_approx, wide_simd};

/// h' of a ConvGRU with `n` hidden channels from its gates' pre-activations: `h [B, n, H, W]`, `from_x [B, 3n, H,
/// W]` (the input's part of z, r and h̃, biases included), `from_h [B, 2n, H, W]` (the hidden state's part of z and
/// r), and `candidate`, the hidden state's convolution for h̃ (`[B, n, H, W]` → `[B, n, H, W]`, applied to r ⊙ h):
///
/// z = σ(from_h_z + from_x_z), r = σ(from_h_r + from_x_r), h' = h − z ⊙ h + z ⊙ tanh(candidate(r ⊙ h) + from_x_h).
pub fn gru_update(
    h: Tensor<4>,
    from_x: Tensor<4>,
    from_h: Tensor<4>,
    candidate: impl FnOnce(Tensor<4>) -> Tensor<4>,
) -> Tensor<4> {
    let n = h.dims()[1];
    if all_untracked_host(&[&h, &from_x, &from_h]) {
        ran(Kernel::GruGates);
        return gates_on_host(h, from_x, from_h, candidate);
    }
    let z = sigmoid(from_h.clone().narrow(1, 0, n) + from_x.clone().narrow(1, 0, n));
    let r = sigmoid(from_h.narrow(1, n, n) + from_x.clone().narrow(1, n, n));
    let candidate = tanh(candidate(r * h.clone()) + from_x.narrow(1, 2 * n, n));
    h.clone() - z.clone() * h + z * candidate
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
    let item = |i: usize, k: usize, len: usize| i * k * plane..i * k * plane + len;
    z.par_chunks_mut(plane).zip(rh.par_chunks_mut(plane)).enumerate().for_each(|(bc, (z, rh))| {
        let (i, c) = (bc / n, bc % n);
        let fx = &from_x[item(i, 3 * n, 3 * n * plane)];
        let fh = &from_h[item(i, 2 * n, 2 * n * plane)];
        let hp = &h[(i * n + c) * plane..][..plane];
        let (xz, xr) = (&fx[c * plane..][..plane], &fx[(n + c) * plane..][..plane]);
        let (hz, hr) = (&fh[c * plane..][..plane], &fh[(n + c) * plane..][..plane]);
        update_and_reset(z, rh, [hz, xz, hr, xr, hp]);
    });
    let rh = Tensor::<4>::from_data(TensorData::new(rh, [b, n, height, width]), &device);
    let candidate = host(candidate(rh));
    // h' = h − z ⊙ h + z ⊙ tanh(W_hh·(r ⊙ h) + x's candidate part), in the burn path's order.
    let mut out = vec![0.0f32; b * n * plane];
    out.par_chunks_mut(plane).enumerate().for_each(|(bc, o)| {
        let (i, c) = (bc / n, bc % n);
        let xh = &from_x[item(i, 3 * n, 3 * n * plane)][(2 * n + c) * plane..][..plane];
        let off = (i * n + c) * plane;
        let (hp, zp, cp) = (&h[off..][..plane], &z[off..][..plane], &candidate[off..][..plane]);
        blend(o, [hp, zp, cp, xh]);
    });
    Tensor::from_data(TensorData::new(out, [b, n, height, width]), &device)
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
