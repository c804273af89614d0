//! Convolutions as one pixel-major GEMM on the CPU backends, for inference.
//!
//! flex lowers a convolution to tiles of 512 output pixels, each an NHWC im2col followed by a GEMM with the
//! *output channels* as its rows and a scattered write-back. With the few output channels of the network's
//! full-resolution layers (MDR's fine stages, the FPN's first level, the regulariser's input) that GEMM is starved and
//! the copies dominate: `docs/BENCHMARKS.md` measures 0.7–13 GMAC/s there against 36 for a square matmul.
//!
//! Here the column matrix of a band of output rows is gathered in NCHW order (each column is a shifted copy of one
//! input row: plain memcpy) and multiplied with the *pixels* as the GEMM's rows,
//! `cols [P, C·taps] × Wᵀ [C·taps, C_out]`, in bands of output rows that stay in cache, each band's product copied
//! into the NCHW output as `C_out` contiguous runs. 1×1 convolutions stay with flex's own single GEMM.
//!
//! Only where it pays: on the flex and ndarray devices, f32, `groups = 1`, no dilation, explicit or no padding.
//! On flex, every such convolution, strided or not, and the transposed ones go through [`crate::flex_autodiff`]'s
//! ops (this lowering and its adjoint, each with its own backward pass, reading flex's buffers in place), tracked or
//! not; on ndarray, everything where no gradient is needed (inference, the frozen DFM during training) through the
//! tensor-to-host copy here. Everything else — the GPU backends, ndarray's trained layers and transposed
//! convolutions — runs burn's own convolution, so results and gradients there are unchanged.

use std::cell::RefCell;

use burn::module::Param;
use burn::nn::conv::{Conv2d, Conv3d, ConvTranspose3d};
use burn::nn::{PaddingConfig2d, PaddingConfig3d};
use burn::tensor::ops::ConvOptions;
use burn::tensor::{Tensor, TensorData};
use rayon::prelude::*;

use gemm::Parallelism;

use crate::dispatch::{Kernel, Placement, ran};
use crate::gemm::gemm_strided;
use crate::transpose::interleave_channels;

/// Target size of one band's column matrix (1 MiB of f32, at least one output row): small enough to stay in cache
/// between the gather and the GEMM, large enough for the GEMM's rows.
const BAND_COLUMN_ELEMENTS: usize = 256 << 10;

/// A convolution module that runs through the pixel-major lowering where it pays and through burn's kernel
/// elsewhere.
pub trait Convolve<const D: usize> {
    /// Same result as the module's `forward`, up to float summation order.
    fn convolve(&self, x: Tensor<D>) -> Tensor<D>;
}

impl Convolve<4> for Conv2d {
    fn convolve(&self, x: Tensor<4>) -> Tensor<4> {
        let y = conv2d_module(self, x);
        count_macs(&y, &self.weight.dims());
        y
    }
}

impl Convolve<5> for Conv3d {
    fn convolve(&self, x: Tensor<5>) -> Tensor<5> {
        let y = conv3d(self, x);
        count_macs(&y, &self.weight.dims());
        y
    }
}

impl Convolve<5> for ConvTranspose3d {
    /// On flex through [`crate::flex_autodiff`]'s op (where `groups = 1`, no dilation); burn's elsewhere.
    fn convolve(&self, x: Tensor<5>) -> Tensor<5> {
        let (weight, bias) = (self.weight.val(), self.bias.as_ref().map(Param::val));
        let (stride, padding, padding_out) = (self.stride, self.padding, self.padding_out);
        let takes = crate::flex_autodiff::takes_transpose(
            &x,
            &weight,
            self.groups,
            &stride,
            &self.dilation,
            &padding,
            &padding_out,
        );
        // Each input value meets every weight of its input channel: C_out/groups · taps MACs.
        let [_, per_input @ ..] = self.weight.dims();
        let macs = x.shape().num_elements() * per_input.iter().product::<usize>();
        let y = if takes {
            crate::flex_autodiff::host_conv_transpose(x, weight, bias, stride, padding, padding_out)
        } else {
            self.forward(x)
        };
        crate::profile::count_conv(macs as u64);
        y
    }
}

/// burn's kernel or the lowering, as `lowering_pays` decides.
fn conv2d_module(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    let padding = match conv.padding {
        PaddingConfig2d::Valid => [(0, 0); 2],
        PaddingConfig2d::Explicit(top, left, bottom, right) => [(top, bottom), (left, right)],
        PaddingConfig2d::Same => return conv.forward(x),
    };
    let options = ConvOptions::new_with_padding(conv.stride, padding, conv.dilation, conv.groups);
    conv2d_uncounted(x, conv.weight.val(), conv.bias.as_ref().map(Param::val), options)
}

/// burn's functional `conv2d` through the lowering where it pays, its MACs counted for [`crate::profile`]:
/// `x [N, C_in, H, W]`, `weight [C_out, C_in/groups, kh, kw]`, `bias [C_out]` → `[N, C_out, H_out, W_out]`.
pub fn conv2d(x: Tensor<4>, weight: Tensor<4>, bias: Option<Tensor<1>>, options: ConvOptions<2>) -> Tensor<4> {
    let dims = weight.dims();
    let y = conv2d_uncounted(x, weight, bias, options);
    count_macs(&y, &dims);
    y
}

fn conv2d_uncounted(x: Tensor<4>, weight: Tensor<4>, bias: Option<Tensor<1>>, options: ConvOptions<2>) -> Tensor<4> {
    let [c_out, _, kh, kw] = weight.dims();
    let padding = options.padding;
    if crate::flex_autodiff::takes(&x, &weight, options.groups, &options.stride, &options.dilation, &padding) {
        return crate::flex_autodiff::host_conv(x, weight, bias, options.stride, padding);
    }
    if !lowering_pays(&x, &weight, bias.as_ref(), options.groups, &options.dilation)
        || is_pointwise(&[kh, kw], &options.stride)
    {
        return burn::tensor::module::conv2d(x, weight, bias, options);
    }
    let [n, c, h, w] = x.dims();
    let geometry = ConvGeometry {
        input: [n, c, 1, h, w],
        kernel: [c_out, 1, kh, kw],
        stride: [1, options.stride[0], options.stride[1]],
        padding: [(0, 0), padding[0], padding[1]],
    };
    let device = x.device();
    let (out, [_, _, _, oh, ow]) = run_lowered(x, weight, bias, &geometry);
    Tensor::from_data(TensorData::new(out, [n, c_out, oh, ow]), &device)
}

/// burn's kernel or the lowering, as `lowering_pays` decides.
fn conv3d(conv: &Conv3d, x: Tensor<5>) -> Tensor<5> {
    let padding = match conv.padding {
        PaddingConfig3d::Valid => [(0, 0); 3],
        PaddingConfig3d::Explicit(d, h, w) => [(d, d), (h, h), (w, w)],
        PaddingConfig3d::Same => return conv.forward(x),
    };
    let (weight, bias) = (conv.weight.val(), conv.bias.as_ref().map(Param::val));
    if crate::flex_autodiff::takes(&x, &weight, conv.groups, &conv.stride, &conv.dilation, &padding) {
        return crate::flex_autodiff::host_conv(x, weight, bias, conv.stride, padding);
    }
    if !lowering_pays(&x, &weight, bias.as_ref(), conv.groups, &conv.dilation)
        || is_pointwise(&conv.kernel_size, &conv.stride)
    {
        return conv.forward(x);
    }
    let [c_out, _, kd, kh, kw] = weight.dims();
    let geometry = ConvGeometry { input: x.dims(), kernel: [c_out, kd, kh, kw], stride: conv.stride, padding };
    let device = x.device();
    let (out, shape) = run_lowered(x, weight, bias, &geometry);
    Tensor::from_data(TensorData::new(out, shape), &device)
}

/// MACs of a convolution for [`crate::profile`], from its output `y` and its weight `[C_out, C_in/groups, k…]`:
/// every output value is `C_in/groups · taps` multiply–accumulates.
pub(crate) fn count_macs<const D: usize>(y: &Tensor<D>, weight: &[usize; D]) {
    let per_output: usize = weight[1..].iter().product();
    crate::profile::count_conv((y.shape().num_elements() * per_output) as u64);
}

