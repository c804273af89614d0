//! Scaled dot-product attention as a host kernel on the CPU backends when no gradient is kept (the frozen DFM
//! always, in training too; the side-view attention in inference).
//!
//! flex's fused attention runs its softmax one scalar `expf` at a time (`perf`, DAv2-S at 392×518: 43 % of the ViT
//! encoder in attention, 11 % in GELU's scalar `erff`). Here each (batch, head, block of queries) is two GEMMs —
//! `S = Q·Kᵀ`, then `P·V` — around a softmax whose exponentials run vectorised over whole rows ([`crate::fast_math`],
//! which also has the vectorisable erf for GELU). The operands are read in place through
//! their strides, so the ViT's fused `qkv` projection is used without splitting or permuting it into heads.
//! Results agree with burn's ops to float rounding (tests below, and the DAv2 parity test against the official code).

use burn::tensor::module::attention as burn_attention;
use burn::tensor::ops::AttentionModuleOptions;
use burn::tensor::{Tensor, TensorData};
use rayon::prelude::*;

use crate::dispatch::{Kernel, all_untracked_host, host_values, ran};
use crate::fast_math::{exp_approx, wide_simd};
use crate::gemm::gemm_strided;

/// Query rows per job: the score block `[QUERY_BLOCK, N_kv]` stays in the core's cache for both GEMMs.
const QUERY_BLOCK: usize = 64;

/// Where one operand's rows lie in a host buffer: element `(batch, head, row, col)` is at
/// `offset + batch·batch_stride + head·head_stride + row·row_stride + col` (columns contiguous).
#[derive(Clone, Copy, Debug)]
pub struct Layout {
    /// Index of element (0, 0, 0, 0).
    pub offset: usize,
    /// Elements from one batch item to the next.
    pub batch_stride: usize,
    /// Elements from one head to the next.
    pub head_stride: usize,
    /// Elements from one row to the next.
    pub row_stride: usize,
}

impl Layout {
    /// A contiguous `[B, H, rows, cols]` tensor.
    pub fn contiguous(heads: usize, rows: usize, cols: usize) -> Self {
        Self { offset: 0, batch_stride: heads * rows * cols, head_stride: rows * cols, row_stride: cols }
    }

    fn at(&self, batch: usize, head: usize, row: usize) -> usize {
        self.offset + batch * self.batch_stride + head * self.head_stride + row * self.row_stride
    }
}

/// The shapes of one attention call: `batch × heads` independent problems of `queries` rows attending over `keys`
/// rows, head dimension `dim` (queries, keys and values alike), scores scaled by `scale`.
#[derive(Clone, Copy, Debug)]
pub struct Problem {
    /// Batch items B.
    pub batch: usize,
    /// Heads per item.
    pub heads: usize,
    /// Query rows N_q per (item, head).
    pub queries: usize,
    /// Key (and value) rows N_kv per (item, head).
    pub keys: usize,
    /// Head dimension d of queries, keys and values.
    pub dim: usize,
    /// The factor of Q·Kᵀ before the softmax (usually 1/√d).
    pub scale: f32,
}

/// `softmax(scale · Q·Kᵀ)·V` for every (batch, head), reading `q`, `k` and `v` from `data` through their layouts and
/// writing `out` through its layout (every output element is written).
pub fn attention_host(data: &[f32], [q, k, v]: [Layout; 3], out: &mut [f32], out_layout: Layout, p: Problem) {
    let blocks = p.queries.div_ceil(QUERY_BLOCK);
    let jobs: Vec<(usize, usize, usize)> =
        (0..p.batch).flat_map(|b| (0..p.heads).flat_map(move |h| (0..blocks).map(move |j| (b, h, j)))).collect();
    let results: Vec<Vec<f32>> = jobs
        .par_iter()
        .map(|&(b, h, j)| {
            let (r0, rows) = (j * QUERY_BLOCK, QUERY_BLOCK.min(p.queries - j * QUERY_BLOCK));
            attention_block(data, [q, k, v], b, h, r0, rows, p)
        })
        .collect();
    for (&(b, h, j), block) in jobs.iter().zip(results) {
        for (r, row) in block.chunks_exact(p.dim).enumerate() {
            let at = out_layout.at(b, h, j * QUERY_BLOCK + r);
            out[at..at + p.dim].copy_from_slice(row);
        }
    }
}

