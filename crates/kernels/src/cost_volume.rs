//! The MVS cost volume CV_raw of one stage: warp every source view onto the reference's depth hypotheses, sample
//! bilinearly, correlate group-wise with the reference, weight each source by its softmax visibility over D and
//! average — in one host pass where no gradient is needed on the CPU backends.
//!
//! The network builds CV_raw from burn ops (the `burn_ops` it passes to [`cost_volume`]: per source a grid, ≈ 20
//! element-wise passes over `D·H·W` values, four row gathers, the product with the reference and the aggregation —
//! each a full pass over a `[B, D, H, W, C]` volume, the V − 1 sources one after the other; at full resolution most
//! of stage 4's cost volume time, `docs/BENCHMARKS.md`). Here every reference pixel is finished in registers: its C
//! features, for each source the D bilinear samples, their group-wise correlations, the softmax over D and the
//! running visibility-weighted sums; rows of pixels in parallel. The same formulas and order of operations per value
//! as the network's burn ops (zero padding outside the source, nothing behind its camera), so the results agree up
//! to float rounding (the network's tests compare them).
//!
//! Only where no gradient is needed: tracked tensors (training) keep the burn ops and their backward pass.

use burn::tensor::{Tensor, TensorData};
use rayon::prelude::*;

use crate::dispatch::{Kernel, all_untracked_host, host_values, ran};

/// Depth below which a projected point counts as behind the source camera (as in the network's warp).
const MIN_DEPTH: f32 = 1e-6;

/// The cost volume from burn ops, with [`cost_volume`]'s arguments: the network's own composition.
pub type BurnOps = fn(Tensor<4>, &[Tensor<4>], &[Tensor<3>], Tensor<4>, usize, f64) -> Tensor<5>;

/// CV_raw `[B, G, D, H, W]` from `reference [B, C, H, W]`, `sources` (V−1) × `[B, C, H, W]`, `matrices` (V−1) ×
/// `[B, 3, 4]` (M = P_src·P_ref⁻¹ at this stage, applied to `(u·d, v·d, d, 1)`), `hypotheses [B, D, H, W]`,
/// `groups` G and the visibility softmax's `temperature`: the host pass for untracked f32 tensors on a CPU backend,
/// `burn_ops` (called with the same arguments) everywhere else.
pub fn cost_volume(
    reference: Tensor<4>,
    sources: &[Tensor<4>],
    matrices: &[Tensor<3>],
    hypotheses: Tensor<4>,
    groups: usize,
    temperature: f64,
    burn_ops: BurnOps,
) -> Tensor<5> {
    let inputs: Vec<&Tensor<4>> = [&reference, &hypotheses].into_iter().chain(sources).collect();
    if !all_untracked_host(&inputs) {
        return burn_ops(reference, sources, matrices, hypotheses, groups, temperature);
    }
    ran(Kernel::CostVolume);
    let [b, c, h, w] = reference.dims();
    let d = hypotheses.dims()[1];
    let device = reference.device();
    let reference = channels_last(&host_values(reference), [b, c, h, w]);
    let sources: Vec<Vec<f32>> = sources.iter().map(|s| channels_last(&host_values(s.clone()), [b, c, h, w])).collect();
    let matrices: Vec<Vec<f32>> = matrices.iter().cloned().map(host_values).collect();
    let hypotheses = host_values(hypotheses);
    let shape = Shape { c, h, w, d, groups, temperature: temperature as f32, scale: 1.0 / (c as f32).sqrt() };

    // Row-major by (item, row): each task owns one output row `[G, D, W]`.
    let mut rows = vec![0.0f32; b * h * groups * d * w];
    rows.par_chunks_mut(groups * d * w).enumerate().for_each_init(
        || Scratch::new(&shape),
        |scratch, (row, out)| {
            let (item, y) = (row / h, row % h);
            let matrices: Vec<&[f32]> = matrices.iter().map(|m| &m[item * 12..(item + 1) * 12]).collect();
            let sources: Vec<&[f32]> = sources.iter().map(|s| &s[item * h * w * c..(item + 1) * h * w * c]).collect();
            let reference = &reference[(item * h + y) * w * c..(item * h + y + 1) * w * c];
            let hypotheses = &hypotheses[item * d * h * w..(item + 1) * d * h * w];
            cost_volume_row(out, scratch, &shape, y, reference, &sources, &matrices, hypotheses);
        },
    );
    // [B, H, G, D, W] → [B, G, D, H, W].
    let mut out = vec![0.0f32; rows.len()];
    for item in 0..b {
        for y in 0..h {
            let row = &rows[(item * h + y) * groups * d * w..][..groups * d * w];
            for (plane, values) in row.chunks_exact(w).enumerate() {
                out[((item * groups * d + plane) * h + y) * w..][..w].copy_from_slice(values);
            }
        }
    }
    Tensor::from_data(TensorData::new(out, [b, groups, d, h, w]), &device)
}