/// Whether to lower: untracked f32 on a CPU backend ([`Placement::untracked_host`]) for the input, the weight and
/// the bias, `groups = 1`, no dilation.
fn lowering_pays<const D: usize, const K: usize>(
    x: &Tensor<D>,
    weight: &Tensor<D>,
    bias: Option<&Tensor<1>>,
    groups: usize,
    dilation: &[usize; K],
) -> bool {
    groups == 1
        && dilation.iter().all(|&d| d == 1)
        && Placement::of(x).untracked_host()
        && Placement::of(weight).untracked_host()
        && bias.is_none_or(|b| Placement::of(b).untracked_host())
}

/// 1×1 stride-1 convolutions: flex runs them as one GEMM already (measured faster than the lowering's bands).
fn is_pointwise<const K: usize>(kernel: &[usize; K], stride: &[usize; K]) -> bool {
    kernel.iter().chain(stride).all(|&v| v == 1)
}

/// Reads the operands as host slices (`into_data`: a copy on flex, where the input is aligned anew), runs the
/// lowering and returns the output and its shape.
fn run_lowered<const D: usize>(
    x: Tensor<D>,
    weight: Tensor<D>,
    bias: Option<Tensor<1>>,
    geometry: &ConvGeometry,
) -> (Vec<f32>, [usize; 5]) {
    ran(Kernel::LoweredConvolution);
    let (x, weight, bias) = (x.into_data(), weight.into_data(), bias.map(Tensor::into_data));
    fn slice(d: &TensorData) -> &[f32] {
        d.as_slice::<f32>().expect("f32, checked by lowering_pays")
    }
    conv3d_pixel_major(slice(&x), slice(&weight), bias.as_ref().map(slice), geometry)
}

/// Shapes of one convolution: `input` `[N, C_in, D, H, W]`, `kernel` `[C_out, kd, kh, kw]` (the weight is
/// `[C_out, C_in, kd, kh, kw]`), and per spatial axis the stride and the `(before, after)` zero padding.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvGeometry {
    /// `[N, C_in, D, H, W]`.
    pub input: [usize; 5],
    /// `[C_out, kd, kh, kw]`.
    pub kernel: [usize; 4],
    /// Stride along D, H, W.
    pub stride: [usize; 3],
    /// Zero padding `(before, after)` along D, H, W.
    pub padding: [(usize, usize); 3],
}

impl ConvGeometry {
    /// `[D_out, H_out, W_out]`.
    pub fn output(&self) -> [usize; 3] {
        let [_, _, d, h, w] = self.input;
        let [_, kd, kh, kw] = self.kernel;
        let size = |len: usize, k: usize, (a, b): (usize, usize), s: usize| (len + a + b - k) / s + 1;
        [
            size(d, kd, self.padding[0], self.stride[0]),
            size(h, kh, self.padding[1], self.stride[1]),
            size(w, kw, self.padding[2], self.stride[2]),
        ]
    }
}

/// The convolution of `x` (`[N, C_in, D, H, W]`, contiguous f32) with `weight` (`[C_out, C_in, kd, kh, kw]`) and
/// `bias` (`[C_out]`) → the output `[N, C_out, D_out, H_out, W_out]` and its shape.
///
/// # Panics
/// If the slices' lengths do not match `geometry` (a programming error: the modules pass their own shapes).
pub fn conv3d_pixel_major(
    x: &[f32],
    weight: &[f32],
    bias: Option<&[f32]>,
    geometry: &ConvGeometry,
) -> (Vec<f32>, [usize; 5]) {
    let [n, c_in, d, h, w] = geometry.input;
    let [c_out, kd, kh, kw] = geometry.kernel;
    let [od, oh, ow] = geometry.output();
    let taps = kd * kh * kw;
    let k = c_in * taps;
    assert!(kd <= d + geometry.padding[0].0 + geometry.padding[0].1, "kernel deeper than the padded input");
    assert_eq!(x.len(), n * c_in * d * h * w, "input length");
    assert_eq!(weight.len(), c_out * k, "weight length");
    let pixels = od * oh * ow;
    if let Some(bias) = bias {
        assert_eq!(bias.len(), c_out, "bias length");
    }
    let mut out = vec![0.0f32; n * c_out * pixels];
    // Bands of whole output rows (one row = W_out pixels at one (z, y)), in parallel: each gathers its columns into
    // a buffer that stays in cache, multiplies, and copies its `C_out` output runs into place.
    let rows = od * oh;
    let band_rows = (BAND_COLUMN_ELEMENTS / (k * ow).max(1)).clamp(1, rows);
    let band_pixels = band_rows * ow;
    let bands = rows.div_ceil(band_rows);
    for (b, out_b) in out.chunks_exact_mut(c_out * pixels).enumerate() {
        let x_b = &x[b * c_in * d * h * w..(b + 1) * c_in * d * h * w];
        // targets[band][co]: the band's run of output plane `co` (disjoint borrows, so the bands can run at once).
        let mut targets: Vec<Vec<&mut [f32]>> = (0..bands).map(|_| Vec::with_capacity(c_out)).collect();
        for plane in out_b.chunks_exact_mut(pixels) {
            for (band, run) in plane.chunks_mut(band_pixels).enumerate() {
                targets[band].push(run);
            }
        }
        targets.into_par_iter().enumerate().for_each(|(band, mut planes)| {
            let row0 = band * band_rows;
            let m = band_rows.min(rows - row0) * ow;
            with_scratch([k * m, c_out * m], |[columns, product]| {
                gather_columns(columns, x_b, geometry, row0, m / ow);
                gemm_into(product, m, 0, m, columns, m, weight, k, c_out, bands == 1);
                for (co, (run, result)) in planes.iter_mut().zip(product.chunks_exact(m)).enumerate() {
                    match bias {
                        Some(bias) => run.iter_mut().zip(result).for_each(|(o, &r)| *o = r + bias[co]),
                        None => run.copy_from_slice(result),
                    }
                }
            });
        });
    }
    (out, [n, c_out, od, oh, ow])
}

/// Most partial sums of a weight gradient. Their number and shares of the output rows follow from the shapes alone,
/// not the thread count; each sums its share in order and they are added up in order at the end, so the gradient is
/// the same from run to run (a rayon `fold` splits where threads steal work, and each split starts its own sum).
const WEIGHT_GRAD_LANES: usize = 16;

/// ∂L/∂W of the convolution of `x` (`[N, C_in, D, H, W]`) whose output gradient is `grad`
/// (`[N, C_out, D_out, H_out, W_out]`): `[C_out, C_in·taps]`, the weight's own layout. Stride 1 through
/// [`weight_grad_shifted`] (no column matrix), other strides through [`weight_grad_banded`]; both sum in a fixed
/// order ([`WEIGHT_GRAD_LANES`]).
///
/// # Panics
/// If the slices' lengths do not match `geometry`.
pub fn conv3d_weight_grad_pixel_major(x: &[f32], grad: &[f32], geometry: &ConvGeometry) -> Vec<f32> {
    let [n, c_in, d, h, w] = geometry.input;
    let c_out = geometry.kernel[0];
    assert_eq!(x.len(), n * c_in * d * h * w, "input length");
    assert_eq!(grad.len(), n * c_out * geometry.output().iter().product::<usize>(), "output gradient length");
    if geometry.stride == [1; 3] {
        weight_grad_shifted(x, grad, geometry)
    } else {
        weight_grad_banded(x, grad, geometry)
    }
}

/// Fewest pixels (of the padded width) per lane of [`weight_grad_shifted`] where the image has them.
const LANE_PIXELS: usize = 2048;

/// Values of one run's pixel-major copies in [`weight_grad_shifted`] (1 MiB of f32, at least one output row): they
/// stay in cache between the copy and the GEMMs.
const RUN_ELEMENTS: usize = 256 << 10;