/// One block of `rows` queries from row `r0` of (batch `b`, head `h`): `[rows, dim]`, row-major.
#[allow(clippy::too_many_arguments)]
fn attention_block(
    data: &[f32],
    [q, k, v]: [Layout; 3],
    b: usize,
    h: usize,
    r0: usize,
    rows: usize,
    p: Problem,
) -> Vec<f32> {
    let n = p.keys;
    let mut scores = vec![0.0f32; rows * n];
    // S[i, j] = Σ_c Q[r0 + i, c]·K[j, c]
    gemm_strided(
        &mut scores,
        [rows, n, p.dim],
        (n, 1),
        (data, q.at(b, h, r0), q.row_stride, 1),
        (data, k.at(b, h, 0), 1, k.row_stride),
        false,
        gemm::Parallelism::None,
    );
    let mut sums = vec![0.0f32; rows];
    for (row, sum) in scores.chunks_exact_mut(n).zip(&mut sums) {
        *sum = softmax_numerators(row, p.scale);
    }
    let mut out = vec![0.0f32; rows * p.dim];
    // O[i, c] = Σ_j P[i, j]·V[j, c]
    gemm_strided(
        &mut out,
        [rows, p.dim, n],
        (p.dim, 1),
        (&scores, 0, n, 1),
        (data, v.at(b, h, 0), v.row_stride, 1),
        false,
        gemm::Parallelism::None,
    );
    for (row, sum) in out.chunks_exact_mut(p.dim).zip(sums) {
        let inv = 1.0 / sum;
        row.iter_mut().for_each(|o| *o *= inv);
    }
    out
}

wide_simd! {
/// `row ← e^{(row − max)·scale}` in place; returns the sum (the softmax's denominator).
fn softmax_numerators(row: &mut [f32], scale: f32) -> f32 {
    let max = row_max(row);
    row.iter_mut().for_each(|s| *s = exp_approx((*s - max) * scale));
    row_sum(row)
}
}

const LANES: usize = 8;

#[inline(always)]
fn row_max(row: &[f32]) -> f32 {
    let mut acc = [f32::NEG_INFINITY; LANES];
    let chunks = row.chunks_exact(LANES);
    let tail = chunks.remainder();
    for c in chunks {
        for (a, x) in acc.iter_mut().zip(c) {
            *a = a.max(*x);
        }
    }
    tail.iter().fold(acc.iter().copied().fold(f32::NEG_INFINITY, f32::max), |m, x| m.max(*x))
}

/// The sum of `row` in `LANES` running sums (a strict left-to-right sum runs one add at a time): vectorised, and the
/// same from run to run.
#[inline(always)]
pub(crate) fn row_sum(row: &[f32]) -> f32 {
    let mut acc = [0.0f32; LANES];
    let chunks = row.chunks_exact(LANES);
    let tail = chunks.remainder();
    for c in chunks {
        for (a, x) in acc.iter_mut().zip(c) {
            *a += x;
        }
    }
    acc.iter().sum::<f32>() + tail.iter().sum::<f32>()
}

/// `softmax(q·kᵀ/√dim)·v` for `q [B, H, Nq, dim]`, `k`, `v [B, H, Nk, dim]` (burn's `attention` without mask or
/// bias): the host kernel where no gradient is kept on a CPU backend, burn's op elsewhere.
pub fn attention(q: Tensor<4>, k: Tensor<4>, v: Tensor<4>) -> Tensor<4> {
    if !all_untracked_host(&[&q, &k, &v]) {
        return burn_attention(q, k, v, None, None, AttentionModuleOptions::default());
    }
    ran(Kernel::Attention);
    let ([batch, heads, queries, dim], [_, _, keys, _]) = (q.dims(), k.dims());
    let device = q.device();
    let data: Vec<f32> = [q, k, v].into_iter().flat_map(host_values).collect();
    let lq = Layout::contiguous(heads, queries, dim);
    let lk = Layout { offset: batch * heads * queries * dim, ..Layout::contiguous(heads, keys, dim) };
    let lv = Layout { offset: lk.offset + batch * heads * keys * dim, ..lk };
    let mut out = vec![0.0f32; batch * heads * queries * dim];
    let scale = 1.0 / (dim as f32).sqrt();
    attention_host(&data, [lq, lk, lv], &mut out, lq, Problem { batch, heads, queries, keys, dim, scale });
    Tensor::from_data(TensorData::new(out, [batch, heads, queries, dim]), &device)
}