/// The sizes one row's computation needs.
struct Shape {
    c: usize,
    h: usize,
    w: usize,
    d: usize,
    groups: usize,
    temperature: f32,
    /// 1/√C, the visibility weights' scale.
    scale: f32,
}

/// Per-task buffers: one source's correlations `[D, G]` at a pixel, the sample, and the running sums.
struct Scratch {
    correlation: Vec<f32>,
    sample: Vec<f32>,
    weighted: Vec<f32>,
    weights: Vec<f32>,
    scores: Vec<f32>,
}

impl Scratch {
    fn new(s: &Shape) -> Self {
        Self {
            correlation: vec![0.0; s.d * s.groups],
            sample: vec![0.0; s.c],
            weighted: vec![0.0; s.groups * s.d],
            weights: vec![0.0; s.d],
            scores: vec![0.0; s.d],
        }
    }
}

/// One output row `out [G, D, W]` at reference row `y`: `reference [W, C]` (this row, channels last), `sources`
/// each `[H, W, C]`, `matrices` each the 12 values of M, `hypotheses [D, H, W]`.
#[allow(clippy::too_many_arguments)]
fn cost_volume_row(
    out: &mut [f32],
    scratch: &mut Scratch,
    s: &Shape,
    y: usize,
    reference: &[f32],
    sources: &[&[f32]],
    matrices: &[&[f32]],
    hypotheses: &[f32],
) {
    let (c, w, d, groups) = (s.c, s.w, s.d, s.groups);
    let per_group = c / groups;
    for x in 0..w {
        let r = &reference[x * c..(x + 1) * c];
        scratch.weighted.fill(0.0);
        scratch.weights.fill(0.0);
        for (source, m) in sources.iter().zip(matrices) {
            // rays = R·(x, y, 1); point(d) = rays·depth + t.
            let (xf, yf) = (x as f32, y as f32);
            let ray = [m[0] * xf + m[1] * yf + m[2], m[4] * xf + m[5] * yf + m[6], m[8] * xf + m[9] * yf + m[10]];
            for k in 0..d {
                let depth = hypotheses[(k * s.h + y) * w + x];
                let p = [ray[0] * depth + m[3], ray[1] * depth + m[7], ray[2] * depth + m[11]];
                sample_bilinear(&mut scratch.sample, source, s, p);
                let corr = &mut scratch.correlation[k * groups..(k + 1) * groups];
                for (g, value) in corr.iter_mut().enumerate() {
                    let range = g * per_group..(g + 1) * per_group;
                    let dot: f32 = r[range.clone()].iter().zip(&scratch.sample[range]).map(|(a, b)| a * b).sum();
                    *value = dot / per_group as f32;
                }
                scratch.scores[k] = corr.iter().sum::<f32>() / s.temperature;
            }
            // w_i = softmax_D(Σ_G corr / T)/√C.
            let max = scratch.scores.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let total: f32 = scratch.scores.iter().map(|v| (v - max).exp()).sum();
            for k in 0..d {
                let weight = (scratch.scores[k] - max).exp() / total * s.scale;
                scratch.weights[k] += weight;
                for g in 0..groups {
                    scratch.weighted[g * d + k] += weight * scratch.correlation[k * groups + g];
                }
            }
        }
        for g in 0..groups {
            for k in 0..d {
                out[(g * d + k) * w + x] = scratch.weighted[g * d + k] / (scratch.weights[k] + 1e-8);
            }
        }
    }
}