/// The stride-1 weight gradient without a column matrix. Copied pixel-major, with the input zero-padded
/// (`[H_p, W_p, C_in]` per depth slice) and the output gradient on rows of the padded width (`[H_out, W_p, C_out]`,
/// zeros past `W_out`), a run of output rows is one run `q` of that layout, and the input that a tap row
/// `(dz, dy)` reads for it is the same run shifted by a constant, its `kw` taps side by side:
/// `dW[co, (dz, dy, dx, ci)] += Σ_q grad[q, co] · x[q + shift(dz, dy) + dx, ci]`, one GEMM per tap row whose
/// operands are packed without a transpose (the second one's rows overlap). The column matrix it replaces was
/// `taps` times the input, gathered and then transposed by the GEMM's packing. Runs of rows are copied and
/// multiplied one at a time, in cache.
fn weight_grad_shifted(x: &[f32], grad: &[f32], g: &ConvGeometry) -> Vec<f32> {
    let [n, c_in, d, h, w] = g.input;
    let [c_out, kd, kh, kw] = g.kernel;
    let [od, oh, ow] = g.output();
    let taps = kd * kh * kw;
    let [(pd, _), (ph, _), (pw, _)] = g.padding;
    let wp = ow + kw - 1;
    if od * oh * ow == 0 {
        return vec![0.0; c_out * c_in * taps];
    }
    let rows = od * oh;
    // Lanes of at least LANE_PIXELS pixels: each GEMM adds its product into the lane's sum, which costs as much as
    // the product itself when the run is short (measured 2× slower at 64×80, 192 channels, with 16 lanes).
    let lane_rows = rows.div_ceil((rows * wp).div_ceil(LANE_PIXELS).clamp(1, WEIGHT_GRAD_LANES));
    // Output rows per run: its input rows (run + kh − 1 per tap depth) and gradient rows within RUN_ELEMENTS.
    let per_row = (kd * c_in + c_out) * wp;
    let run_rows = (RUN_ELEMENTS.saturating_sub(kd * (kh - 1) * c_in * wp) / per_row).max(1);
    // The sum in the tap-row-major layout, [C_out, (dz, dy, dx, ci)] or its transpose [(dz, dy, dx, ci), C_out]:
    // gemm's micro-kernels run down its destination's columns in multiples of 16 values, so the layout that puts the
    // longer side there, unless both are long. Measured (temporary harness, 2 threads, this machine's AVX-512):
    // 1 → 16 channels 7×7 at 512×640 9.8 → 4.8 ms and 48 → 48 at 128×160 2.9 → 2.7 ms with the transpose, 16 → 16 3×3
    // at 512×640 5.8 against 9.5 ms and 64 → 8 16.0 against 40.7 ms without.
    let by_column = c_out >= 48 || c_out >= kw * c_in;
    let (row_step, dst_strides) = if by_column { (c_out, (1, c_out)) } else { (1, (taps * c_in, 1)) };
    let sum = sum_in_lanes(n, rows, lane_rows, c_out * taps * c_in, |b, lane, acc| {
        let x_b = &x[b * c_in * d * h * w..][..c_in * d * h * w];
        let grad_b = &grad[b * c_out * od * oh * ow..][..c_out * od * oh * ow];
        let (mut row, last) = (lane.start, lane.end);
        while row < last {
            // A run of rows within one output depth slice z (the shift is constant only there).
            let (z, y0) = (row / oh, row % oh);
            let run = (last - row).min(oh - y0).min(run_rows);
            let in_rows = run + kh - 1;
            with_scratch([kd * in_rows * wp * c_in, run * wp * c_out], |[xs, gs]| {
                for (dz, slab) in xs.chunks_exact_mut(in_rows * wp * c_in).enumerate() {
                    for (r, out) in slab.chunks_exact_mut(wp * c_in).enumerate() {
                        let (iz, iy) = ((z + dz).checked_sub(pd), (y0 + r).checked_sub(ph));
                        pixel_major_row(out, x_b, [c_in, d, h, w], iz.zip(iy), pw);
                    }
                }
                for (r, out) in gs.chunks_exact_mut(wp * c_out).enumerate() {
                    pixel_major_row(out, grad_b, [c_out, od, oh, ow], Some((z, y0 + r)), 0);
                }
                let len = (run - 1) * wp + ow;
                // The sum is row-major, so `gemm` runs the transposed product, kw·C_in rows by C_out: its
                // 48-row micro-kernels at C_in = 16 (with the operands the other way round, 16-row ones: 1.7×
                // slower measured).
                for (dz, dy) in (0..kd).flat_map(|dz| (0..kh).map(move |dy| (dz, dy))) {
                    gemm_strided(
                        &mut acc[(dz * kh + dy) * kw * c_in * row_step..],
                        [c_out, kw * c_in, len],
                        dst_strides,
                        (gs, 0, 1, c_out),
                        (xs, (dz * in_rows + dy) * wp * c_in, c_in, 1),
                        true,
                        Parallelism::None,
                    );
                }
            });
            row += run;
        }
    });
    // [C_out, taps, C_in] (or [taps, C_in, C_out]) → [C_out, C_in, taps].
    let mut dw = vec![0.0f32; c_out * c_in * taps];
    for (i, &v) in sum.iter().enumerate() {
        let (co, t, ci) = if by_column {
            (i % c_out, i / (c_in * c_out), i / c_out % c_in)
        } else {
            (i / (taps * c_in), i / c_in % taps, i % c_in)
        };
        dw[(co * c_in + ci) * taps + t] = v;
    }
    dw
}

/// Writes row `(z, y)` of the channel-major `src` `[C, D, H, W]` pixel-major into `out` `[W_p, C]` at pixel
/// `before`, zeros elsewhere (every value of `out` is written); all zeros where the row is `None` or outside
/// `src` (the padding).
fn pixel_major_row(out: &mut [f32], src: &[f32], [c, d, h, w]: [usize; 4], row: Option<(usize, usize)>, before: usize) {
    let Some((z, y)) = row.filter(|&(z, y)| z < d && y < h) else {
        out.fill(0.0);
        return;
    };
    out[..before * c].fill(0.0);
    out[(before + w) * c..].fill(0.0);
    interleave_channels(&mut out[before * c..(before + w) * c], src, c, w, d * h * w, (z * h + y) * w);
}

/// The weight gradient of any stride: per band of output rows, the same column matrix as the forward pass,
/// `Σ_p grad[co, p] · cols[k, p]` as one GEMM, summed over the bands (a fixed share of them per lane) and the batch.
fn weight_grad_banded(x: &[f32], grad: &[f32], geometry: &ConvGeometry) -> Vec<f32> {
    let [n, c_in, d, h, w] = geometry.input;
    let [c_out, kd, kh, kw] = geometry.kernel;
    let [od, oh, ow] = geometry.output();
    let k = c_in * kd * kh * kw;
    let pixels = od * oh * ow;
    let rows = od * oh;
    if pixels == 0 {
        return vec![0.0; c_out * k];
    }
    let band_rows = (BAND_COLUMN_ELEMENTS / (k * ow).max(1)).clamp(1, rows);
    let bands = rows.div_ceil(band_rows);
    sum_in_lanes(n, bands, bands.div_ceil(WEIGHT_GRAD_LANES), c_out * k, |b, lane, acc| {
        let x_b = &x[b * c_in * d * h * w..][..c_in * d * h * w];
        let grad_b = &grad[b * c_out * pixels..][..c_out * pixels];
        for band in lane {
            let row0 = band * band_rows;
            let m = band_rows.min(rows - row0) * ow;
            with_scratch([k * m, 0], |[columns, _]| {
                gather_columns(columns, x_b, geometry, row0, m / ow);
                gemm_accumulate_weight_grad(acc, grad_b, pixels, row0 * ow, m, columns, k, c_out);
            });
        }
    })
}