/// Self-attention from a fused projection `qkv [B, N, 3D]` laid out (q | k | v), each split into `heads` heads of
/// D/heads (the ViT's `attn.qkv`, as the official reshape/permute splits it), to the merged heads `[B, N, D]`:
/// `softmax(q·kᵀ/√(D/heads))·v` per head. The host kernel reads and writes in place where no gradient is kept on a
/// CPU backend; elsewhere the split into heads and burn's op.
pub fn fused_self_attention(qkv: Tensor<3>, heads: usize) -> Tensor<3> {
    let [batch, n, three_d] = qkv.dims();
    let (d, device) = (three_d / 3, qkv.device());
    let dim = d / heads;
    if !all_untracked_host(&[&qkv]) {
        // [B, N, 3D] -> [B, N, 3, h, D/h] -> [3, B, h, N, D/h].
        let qkv = qkv.reshape([batch, n, 3, heads, dim]).permute([2, 0, 3, 1, 4]);
        let parts: Vec<Tensor<4>> = qkv.chunk(3, 0).into_iter().map(|t| t.squeeze_dim(0)).collect();
        let [q, k, v]: [Tensor<4>; 3] = parts.try_into().expect("qkv splits into three");
        let out = burn_attention(q, k, v, None, None, AttentionModuleOptions::default());
        return out.swap_dims(1, 2).reshape([batch, n, d]);
    }
    ran(Kernel::Attention);
    let data = host_values(qkv);
    let input =
        |part: usize| Layout { offset: part * d, batch_stride: n * three_d, head_stride: dim, row_stride: three_d };
    let out_layout = Layout { offset: 0, batch_stride: n * d, head_stride: dim, row_stride: d };
    let mut out = vec![0.0f32; batch * n * d];
    let scale = 1.0 / (dim as f32).sqrt();
    let problem = Problem { batch, heads, queries: n, keys: n, dim, scale };
    attention_host(&data, [input(0), input(1), input(2)], &mut out, out_layout, problem);
    Tensor::from_data(TensorData::new(out, [batch, n, d]), &device)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;

    fn f64_attention(q: &[f32], k: &[f32], v: &[f32], nq: usize, nk: usize, dim: usize) -> Vec<f64> {
        let scale = 1.0 / (dim as f64).sqrt();
        let mut out = vec![0.0; nq * dim];
        for i in 0..nq {
            let s: Vec<f64> = (0..nk)
                .map(|j| (0..dim).map(|c| q[i * dim + c] as f64 * k[j * dim + c] as f64).sum::<f64>() * scale)
                .collect();
            let m = s.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let e: Vec<f64> = s.iter().map(|x| (x - m).exp()).collect();
            let z: f64 = e.iter().sum();
            for c in 0..dim {
                out[i * dim + c] = (0..nk).map(|j| e[j] * v[j * dim + c] as f64).sum::<f64>() / z;
            }
        }
        out
    }

    #[test]
    fn attention_matches_a_float64_reference_and_burns_op() {
        let device = Device::flex();
        let mut rng = crate::test_support::Rng::new(5);
        // Query count above one block and not a multiple of it; keys ≠ queries (cross-attention).
        let (b, h, nq, nk, dim) = (2, 3, 70, 45, 16);
        let q = rng.tensor([b, h, nq, dim], -2.0, 2.0, &device);
        let k = rng.tensor([b, h, nk, dim], -2.0, 2.0, &device);
        let v = rng.tensor([b, h, nk, dim], -1.0, 1.0, &device);
        let before = crate::host_runs(Kernel::Attention);
        let got = crate::test_support::to_vec(&attention(q.clone(), k.clone(), v.clone()));
        assert_eq!(crate::host_runs(Kernel::Attention), before + 1, "the host kernel ran");
        let burn = crate::test_support::to_vec(&burn_attention(
            q.clone(),
            k.clone(),
            v.clone(),
            None,
            None,
            AttentionModuleOptions::default(),
        ));
        let (qv, kv, vv) =
            (crate::test_support::to_vec(&q), crate::test_support::to_vec(&k), crate::test_support::to_vec(&v));
        for p in 0..b * h {
            let want = f64_attention(
                &qv[p * nq * dim..][..nq * dim],
                &kv[p * nk * dim..][..nk * dim],
                &vv[p * nk * dim..][..nk * dim],
                nq,
                nk,
                dim,
            );
            for (i, w) in want.iter().enumerate() {
                let at = p * nq * dim + i;
                assert!((got[at] as f64 - w).abs() < 1e-5, "problem {p} element {i}: {} vs {w}", got[at]);
                assert!((burn[at] - got[at]).abs() < 1e-5, "burn's op: {} vs {}", burn[at], got[at]);
            }
        }
    }

    #[test]
    fn the_fused_projection_is_read_in_place() {
        let device = Device::flex();
        let mut rng = crate::test_support::Rng::new(8);
        let (b, n, heads, dim) = (2, 67, 4, 8);
        let d = heads * dim;
        let qkv = rng.tensor([b, n, 3 * d], -2.0, 2.0, &device);
        let before = crate::host_runs(Kernel::Attention);
        let got = crate::test_support::to_vec(&fused_self_attention(qkv.clone(), heads));
        assert_eq!(crate::host_runs(Kernel::Attention), before + 1, "the host kernel ran");
        // The same through an explicit split into heads and burn's op.
        let split = qkv.clone().reshape([b, n, 3, heads, dim]).permute([2, 0, 3, 1, 4]);
        let parts: Vec<Tensor<4>> = split.chunk(3, 0).into_iter().map(|t| t.squeeze_dim(0)).collect();
        let [q, k, v]: [Tensor<4>; 3] = parts.try_into().unwrap();
        let want = burn_attention(q, k, v, None, None, AttentionModuleOptions::default());
        let want = crate::test_support::to_vec(&want.swap_dims(1, 2).reshape([b, n, d]));
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() < 1e-5, "{g} vs {w}");
        }
        // Tracked (a gradient kept): burn's ops, the same values.
        let tracked = qkv.clone().autodiff().require_grad();
        let burns = crate::test_support::to_vec(&fused_self_attention(tracked, heads));
        assert_eq!(crate::host_runs(Kernel::Attention), before + 1, "tracked: burn's ops");
        for (g, w) in burns.iter().zip(&want) {
            assert!((g - w).abs() < 1e-5, "{g} vs {w}");
        }
    }
}