/// Bilinear sample (zeros padding, align_corners = true) of `source [H, W, C]` at the projection of the point `p`;
/// zeros behind the camera.
fn sample_bilinear(sample: &mut [f32], source: &[f32], s: &Shape, p: [f32; 3]) {
    sample.fill(0.0);
    // Behind the camera, or NaN: nothing to sample.
    if p[2].is_nan() || p[2] <= MIN_DEPTH {
        return;
    }
    let (u, v) = (p[0] / p[2], p[1] / p[2]);
    if !(u.is_finite() && v.is_finite()) {
        return;
    }
    let (x0, y0) = (u.floor(), v.floor());
    let (fx, fy) = (u - x0, v - y0);
    for (dx, dy, weight) in [
        (0.0, 0.0, (1.0 - fx) * (1.0 - fy)),
        (1.0, 0.0, fx * (1.0 - fy)),
        (0.0, 1.0, (1.0 - fx) * fy),
        (1.0, 1.0, fx * fy),
    ] {
        let (xi, yi) = (x0 + dx, y0 + dy);
        if xi < 0.0 || yi < 0.0 || xi > (s.w - 1) as f32 || yi > (s.h - 1) as f32 {
            continue;
        }
        let at = (yi as usize * s.w + xi as usize) * s.c;
        for (o, &value) in sample.iter_mut().zip(&source[at..at + s.c]) {
            *o += weight * value;
        }
    }
}

/// `[B, C, H, W]` → `[B, H, W, C]`.
fn channels_last(x: &[f32], [b, c, h, w]: [usize; 4]) -> Vec<f32> {
    let mut out = vec![0.0f32; x.len()];
    out.par_chunks_mut(h * w * c).zip(x.par_chunks(c * h * w)).take(b).for_each(|(dst, src)| {
        for ch in 0..c {
            for (p, &value) in src[ch * h * w..(ch + 1) * h * w].iter().enumerate() {
                dst[p * c + ch] = value;
            }
        }
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::Rng;
    use crate::{Kernel, host_runs};
    use burn::tensor::Device;

    /// A stand-in for the network's burn ops: a volume of the right shape filled with 7.
    fn sevens(
        reference: Tensor<4>,
        _: &[Tensor<4>],
        _: &[Tensor<3>],
        hypotheses: Tensor<4>,
        g: usize,
        _: f64,
    ) -> Tensor<5> {
        let ([b, _, h, w], d) = (reference.dims(), hypotheses.dims()[1]);
        Tensor::<5>::ones([b, g, d, h, w], &reference.device()).mul_scalar(7.0)
    }

    #[test]
    fn the_entry_takes_the_host_pass_for_untracked_tensors_and_the_burn_ops_otherwise() {
        let device = Device::flex().autodiff();
        let mut rng = Rng::new(22);
        let reference = rng.tensor([1, 4, 3, 3], -1.0, 1.0, &device);
        let sources = vec![rng.tensor([1, 4, 3, 3], -1.0, 1.0, &device)];
        let identity = vec![1.0f32, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        let matrices = vec![Tensor::<3>::from_data(TensorData::new(identity, [1, 3, 4]), &device)];
        let hypotheses = rng.tensor([1, 2, 3, 3], 2.0, 3.0, &device);
        let run = |reference: Tensor<4>| {
            let before = host_runs(Kernel::CostVolume);
            let out = cost_volume(reference, &sources, &matrices, hypotheses.clone(), 2, 2.0, sevens);
            (host_runs(Kernel::CostVolume) - before, out.into_data().try_into_vec::<f32>().unwrap())
        };
        let (runs, values) = run(reference.clone());
        assert_eq!(runs, 1, "untracked tensors on the autodiff device: the host pass");
        assert!(values.iter().all(|&v| v != 7.0), "not the burn ops' stand-in");
        let (runs, values) = run(reference.clone().require_grad());
        assert_eq!(runs, 0, "a tracked reference: the burn ops");
        assert!(values.iter().all(|&v| v == 7.0));
        let (runs, _) = crate::without_host_kernels(|| run(reference));
        assert_eq!(runs, 0, "host kernels off: the burn ops");
    }
}