/// A weight gradient's sum in fixed lanes ([`WEIGHT_GRAD_LANES`]): `jobs` (rows or bands) cut into lanes of
/// `per_lane`, each lane's `len` values summed by `add(item, lane's jobs, sum)` for every batch item in order, the
/// lanes in parallel, then added up in order.
fn sum_in_lanes(
    items: usize,
    jobs: usize,
    per_lane: usize,
    len: usize,
    add: impl Fn(usize, std::ops::Range<usize>, &mut [f32]) + Sync,
) -> Vec<f32> {
    let mut lanes = vec![vec![0.0f32; len]; jobs.div_ceil(per_lane)];
    for item in 0..items {
        lanes.par_iter_mut().enumerate().for_each(|(lane, acc)| {
            add(item, lane * per_lane..((lane + 1) * per_lane).min(jobs), acc);
        });
    }
    let mut lanes = lanes.into_iter();
    let first = lanes.next().expect("at least one lane");
    lanes.fold(first, |mut a, b| {
        a.iter_mut().zip(&b).for_each(|(a, b)| *a += b);
        a
    })
}

/// ∂L/∂x of the convolution whose output gradient is `grad` (`[N, C_out, D_out, H_out, W_out]`), for any stride:
/// `[N, C_in, D, H, W]`, the adjoint of [`conv3d_pixel_major`] without its bias. At stride 1 through
/// [`input_grad_shifted`] (no column matrix) from [`SHIFTED_INPUT_GRAD_CHANNELS`] output channels, below that as
/// the forward lowering of ∂L/∂y with the flipped, transposed kernel ([`input_grad_lowered`]); other strides through
/// [`input_grad_scattered`].
///
/// # Panics
/// If the slices' lengths do not match `geometry`, or, at stride 1, a padding is not below its kernel.
pub fn conv3d_input_grad_pixel_major(grad: &[f32], weight: &[f32], geometry: &ConvGeometry) -> Vec<f32> {
    let [n, c_in, ..] = geometry.input;
    let [c_out, kd, kh, kw] = geometry.kernel;
    assert_eq!(grad.len(), n * c_out * geometry.output().iter().product::<usize>(), "output gradient length");
    assert_eq!(weight.len(), c_out * c_in * kd * kh * kw, "weight length");
    match (geometry.stride == [1; 3], c_out >= SHIFTED_INPUT_GRAD_CHANNELS) {
        (true, true) => input_grad_shifted(grad, weight, geometry),
        (true, false) => input_grad_lowered(grad, weight, geometry),
        (false, _) => input_grad_scattered(grad, weight, geometry),
    }
}

/// The stride-1 input gradient as a forward convolution: `grad` with the flipped, transposed kernel
/// (`W'[ci, co, t] = W[co, ci, taps − 1 − t]`) and padding `k − 1 − p`, through [`conv3d_pixel_major`].
fn input_grad_lowered(grad: &[f32], weight: &[f32], g: &ConvGeometry) -> Vec<f32> {
    let [n, c_in, ..] = g.input;
    let [c_out, kd, kh, kw] = g.kernel;
    let [od, oh, ow] = g.output();
    let taps = kd * kh * kw;
    let flipped = flipped_kernel(weight, [c_in, taps], |co, ci, t| (ci * c_out + co) * taps + t);
    let k = [kd, kh, kw];
    let back = std::array::from_fn(|i| (k[i] - 1 - g.padding[i].0, k[i] - 1 - g.padding[i].1));
    let gx = ConvGeometry { input: [n, c_out, od, oh, ow], kernel: [c_in, kd, kh, kw], stride: [1; 3], padding: back };
    conv3d_pixel_major(grad, &flipped, None, &gx).0
}

/// The kernel `weight` `[C_out, C_in, taps]` (given C_in and taps) with its taps reversed, value `(co, ci, t')` (`t' = taps − 1 − t`) at
/// `at(co, ci, t')`: the input gradient's kernel, in the layout its caller multiplies with.
fn flipped_kernel(weight: &[f32], [c_in, taps]: [usize; 2], at: impl Fn(usize, usize, usize) -> usize) -> Vec<f32> {
    let mut flipped = vec![0.0f32; weight.len()];
    for (i, &v) in weight.iter().enumerate() {
        let (co, ci, t) = (i / (c_in * taps), i / taps % c_in, i % taps);
        flipped[at(co, ci, taps - 1 - t)] = v;
    }
    flipped
}

/// Fewest output-gradient channels for [`input_grad_shifted`]: its GEMMs sum over `C_out` alone, and below 16
/// channels the forward lowering's longer sums (`C_out·taps`) ran faster (measured with a temporary harness: 64 → 8
/// channels at 512×640 43 ms lowered against 49 ms shifted, 16 → 16 15.6 against 13.5 ms).
const SHIFTED_INPUT_GRAD_CHANNELS: usize = 16;

/// The stride-1 input gradient without a column matrix: the correlation of the output gradient, zero-padded by
/// `k − 1 − p` before, with the flipped kernel. A run of input rows is copied channel-major on rows of the padded
/// width (`[C_out, kd, run + kh − 1, W_p]`, `W_p = W + kw − 1`, plain row copies); in that layout the gradient a tap
/// `(dz, dy, dx)` reads for the whole run is one run shifted by a constant, so each tap is one GEMM,
/// `dx[ci, q] += Σ_co grad[co, q + shift(dz, dy, dx)] · W[co, ci, k − 1 − (dz, dy, dx)]`, into the run's
/// channel-major planes, whose first `W` values per row are then copied out. The runs write disjoint rows of `dx`,
/// so they run in parallel and each value is summed in the same order on any thread count. The forward lowering it
/// replaces gathered `taps` copies of the gradient: the 7×7 encoders' input gradients ran at 10–40 GMAC/s there and
/// 2× faster here (temporary harness, 1, 2, 4 → 16 channels at 512×640).
fn input_grad_shifted(grad: &[f32], weight: &[f32], g: &ConvGeometry) -> Vec<f32> {
    let [n, c_in, d, h, w] = g.input;
    let [c_out, kd, kh, kw] = g.kernel;
    let [od, oh, ow] = g.output();
    let taps = kd * kh * kw;
    let [(pd, _), (ph, _), (pw, _)] = g.padding;
    let k = [kd, kh, kw];
    assert!(g.padding.iter().zip(k).all(|(&(a, b), k)| a < k && b < k), "padding below the kernel");
    let (qd, qh, qw) = (kd - 1 - pd, kh - 1 - ph, kw - 1 - pw);
    let wp = w + kw - 1;
    let mut dx = vec![0.0f32; n * c_in * d * h * w];
    if dx.is_empty() {
        return dx;
    }
    // The flipped kernel per tap, [taps, C_out, C_in]: the GEMMs' right operands.
    let flipped = flipped_kernel(weight, [c_in, taps], |co, ci, t| (t * c_out + co) * c_in + ci);
    // Input rows per run: its gradient rows (run + kh − 1 per tap depth) and its output planes within RUN_ELEMENTS,
    // and at least 8 runs per item where the image has the rows, so that the threads share the work.
    let per_row = (kd * c_out + c_in) * wp;
    let budget = (RUN_ELEMENTS.saturating_sub(kd * (kh - 1) * c_out * wp) / per_row).max(1);
    let run_rows = budget.min(h.div_ceil(8usize.div_ceil(d))).max(1);
    let runs_per_slice = h.div_ceil(run_rows);
    // targets[run]: the run's rows of each of dx's C_in planes (item b, depth slice z, rows y0..), disjoint.
    let mut targets: Vec<Vec<&mut [f32]>> = (0..n * d * runs_per_slice).map(|_| Vec::with_capacity(c_in)).collect();
    for (i, slice_plane) in dx.chunks_exact_mut(h * w).enumerate() {
        // i = (b·C_in + ci)·D + z.
        let (b, z) = (i / (c_in * d), i % d);
        for (r, rows) in slice_plane.chunks_mut(run_rows * w).enumerate() {
            targets[(b * d + z) * runs_per_slice + r].push(rows);
        }
    }
    targets.into_par_iter().enumerate().for_each(|(run_index, mut planes)| {
        let (b, z, y0) =
            (run_index / (d * runs_per_slice), run_index / runs_per_slice % d, run_index % runs_per_slice * run_rows);
        let run = run_rows.min(h - y0);
        let in_rows = run + kh - 1;
        let (slab, channel) = (in_rows * wp, kd * in_rows * wp);
        let grad_b = &grad[b * c_out * od * oh * ow..][..c_out * od * oh * ow];
        let (len, out_len) = ((run - 1) * wp + w, run * wp);
        with_scratch([c_out * channel, c_in * out_len], |[gs, out]| {
            for (i, row) in gs.chunks_exact_mut(wp).enumerate() {
                // row = gs[co][dz][r]: gradient row (z + dz − qd, y0 + r − qh) of channel co at pixel qw, zeros
                // around it (one channel: `pixel_major_row` is a plain copy).
                let (co, dz, r) = (i / (kd * in_rows), i / in_rows % kd, i % in_rows);
                let (iz, iy) = ((z + dz).checked_sub(qd), (y0 + r).checked_sub(qh));
                let channel_plane = &grad_b[co * od * oh * ow..][..od * oh * ow];
                pixel_major_row(row, channel_plane, [1, od, oh, ow], iz.zip(iy), qw);
            }
            for t in 0..taps {
                let (dz, dy, dxx) = (t / (kh * kw), t / kw % kh, t % kw);
                gemm_strided(
                    out,
                    [len, c_in, c_out],
                    (1, out_len),
                    (gs, dz * slab + dy * wp + dxx, 1, channel),
                    (&flipped, t * c_out * c_in, c_in, 1),
                    t > 0,
                    Parallelism::None,
                );
            }
            for (dst, src) in planes.iter_mut().zip(out.chunks_exact(out_len)) {
                for (dst_row, src_row) in dst.chunks_exact_mut(w).zip(src.chunks_exact(wp)) {
                    dst_row.copy_from_slice(&src_row[..w]);
                }
            }
        });
    });
    dx
}

/// The input gradient of any stride. Per band of output rows, the
/// column matrix's gradient `Wᵀ · grad` (one GEMM) is scattered back onto the input (col2im, the adjoint of the
/// forward pass's gather). The bands run one after the other (neighbouring bands share input rows); each band's
/// scatter runs in parallel over the input channels (a channel's rows write that channel's plane alone). The same
/// map read backwards is a transposed convolution's forward pass.
///
/// # Panics
/// If the slices' lengths do not match `geometry`.
fn input_grad_scattered(grad: &[f32], weight: &[f32], geometry: &ConvGeometry) -> Vec<f32> {
    let [n, c_in, d, h, w] = geometry.input;
    let [c_out, kd, kh, kw] = geometry.kernel;
    let [od, oh, ow] = geometry.output();
    let taps = kd * kh * kw;
    let k = c_in * taps;
    let pixels = od * oh * ow;
    let plane = d * h * w;
    let mut dx = vec![0.0f32; n * c_in * plane];
    let rows = od * oh;
    let band_rows = (BAND_COLUMN_ELEMENTS / (k * ow).max(1)).clamp(1, rows);
    for (b, dx_b) in dx.chunks_exact_mut(c_in * plane).enumerate() {
        let grad_b = &grad[b * c_out * pixels..(b + 1) * c_out * pixels];
        for row0 in (0..rows).step_by(band_rows) {
            let m = band_rows.min(rows - row0) * ow;
            with_scratch([k * m, 0], |[columns, _]| {
                let parallelism = if m * k * c_out >= 1 << 20 { Parallelism::Rayon(0) } else { Parallelism::None };
                // columns[t, p] = Σ_co W[co, t] · grad[co, row0·W_out + p].
                gemm_strided(
                    columns,
                    [k, m, c_out],
                    (m, 1),
                    (weight, 0, 1, k),
                    (grad_b, row0 * ow, pixels, 1),
                    false,
                    parallelism,
                );
                let columns = &*columns;
                dx_b.par_chunks_mut(plane).zip(columns.par_chunks(taps * m)).for_each(|(dx_c, cols_c)| {
                    scatter_columns(dx_c, cols_c, geometry, row0, m / ow);
                });
            });
        }
    }
    dx
}

/// Adds the column rows `cols_c` `[taps, band·W_out]` of one input channel back onto its plane `dx_c` `[D, H, W]`
/// for output rows `row0 .. row0 + band`: the adjoint of [`gather_columns`] on that channel.
fn scatter_columns(dx_c: &mut [f32], cols_c: &[f32], g: &ConvGeometry, row0: usize, band: usize) {
    let [_, _, d, h, w] = g.input;
    let [_, _, kh, kw] = g.kernel;
    let [_, oh, ow] = g.output();
    let [sd, sh, sw] = g.stride;
    let [(pd, _), (ph, _), (pw, _)] = g.padding;
    for (rest, column) in cols_c.chunks_exact(band * ow).enumerate() {
        let (dz, dy, dx) = (rest / (kh * kw), (rest / kw) % kh, rest % kw);
        let x_lo = pw.saturating_sub(dx).div_ceil(sw).min(ow);
        let x_hi = if w + pw > dx { ((w + pw - dx - 1) / sw + 1).min(ow) } else { 0 };
        if x_lo >= x_hi {
            continue;
        }
        for (r, out_row) in column.chunks_exact(ow).enumerate() {
            let (z, y) = ((row0 + r) / oh, (row0 + r) % oh);
            let (iz, iy) = ((z * sd + dz) as isize - pd as isize, (y * sh + dy) as isize - ph as isize);
            if iz < 0 || iy < 0 || iz as usize >= d || iy as usize >= h {
                continue;
            }
            let dst = &mut dx_c[(iz as usize * h + iy as usize) * w..][..w];
            let first = x_lo * sw + dx - pw;
            if sw == 1 {
                dst[first..first + (x_hi - x_lo)].iter_mut().zip(&out_row[x_lo..x_hi]).for_each(|(o, v)| *o += v);
            } else {
                for (i, v) in (first..).step_by(sw).zip(&out_row[x_lo..x_hi]) {
                    dst[i] += v;
                }
            }
        }
    }
}

thread_local! {
    /// Each thread's column matrix and product buffers, kept across bands and calls. Allocated per band (or per
    /// rayon job: `for_each_init` runs its `init` once per split, not once per thread) they were zero-filled each
    /// time: 3.3 % of an inference forward in `memset` (perf, 256×320).
    static SCRATCH: RefCell<[Vec<f32>; 2]> = const { RefCell::new([Vec::new(), Vec::new()]) };
}

/// `f` on two scratch buffers of `lens` values each, every value of which `f` must overwrite before reading
/// (they hold an earlier band's values): this thread's [`SCRATCH`], or fresh buffers where it is in use (a
/// thread that waits in a nested parallel GEMM may run another band meanwhile).
fn with_scratch<R>(lens: [usize; 2], f: impl FnOnce([&mut [f32]; 2]) -> R) -> R {
    SCRATCH.with(|cell| match cell.try_borrow_mut() {
        Ok(mut buffers) => {
            for (buffer, len) in buffers.iter_mut().zip(lens) {
                if buffer.len() < len {
                    buffer.resize(len, 0.0);
                }
            }
            let [a, b] = &mut *buffers;
            f([&mut a[..lens[0]], &mut b[..lens[1]]])
        }
        Err(_) => {
            let (mut a, mut b) = (vec![0.0f32; lens[0]], vec![0.0f32; lens[1]]);
            f([&mut a, &mut b])
        }
    })
}

/// Fills `columns` `[C_in·taps, band·W_out]` (row-major: one row per (c, z, y, x) tap) for output rows
/// `row0 .. row0 + band` of one batch element `x_b` `[C_in, D, H, W]`.
fn gather_columns(columns: &mut [f32], x_b: &[f32], g: &ConvGeometry, row0: usize, band: usize) {
    let [_, _, d, h, w] = g.input;
    let [_, kd, kh, kw] = g.kernel;
    let [_, oh, ow] = g.output();
    let [sd, sh, sw] = g.stride;
    let [(pd, _), (ph, _), (pw, _)] = g.padding;
    let m = band * ow;
    columns.chunks_mut(m).enumerate().for_each(|(tap, column)| {
        let (c, rest) = (tap / (kd * kh * kw), tap % (kd * kh * kw));
        let (dz, dy, dx) = (rest / (kh * kw), (rest / kw) % kh, rest % kw);
        // Output x whose input x = x·sw + dx − pw lies inside [0, w).
        let x_lo = pw.saturating_sub(dx).div_ceil(sw).min(ow);
        let x_hi = if w + pw > dx { ((w + pw - dx - 1) / sw + 1).min(ow) } else { 0 };
        for (r, out_row) in column.chunks_exact_mut(ow).enumerate() {
            let (z, y) = ((row0 + r) / oh, (row0 + r) % oh);
            let (iz, iy) = ((z * sd + dz) as isize - pd as isize, (y * sh + dy) as isize - ph as isize);
            if iz < 0 || iy < 0 || iz as usize >= d || iy as usize >= h || x_lo >= x_hi {
                out_row.fill(0.0);
                continue;
            }
            let src = &x_b[((c * d + iz as usize) * h + iy as usize) * w..][..w];
            out_row[..x_lo].fill(0.0);
            out_row[x_hi..].fill(0.0);
            let first = x_lo * sw + dx - pw;
            if sw == 1 {
                out_row[x_lo..x_hi].copy_from_slice(&src[first..first + (x_hi - x_lo)]);
            } else {
                for (o, i) in out_row[x_lo..x_hi].iter_mut().zip((first..).step_by(sw)) {
                    *o = src[i];
                }
            }
        }
    });
}

/// `acc[co·k_len + k] += Σ_{p < m} grad[co·pixels + p0 + p] · columns[k·m + p]` for `co < c_out`, `k < k_len`.
#[allow(clippy::too_many_arguments)]
fn gemm_accumulate_weight_grad(
    acc: &mut [f32],
    grad: &[f32],
    pixels: usize,
    p0: usize,
    m: usize,
    columns: &[f32],
    k_len: usize,
    c_out: usize,
) {
    assert!(acc.len() == c_out * k_len, "accumulator bounds");
    assert!(p0 + m <= pixels && grad.len() == c_out * pixels, "gradient bounds");
    assert!(columns.len() == k_len * m, "column bounds");
    gemm_strided(
        acc,
        [c_out, k_len, m],
        (k_len, 1),
        (grad, p0, pixels, 1),
        (columns, 0, 1, m),
        true,
        Parallelism::None,
    );
}

/// `out[co·pixels + p0 + p] = Σ_k lhs[k·lhs_cs + p] · weight[co·k_len + k]` for `p < m`, `co < c_out`: the
/// column-major `[m, k]` left operand times `Wᵀ`, into `c_out` planes of `pixels` values starting at pixel `p0`.
#[allow(clippy::too_many_arguments)]
fn gemm_into(
    out: &mut [f32],
    pixels: usize,
    p0: usize,
    m: usize,
    lhs: &[f32],
    lhs_cs: usize,
    weight: &[f32],
    k_len: usize,
    c_out: usize,
    parallel: bool,
) {
    assert!(p0 + m <= pixels && out.len() == c_out * pixels, "output bounds");
    assert!(weight.len() == c_out * k_len, "weight bounds");
    let parallelism = if parallel && m * k_len * c_out >= 1 << 20 { Parallelism::Rayon(0) } else { Parallelism::None };
    gemm_strided(
        &mut out[p0..],
        [m, c_out, k_len],
        (1, pixels),
        (lhs, 0, 1, lhs_cs),
        (weight, 0, 1, k_len),
        false,
        parallelism,
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::Module;
    use burn::nn::conv::{Conv2dConfig, Conv3dConfig};
    use burn::tensor::{Device, Distribution};

    use crate::test_support::{Rng, devices, to_vec};
    use crate::{Kernel, host_runs};

    /// Every term of the convolution's definition: `(output index, input index, weight index)` for each output
    /// value and each tap that reads inside the input (the padding reads zeros), indices into the flat NCDHW
    /// output, input and weight.
    fn terms(g: &ConvGeometry) -> Vec<(usize, usize, usize)> {
        let [n, c, d, h, w] = g.input;
        let [co, kd, kh, kw] = g.kernel;
        let [od, oh, ow] = g.output();
        let mut terms = Vec::new();
        for (b, o, z, y, xo) in (0..n).flat_map(|b| {
            (0..co).flat_map(move |o| {
                (0..od).flat_map(move |z| (0..oh).flat_map(move |y| (0..ow).map(move |x| (b, o, z, y, x))))
            })
        }) {
            let out = (((b * co + o) * od + z) * oh + y) * ow + xo;
            for (ci, dz, dy, dx) in (0..c).flat_map(|ci| {
                (0..kd).flat_map(move |dz| (0..kh).flat_map(move |dy| (0..kw).map(move |dx| (ci, dz, dy, dx))))
            }) {
                let iz = (z * g.stride[0] + dz) as isize - g.padding[0].0 as isize;
                let iy = (y * g.stride[1] + dy) as isize - g.padding[1].0 as isize;
                let ix = (xo * g.stride[2] + dx) as isize - g.padding[2].0 as isize;
                if iz < 0 || iy < 0 || ix < 0 || iz as usize >= d || iy as usize >= h || ix as usize >= w {
                    continue;
                }
                let input = (((b * c + ci) * d + iz as usize) * h + iy as usize) * w + ix as usize;
                terms.push((out, input, (((o * c + ci) * kd + dz) * kh + dy) * kw + dx));
            }
        }
        terms
    }

    /// Direct float64 convolution, the definition written out: an independent reference.
    fn reference(x: &[f32], weight: &[f32], bias: Option<&[f32]>, g: &ConvGeometry) -> Vec<f64> {
        let [co, ..] = g.kernel;
        let plane: usize = g.output().iter().product();
        let mut out: Vec<f64> =
            (0..g.input[0] * co * plane).map(|i| bias.map_or(0.0, |bv| f64::from(bv[(i / plane) % co]))).collect();
        for (o, i, k) in terms(g) {
            out[o] += f64::from(x[i]) * f64::from(weight[k]);
        }
        out
    }

    fn assert_close(got: &[f32], want: &[f64]) {
        assert_eq!(got.len(), want.len());
        for (i, (&g, &r)) in got.iter().zip(want).enumerate() {
            assert!((f64::from(g) - r).abs() <= 1e-4 * (1.0 + r.abs()), "element {i}: {g} vs {r}");
        }
    }

    #[test]
    fn pixel_major_conv_matches_the_definition() {
        let mut rng = Rng::new(7);
        let cases = [
            // 3x3x3 with padding, 2 batch elements; asymmetric padding; stride 2 on every axis; 1x1;
            // a 7x7 2-D one whose padding exceeds a tap's reach (rows of zeros); depth kernel 1 with padding 0.
            ConvGeometry { input: [2, 3, 4, 7, 6], kernel: [5, 3, 3, 3], stride: [1, 1, 1], padding: [(1, 1); 3] },
            ConvGeometry {
                input: [1, 2, 3, 5, 9],
                kernel: [4, 1, 3, 2],
                stride: [1, 2, 1],
                padding: [(0, 0), (2, 0), (0, 1)],
            },
            ConvGeometry { input: [1, 3, 5, 8, 7], kernel: [2, 3, 3, 3], stride: [2, 2, 2], padding: [(1, 1); 3] },
            ConvGeometry { input: [2, 6, 1, 5, 4], kernel: [3, 1, 1, 1], stride: [1, 1, 1], padding: [(0, 0); 3] },
            ConvGeometry {
                input: [1, 2, 1, 6, 5],
                kernel: [3, 1, 7, 7],
                stride: [1, 1, 1],
                padding: [(0, 0), (3, 3), (3, 3)],
            },
        ];
        for g in cases {
            let [n, c, d, h, w] = g.input;
            let [co, kd, kh, kw] = g.kernel;
            let x = rng.uniform_vec(n * c * d * h * w, -1.0, 1.0);
            let weight = rng.uniform_vec(co * c * kd * kh * kw, -1.0, 1.0);
            let bias = rng.uniform_vec(co, -1.0, 1.0);
            let (got, shape) = conv3d_pixel_major(&x, &weight, Some(&bias), &g);
            let [od, oh, ow] = g.output();
            assert_eq!(shape, [n, co, od, oh, ow], "{g:?}");
            assert_close(&got, &reference(&x, &weight, Some(&bias), &g));
        }
    }

    /// ∂L/∂x of the convolution for the output gradient `grad`, in float64: the definition read backwards (each
    /// output's gradient times each tap's weight, added onto the input value that tap read).
    fn reference_input_grad(grad: &[f32], weight: &[f32], g: &ConvGeometry) -> Vec<f64> {
        let mut dx = vec![0.0f64; g.input.iter().product()];
        for (o, i, k) in terms(g) {
            dx[i] += f64::from(grad[o]) * f64::from(weight[k]);
        }
        dx
    }

    #[test]
    fn the_input_gradient_matches_the_definition_for_any_stride() {
        // col2im against the definition: stride 2 on every axis with padding, the FPN's 5×5 stride 2 over several
        // bands (2·25·160 column elements per row: 6 bands of 33 rows), a stride along one axis; stride 1 below 16
        // output channels (the flipped kernel's lowering) and from 16 (the shifted GEMMs).
        let mut rng = Rng::new(9);
        let cases = [
            ConvGeometry { input: [2, 3, 5, 8, 7], kernel: [2, 3, 3, 3], stride: [2, 2, 2], padding: [(1, 1); 3] },
            ConvGeometry {
                input: [1, 2, 1, 400, 320],
                kernel: [3, 1, 5, 5],
                stride: [1, 2, 2],
                padding: [(0, 0), (2, 2), (2, 2)],
            },
            ConvGeometry {
                input: [1, 2, 1, 5, 9],
                kernel: [4, 1, 3, 2],
                stride: [1, 1, 3],
                padding: [(0, 0), (2, 0), (0, 1)],
            },
            ConvGeometry {
                input: [1, 3, 2, 6, 5],
                kernel: [2, 1, 3, 3],
                stride: [1; 3],
                padding: [(0, 0), (1, 1), (1, 1)],
            },
            // Stride 1 from 16 output channels (the shifted GEMMs): two items over several runs; a 3-D kernel with
            // depth padding; asymmetric padding; a 7×7 whose padding exceeds the image; 1×1.
            ConvGeometry {
                input: [2, 3, 1, 70, 33],
                kernel: [16, 1, 3, 3],
                stride: [1; 3],
                padding: [(0, 0), (1, 1), (1, 1)],
            },
            ConvGeometry { input: [1, 2, 4, 6, 5], kernel: [16, 3, 3, 3], stride: [1; 3], padding: [(1, 1); 3] },
            ConvGeometry {
                input: [2, 1, 3, 5, 9],
                kernel: [17, 2, 3, 2],
                stride: [1; 3],
                padding: [(1, 0), (2, 0), (0, 1)],
            },
            ConvGeometry {
                input: [1, 4, 1, 6, 5],
                kernel: [16, 1, 7, 7],
                stride: [1; 3],
                padding: [(0, 0), (3, 3), (3, 3)],
            },
            ConvGeometry { input: [1, 5, 1, 4, 6], kernel: [16, 1, 1, 1], stride: [1; 3], padding: [(0, 0); 3] },
        ];
        for g in cases {
            let [n, c, _, _, _] = g.input;
            let [co, kd, kh, kw] = g.kernel;
            let [od, oh, ow] = g.output();
            let grad = rng.uniform_vec(n * co * od * oh * ow, -1.0, 1.0);
            let weight = rng.uniform_vec(co * c * kd * kh * kw, -1.0, 1.0);
            let got = conv3d_input_grad_pixel_major(&grad, &weight, &g);
            assert_close(&got, &reference_input_grad(&grad, &weight, &g));
        }
    }

    #[test]
    fn bands_cover_every_output_row() {
        // K·W_out = 2·9·300 = 5400 column elements per row: a band holds 48 of the 1000 rows, so 21 bands, the
        // last one shorter.
        let mut rng = Rng::new(8);
        let g = ConvGeometry {
            input: [1, 2, 1, 1000, 300],
            kernel: [3, 1, 3, 3],
            stride: [1; 3],
            padding: [(0, 0), (1, 1), (1, 1)],
        };
        const { assert!(BAND_COLUMN_ELEMENTS / (18 * 300) < 1000, "the case must take more than one band") };
        let x = rng.uniform_vec(2 * 1000 * 300, -1.0, 1.0);
        let weight = rng.uniform_vec(3 * 18, -1.0, 1.0);
        let (got, _) = conv3d_pixel_major(&x, &weight, None, &g);
        assert_close(&got, &reference(&x, &weight, None, &g));
    }

    #[test]
    fn the_weight_gradient_matches_the_definition_over_several_bands_and_a_batch() {
        // dW[co, ci, t] = Σ_{n, p} dy[n, co, p] · x[n, ci, p + t − pad], in float64. Stride 1 (the shifted GEMMs):
        // 120 rows over the 16 lanes, 2 batch elements; a 3-D case with depth padding; asymmetric padding; a 7×7
        // whose padding exceeds a tap's reach; 1×1 without padding; two with the sum transposed. Strided (the bands): 2·9·150 column elements
        // per row over several bands; stride along one axis with asymmetric padding.
        let mut rng = Rng::new(10);
        let cases = [
            ConvGeometry {
                input: [2, 2, 1, 120, 300],
                kernel: [3, 1, 3, 3],
                stride: [1; 3],
                padding: [(0, 0), (1, 1), (1, 1)],
            },
            ConvGeometry { input: [1, 3, 4, 6, 5], kernel: [2, 3, 3, 3], stride: [1; 3], padding: [(1, 1); 3] },
            ConvGeometry {
                input: [2, 2, 3, 5, 9],
                kernel: [4, 2, 3, 2],
                stride: [1; 3],
                padding: [(1, 0), (2, 0), (0, 1)],
            },
            ConvGeometry {
                input: [1, 2, 1, 6, 5],
                kernel: [3, 1, 7, 7],
                stride: [1, 1, 1],
                padding: [(0, 0), (3, 3), (3, 3)],
            },
            ConvGeometry { input: [2, 6, 1, 5, 4], kernel: [3, 1, 1, 1], stride: [1; 3], padding: [(0, 0); 3] },
            // The sum transposed (C_out ≥ kw·C_in, C_out ≥ 48): an encoder's 7×7 first layer, a wide 3-D layer.
            ConvGeometry {
                input: [2, 1, 1, 40, 30],
                kernel: [16, 1, 7, 7],
                stride: [1; 3],
                padding: [(0, 0), (3, 3), (3, 3)],
            },
            ConvGeometry { input: [1, 2, 2, 5, 6], kernel: [48, 3, 3, 3], stride: [1; 3], padding: [(1, 1); 3] },
            ConvGeometry {
                input: [2, 2, 1, 240, 300],
                kernel: [3, 1, 3, 3],
                stride: [1, 2, 2],
                padding: [(0, 0), (1, 1), (1, 1)],
            },
            ConvGeometry {
                input: [1, 2, 3, 5, 9],
                kernel: [4, 1, 3, 2],
                stride: [1, 1, 3],
                padding: [(0, 0), (2, 0), (0, 1)],
            },
        ];
        for g in cases {
            let [n, c, d, h, w] = g.input;
            let [co, kd, kh, kw] = g.kernel;
            let [od, oh, ow] = g.output();
            let x = rng.uniform_vec(n * c * d * h * w, -1.0, 1.0);
            let dy = rng.uniform_vec(n * co * od * oh * ow, -1.0, 1.0);
            let got = conv3d_weight_grad_pixel_major(&x, &dy, &g);
            // The definition: the weight gradient is the forward pass's linear map read backwards, so probe it
            // with one-hot weights through the reference convolution.
            let taps = c * kd * kh * kw;
            let mut want = vec![0.0f64; co * taps];
            for t in 0..taps {
                let mut one_hot = vec![0.0f32; taps];
                one_hot[t] = 1.0;
                let single = ConvGeometry { kernel: [1, kd, kh, kw], ..g };
                let response = reference(&x, &one_hot, None, &single);
                for b in 0..n {
                    for o in 0..co {
                        let plane = &dy[(b * co + o) * od * oh * ow..][..od * oh * ow];
                        let r = &response[b * od * oh * ow..][..od * oh * ow];
                        want[o * taps + t] += plane.iter().zip(r).map(|(&a, &b)| f64::from(a) * b).sum::<f64>();
                    }
                }
            }
            let scale = want.iter().fold(0f64, |m, v| m.max(v.abs()));
            for (i, (&g, &r)) in got.iter().zip(&want).enumerate() {
                assert!((f64::from(g) - r).abs() <= 1e-5 * scale, "element {i}: {g} vs {r}");
            }
        }
    }

    #[test]
    fn both_gradients_are_the_same_on_any_number_of_threads() {
        // The weight gradient's partial sums are fixed lanes of rows, not rayon's splits, and the input gradient's
        // runs write rows of their own: one, two and five threads give the same bits.
        let mut rng = Rng::new(11);
        for g in [
            ConvGeometry {
                input: [2, 3, 1, 70, 50],
                kernel: [4, 1, 3, 3],
                stride: [1; 3],
                padding: [(0, 0), (1, 1), (1, 1)],
            },
            ConvGeometry {
                input: [1, 3, 1, 300, 200],
                kernel: [4, 1, 3, 3],
                stride: [1, 2, 2],
                padding: [(0, 0), (1, 1), (1, 1)],
            },
            ConvGeometry {
                input: [2, 1, 1, 70, 50],
                kernel: [16, 1, 7, 7],
                stride: [1; 3],
                padding: [(0, 0), (3, 3), (3, 3)],
            },
        ] {
            let [n, c, d, h, w] = g.input;
            let x = rng.uniform_vec(n * c * d * h * w, -1.0, 1.0);
            let dy = rng.uniform_vec(n * g.kernel[0] * g.output().iter().product::<usize>(), -1.0, 1.0);
            let weight = rng.uniform_vec(g.kernel.iter().product::<usize>() * c, -1.0, 1.0);
            let on = |threads: usize| {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("a thread pool");
                pool.install(|| {
                    (conv3d_weight_grad_pixel_major(&x, &dy, &g), conv3d_input_grad_pixel_major(&dy, &weight, &g))
                })
            };
            let one = on(1);
            assert_eq!(one, on(2), "{g:?}");
            assert_eq!(one, on(5), "{g:?}");
        }
    }

    #[test]
    fn conv_modules_give_burns_result_through_the_lowering() {
        for device in devices() {
            let conv = Conv2dConfig::new([4, 6], [3, 3])
                .with_stride([2, 1])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .init(&device);
            let x = Tensor::<4>::random([2, 4, 9, 10], Distribution::Normal(0.0, 1.0), &device);
            let want: Vec<f64> = to_vec(&conv.forward(x.clone())).into_iter().map(f64::from).collect();
            let (op, lowered) = (host_runs(Kernel::Convolution), host_runs(Kernel::LoweredConvolution));
            assert_close(&to_vec(&conv.convolve(x)), &want);
            // Strided too: flex's buffers read in place by the op of `flex_autodiff`; ndarray's copied and lowered.
            let flex = device == Device::flex();
            assert_eq!(host_runs(Kernel::Convolution), op + u64::from(flex), "a strided layer: {device:?}");
            assert_eq!(
                host_runs(Kernel::LoweredConvolution),
                lowered + u64::from(!flex),
                "a strided layer: {device:?}"
            );

            let conv =
                Conv3dConfig::new([3, 5], [3, 3, 3]).with_padding(PaddingConfig3d::Explicit(1, 1, 1)).init(&device);
            let x = Tensor::<5>::random([1, 3, 4, 6, 5], Distribution::Normal(0.0, 1.0), &device);
            let want: Vec<f64> = to_vec(&conv.forward(x.clone())).into_iter().map(f64::from).collect();
            let (op, lowered) = (host_runs(Kernel::Convolution), host_runs(Kernel::LoweredConvolution));
            assert_close(&to_vec(&conv.convolve(x)), &want);
            assert_eq!(host_runs(Kernel::Convolution), op + u64::from(flex), "{device:?}");
            assert_eq!(host_runs(Kernel::LoweredConvolution), lowered + u64::from(!flex), "{device:?}");
        }
    }

    #[test]
    fn functional_conv2d_gives_burns_result_with_asymmetric_padding_and_bias() {
        for device in devices() {
            let x = Tensor::<4>::random([1, 5, 8, 7], Distribution::Normal(0.0, 1.0), &device);
            let weight = Tensor::<4>::random([4, 5, 3, 2], Distribution::Normal(0.0, 1.0), &device);
            let bias = Tensor::<1>::random([4], Distribution::Normal(0.0, 1.0), &device);
            let options = ConvOptions::new_with_padding([2, 1], [(2, 0), (1, 1)], [1, 1], 1);
            let want = burn::tensor::module::conv2d(x.clone(), weight.clone(), Some(bias.clone()), options.clone());
            let host = || host_runs(Kernel::Convolution) + host_runs(Kernel::LoweredConvolution);
            let before = host();
            let got = conv2d(x, weight, Some(bias), options);
            assert_eq!(host(), before + 1, "a host kernel ran on {device:?}");
            assert_eq!(got.dims(), want.dims());
            assert_close(&to_vec(&got), &to_vec(&want).into_iter().map(f64::from).collect::<Vec<_>>());
        }
    }

    #[test]
    fn untracked_tensors_on_an_autodiff_device_are_lowered_and_stay_autodiff() {
        // A frozen layer (weights without gradient) on an untracked input, as the DFM during training.
        let device = Device::flex().autodiff();
        let conv = Conv2dConfig::new([2, 3], [3, 3]).with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1)).init(&device);
        let conv = conv.no_grad();
        let x = Tensor::<4>::random([1, 2, 6, 5], Distribution::Normal(0.0, 1.0), &device);
        assert!(lowering_pays(&x, &conv.weight.val(), None, 1, &[1, 1]));
        let got = conv.convolve(x.clone());
        assert!(got.is_autodiff(), "the result stays on the autodiff device");
        let want: Vec<f64> = to_vec(&conv.forward(x)).into_iter().map(f64::from).collect();
        assert_close(&to_vec(&got), &want);
    }

    #[test]
    fn tracked_tensors_take_the_host_convolution_on_flex_and_burns_elsewhere() {
        // On flex, a tracked convolution runs `host_conv` (its own backward pass): gradients equal burn's up to
        // rounding, not bit for bit. On ndarray, and with the host kernels off, burn's own kernel: bit for bit.
        let grads = |device: &Device, host: bool| {
            let conv =
                Conv2dConfig::new([2, 3], [3, 3]).with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1)).init(device);
            let x = Rng::new(5).tensor([1, 2, 5, 5], -1.0, 1.0, device).require_grad();
            assert!(!lowering_pays(&x, &conv.weight.val(), None, 1, &[1, 1]), "a tracked tensor is not lowered");
            let run = |f: &dyn Fn(Tensor<4>) -> Tensor<4>| {
                let g = (f(x.clone()) * x.clone().detach().narrow(1, 0, 1)).sum().backward();
                (to_vec(&x.grad(&g).expect("a gradient")), to_vec(&conv.weight.grad(&g).expect("a gradient")))
            };
            let ours = if host {
                let before = host_runs(Kernel::Convolution);
                let ours = run(&|x| conv.convolve(x));
                let flex = device.clone().inner() == Device::flex();
                assert_eq!(host_runs(Kernel::Convolution), before + u64::from(flex), "the op ran on flex only");
                ours
            } else {
                crate::without_host_kernels(|| run(&|x| conv.convolve(x)))
            };
            (ours, run(&|x| conv.forward(x)))
        };
        let flex = Device::flex().autodiff();
        let ((dx, dw), (rx, rw)) = grads(&flex, true);
        assert_ne!((&dx, &dw), (&rx, &rw), "flex: the host convolution sums in its own order");
        let close = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(a, b)| (a - b).abs() < 1e-5 * (1.0 + b.abs()));
        assert!(close(&dx, &rx) && close(&dw, &rw));
        let (ours, burns) = grads(&flex, false);
        assert_eq!(ours, burns, "flex with the host kernels off: burn's kernel");
        let (ours, burns) = grads(&crate::test_support::ndarray().autodiff(), true);
        assert_eq!(ours, burns, "ndarray: burn's kernel");
    }
}
