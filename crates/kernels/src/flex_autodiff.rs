//! The ops of our own on flex, each with its own backward pass (burn's `#[backend_extension]`, routed to
//! `Autodiff<Flex>`): the convolution and the transposed convolution through the pixel-major lowering of
//! [`crate::conv`] (each one's backward pass is the other's forward map, plus the weight gradient), and the bilinear
//! resize through [`crate::resize`]'s host pass and its adjoint, the leaky ReLU in one pass each way (burn's is a
//! comparison, a product and a select forward and two selects backward, over every full-size FPN map), and the
//! ConvGRU cell around its candidate convolution (`host_gru`, [`crate::gru`]'s passes). The only file that names a backend type (the
//! extension is written against concrete backends).
//!
//! burn's autodiff convolution on flex runs its backward pass through flex's `conv2d_x_backward` /
//! `conv2d_weight_backward`, whose scatter loops are scalar: a ConvGRU step of MDR's finest stage spent ~70 % of
//! its forward + backward time there (docs/BENCHMARKS.md). Here, with `y = x ⋆ W + b`:
//! - ∂L/∂x ([`conv3d_input_grad_pixel_major`]), at stride 1, is the correlation of ∂L/∂y, zero-padded by
//!   `k − 1 − p`, with the flipped, transposed kernel (`W'[ci, co, t] = W[co, ci, k−1−t]`): from 16 output channels
//!   one GEMM per tap on a channel-major copy of ∂L/∂y, below that the forward lowering; strided, `Wᵀ · ∂L/∂y`
//!   scattered back onto the input (col2im);
//! - ∂L/∂W ([`conv3d_weight_grad_pixel_major`]) is `Σ_p ∂L/∂y[co, p] · x[ci, p + t − pad]`, at stride 1 one GEMM
//!   per tap row on pixel-major copies of x and ∂L/∂y, strided one GEMM per band of the forward pass's column
//!   matrix;
//! - ∂L/∂b is `Σ_p ∂L/∂y[co, p]`.
//!
//! A transposed convolution is that col2im map as its forward pass; its ∂L/∂x is the strided convolution of ∂L/∂y
//! and its ∂L/∂W the strided convolution's weight gradient with input and output gradient swapped.
//!
//! Used for f32 tensors on the flex device, tracked or not, `groups = 1`, no dilation and padding below the kernel
//! (the network's 3×3 / 5×5 / 7×7 / 3×3×3 layers, strided or not, and the regulariser's transposed (1, 3, 3) ones);
//! everything else — ndarray's and the GPU backends' training — keeps burn's convolution.
//! [`crate::without_host_kernels`] turns it off too.

use burn::backend::autodiff::NodeId;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::ops::FloatTensorOps;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, Dispatch, Flex, TensorMetadata, backend_extension};
use burn::tensor::{Tensor, TensorData};

use crate::conv::{ConvGeometry, conv3d_input_grad_pixel_major, conv3d_pixel_major, conv3d_weight_grad_pixel_major};
use rayon::prelude::*;

use crate::dispatch::{Kernel, Placement, ran};
use crate::resize::{resize_planes, resize_planes_adjoint};

/// Zero padding `(before, after)` along D, H, W of a convolution.
pub type Padding3 = [(usize, usize); 3];

/// Stride along D, H, W of a convolution.
pub type Stride3 = [usize; 3];

/// A convolution whose backward pass runs on the host as GEMMs.
#[backend_extension(Flex, Autodiff)]
pub trait HostConvBackend: Backend {
    /// `x [N, C_in, D, H, W]`, `weight [C_out, C_in, kd, kh, kw]`, `bias [C_out]` → `[N, C_out, D_out, H_out, W_out]`.
    fn host_conv(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        stride: Stride3,
        padding: Padding3,
    ) -> FloatTensor<Self>;
}

/// A transposed convolution, the adjoint of [`HostConvBackend`]'s map, with its backward pass on the host.
#[backend_extension(Flex, Autodiff)]
pub trait HostConvTransposeBackend: Backend {
    /// `x [N, C_in, D, H, W]`, `weight [C_in, C_out, kd, kh, kw]`, `bias [C_out]` → `[N, C_out, out…]`, where the
    /// convolution of an `out`-sized input with `stride` and `padding` has `x`'s size.
    fn host_conv_transpose(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        stride: Stride3,
        padding: Padding3,
        out: [usize; 3],
    ) -> FloatTensor<Self>;
}

fn geometry(x: &[usize], weight: &[usize], stride: Stride3, padding: Padding3) -> ConvGeometry {
    ConvGeometry {
        input: [x[0], x[1], x[2], x[3], x[4]],
        kernel: [weight[0], weight[2], weight[3], weight[4]],
        stride,
        padding,
    }
}

/// The convolution a transposed convolution is the adjoint of: its input is the transposed one's output
/// `[N, C_out, out…]`, its kernel the same weight read as `[C_in → C_out]` backwards (`[C_in, C_out, k…]`).
fn transposed_geometry(
    x: &[usize],
    weight: &[usize],
    stride: Stride3,
    padding: Padding3,
    out: [usize; 3],
) -> ConvGeometry {
    ConvGeometry {
        input: [x[0], weight[1], out[0], out[1], out[2]],
        kernel: [weight[0], weight[2], weight[3], weight[4]],
        stride,
        padding,
    }
}

/// `Σ` over every plane of `grad` `[N, C, …]` (planes of `pixels` values) per channel: a bias's gradient.
fn bias_grad(grad: &[f32], channels: usize, pixels: usize) -> Vec<f32> {
    // grad's planes are (item, channel) in order: channel = plane index mod C. Each plane's sum vectorised, the
    // planes in parallel, added up per channel in order.
    let sums: Vec<f32> = grad.par_chunks_exact(pixels.max(1)).map(crate::attention::row_sum).collect();
    let mut db = vec![0.0f32; channels];
    for (i, sum) in sums.into_iter().enumerate() {
        db[i % channels] += sum;
    }
    db
}

/// A flex tensor whose f32 values are one contiguous slice ([`slice`]); no copy when they already are (the
/// checkpointed inputs are shared with autodiff's graph: `into_data` would copy them).
fn contiguous(t: FloatTensor<Flex>) -> FloatTensor<Flex> {
    if t.as_slice::<f32>().is_some() { t } else { t.to_contiguous() }
}

/// The values of a tensor from [`contiguous`].
fn slice(t: &FloatTensor<Flex>) -> &[f32] {
    t.as_slice::<f32>().expect("f32 (checked before the op is chosen) and contiguous")
}

fn flex_tensor<const R: usize>(values: Vec<f32>, shape: [usize; R]) -> FloatTensor<Flex> {
    Flex::float_from_data(TensorData::new(values, shape), &Default::default())
}

impl HostConvBackend for Flex {
    fn host_conv(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        stride: Stride3,
        padding: Padding3,
    ) -> FloatTensor<Self> {
        let g = geometry(&x.shape(), &weight.shape(), stride, padding);
        let (x, weight, bias) = (contiguous(x), contiguous(weight), contiguous(bias));
        let (out, shape) = conv3d_pixel_major(slice(&x), slice(&weight), Some(slice(&bias)), &g);
        flex_tensor(out, shape)
    }
}

/// The backward step: parents x, weight, bias; state the checkpoints of x and the weight, the stride and the
/// padding.
#[derive(Debug)]
struct HostConvBackward;

impl Backward<Flex, 3> for HostConvBackward {
    type State = (NodeId, NodeId, Stride3, Padding3);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, checkpointer: &mut Checkpointer) {
        let [node_x, node_weight, node_bias] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        let (x_state, weight_state, stride, padding) = ops.state;
        let x = checkpointer.retrieve_node_output::<FloatTensor<Flex>>(x_state);
        let weight = checkpointer.retrieve_node_output::<FloatTensor<Flex>>(weight_state);
        let (x_shape, w_shape) = (x.shape(), weight.shape());
        let g = geometry(&x_shape, &w_shape, stride, padding);
        let [od, oh, ow] = g.output();
        let c_out = g.kernel[0];
        let grad = contiguous(grad);
        let grad = slice(&grad);
        if let Some(node) = node_x {
            let dx = conv3d_input_grad_pixel_major(grad, slice(&contiguous(weight)), &g);
            grads.register::<Flex>(node.id, flex_tensor(dx, std::array::from_fn::<usize, 5, _>(|i| x_shape[i])));
        }
        if let Some(node) = node_weight {
            let dw = conv3d_weight_grad_pixel_major(slice(&contiguous(x)), grad, &g);
            grads.register::<Flex>(
                node.id,
                flex_tensor(dw, [w_shape[0], w_shape[1], w_shape[2], w_shape[3], w_shape[4]]),
            );
        }
        if let Some(node) = node_bias {
            grads.register::<Flex>(node.id, flex_tensor(bias_grad(grad, c_out, od * oh * ow), [c_out]));
        }
    }
}

impl<C: CheckpointStrategy> HostConvBackend for Autodiff<Flex, C> {
    fn host_conv(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        stride: Stride3,
        padding: Padding3,
    ) -> FloatTensor<Self> {
        match HostConvBackward.prepare::<C>([x.node(), weight.node(), bias.node()]).compute_bound().stateful() {
            OpsKind::Tracked(mut prep) => {
                let x_state = prep.checkpoint(&x);
                let weight_state = prep.checkpoint(&weight);
                let (x, weight, bias) = (x.into_primitive(), weight.into_primitive(), bias.into_primitive());
                prep.finish((x_state, weight_state, stride, padding), Flex::host_conv(x, weight, bias, stride, padding))
            }
            OpsKind::UnTracked(prep) => prep.finish(Flex::host_conv(
                x.into_primitive(),
                weight.into_primitive(),
                bias.into_primitive(),
                stride,
                padding,
            )),
        }
    }
}

impl HostConvTransposeBackend for Flex {
    fn host_conv_transpose(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        stride: Stride3,
        padding: Padding3,
        out: [usize; 3],
    ) -> FloatTensor<Self> {
        let g = transposed_geometry(&x.shape(), &weight.shape(), stride, padding, out);
        let (x, weight, bias) = (contiguous(x), contiguous(weight), contiguous(bias));
        let mut y = conv3d_input_grad_pixel_major(slice(&x), slice(&weight), &g);
        let pixels = out.iter().product::<usize>();
        let bias = slice(&bias);
        for (i, plane) in y.chunks_exact_mut(pixels).enumerate() {
            let b = bias[i % bias.len()];
            plane.iter_mut().for_each(|v| *v += b);
        }
        flex_tensor(y, g.input)
    }
}

/// The transposed convolution's backward step: parents x, weight, bias; state the checkpoints of x and the
/// weight, the stride, the padding and the output size.
#[derive(Debug)]
struct HostConvTransposeBackward;

impl Backward<Flex, 3> for HostConvTransposeBackward {
    type State = (NodeId, NodeId, Stride3, Padding3, [usize; 3]);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, checkpointer: &mut Checkpointer) {
        let [node_x, node_weight, node_bias] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        let (x_state, weight_state, stride, padding, out) = ops.state;
        let x = checkpointer.retrieve_node_output::<FloatTensor<Flex>>(x_state);
        let weight = checkpointer.retrieve_node_output::<FloatTensor<Flex>>(weight_state);
        let (x_shape, w_shape) = (x.shape(), weight.shape());
        let g = transposed_geometry(&x_shape, &w_shape, stride, padding, out);
        let grad = contiguous(grad);
        let grad = slice(&grad);
        if let Some(node) = node_x {
            // The convolution of ∂L/∂y, the map this one is the adjoint of.
            let (dx, shape) = conv3d_pixel_major(grad, slice(&contiguous(weight)), None, &g);
            debug_assert_eq!(shape.as_slice(), x_shape.as_slice());
            grads.register::<Flex>(node.id, flex_tensor(dx, shape));
        }
        if let Some(node) = node_weight {
            // dW[ci, co, t] = Σ x[ci, p] · ∂L/∂y[co, p·s + t − pad]: the convolution's weight gradient with ∂L/∂y
            // as its input and x as its output gradient.
            let dw = conv3d_weight_grad_pixel_major(grad, slice(&contiguous(x)), &g);
            grads.register::<Flex>(node.id, flex_tensor(dw, std::array::from_fn::<usize, 5, _>(|i| w_shape[i])));
        }
        if let Some(node) = node_bias {
            let c_out = g.input[1];
            grads.register::<Flex>(node.id, flex_tensor(bias_grad(grad, c_out, out.iter().product()), [c_out]));
        }
    }
}

impl<C: CheckpointStrategy> HostConvTransposeBackend for Autodiff<Flex, C> {
    fn host_conv_transpose(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        stride: Stride3,
        padding: Padding3,
        out: [usize; 3],
    ) -> FloatTensor<Self> {
        let parents = [x.node(), weight.node(), bias.node()];
        match HostConvTransposeBackward.prepare::<C>(parents).compute_bound().stateful() {
            OpsKind::Tracked(mut prep) => {
                let x_state = prep.checkpoint(&x);
                let weight_state = prep.checkpoint(&weight);
                let (x, weight, bias) = (x.into_primitive(), weight.into_primitive(), bias.into_primitive());
                let y = Flex::host_conv_transpose(x, weight, bias, stride, padding, out);
                prep.finish((x_state, weight_state, stride, padding, out), y)
            }
            OpsKind::UnTracked(prep) => prep.finish(Flex::host_conv_transpose(
                x.into_primitive(),
                weight.into_primitive(),
                bias.into_primitive(),
                stride,
                padding,
                out,
            )),
        }
    }
}

/// The leaky ReLU in place with its own backward pass, which keeps one bit per value (where the input was below 0).
#[backend_extension(Flex, Autodiff)]
pub trait HostLeakyReluBackend: Backend {
    /// `x < 0 ? slope · x : x`, any shape (burn's `leaky_relu`).
    fn host_leaky_relu(x: FloatTensor<Self>, slope: f32) -> FloatTensor<Self>;
}

/// Values per parallel chunk of the element-wise passes: a multiple of 64, so that a chunk covers whole words of
/// the sign mask.
const CHUNK: usize = 1 << 14;

/// `f` over the values of `t`, in place where flex holds them alone (a copy otherwise).
fn map_in_place(t: FloatTensor<Flex>, f: impl FnOnce(&mut [f32])) -> FloatTensor<Flex> {
    let mut t = contiguous(t);
    let (start, end) = t.layout().contiguous_offsets().expect("contiguous");
    f(&mut t.storage_mut::<f32>()[start..end]);
    t
}

/// The leaky ReLU of `values` in place, in parallel chunks of [`CHUNK`]; where `negative` is given (one bit per
/// value, zeroed), the same pass sets the bits of the values below 0.
fn leaky_in_place(values: &mut [f32], slope: f32, negative: Option<&mut [u64]>) {
    let scale = |v: &mut f32| {
        let below = *v < 0.0;
        if below {
            *v *= slope;
        }
        below
    };
    match negative {
        None => values.par_chunks_mut(CHUNK).for_each(|c| {
            for v in c {
                scale(v);
            }
        }),
        Some(words) => values.par_chunks_mut(CHUNK).zip(words.par_chunks_mut(CHUNK / 64)).for_each(|(c, words)| {
            for (i, v) in c.iter_mut().enumerate() {
                words[i / 64] |= u64::from(scale(v)) << (i % 64);
            }
        }),
    }
}

impl HostLeakyReluBackend for Flex {
    fn host_leaky_relu(x: FloatTensor<Self>, slope: f32) -> FloatTensor<Self> {
        map_in_place(x, |values| leaky_in_place(values, slope, None))
    }
}

/// The leaky ReLU's backward step: bit `i` of the mask is set where input value `i` was below 0; the slope.
#[derive(Debug)]
struct HostLeakyReluBackward;

impl Backward<Flex, 1> for HostLeakyReluBackward {
    type State = (Vec<u64>, f32);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node_x] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        let (negative, slope) = ops.state;
        if let Some(node) = node_x {
            let dx = map_in_place(grad, |values| {
                values.par_chunks_mut(CHUNK).zip(negative.par_chunks(CHUNK / 64)).for_each(|(c, words)| {
                    for (i, g) in c.iter_mut().enumerate() {
                        if words[i / 64] >> (i % 64) & 1 == 1 {
                            *g *= slope;
                        }
                    }
                });
            });
            grads.register::<Flex>(node.id, dx);
        }
    }
}

impl<C: CheckpointStrategy> HostLeakyReluBackend for Autodiff<Flex, C> {
    fn host_leaky_relu(x: FloatTensor<Self>, slope: f32) -> FloatTensor<Self> {
        match HostLeakyReluBackward.prepare::<C>([x.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let mut negative = Vec::new();
                let y = map_in_place(x.into_primitive(), |values| {
                    negative = vec![0u64; values.len().div_ceil(64)];
                    leaky_in_place(values, slope, Some(&mut negative));
                });
                prep.finish((negative, slope), y)
            }
            OpsKind::UnTracked(prep) => prep.finish(Flex::host_leaky_relu(x.into_primitive(), slope)),
        }
    }
}

/// The leaky ReLU through [`HostLeakyReluBackend`] (flex tensors, tracked or not).
pub(crate) fn host_leaky_relu<const D: usize>(x: Tensor<D>, slope: f64) -> Tensor<D> {
    ran(Kernel::LeakyRelu);
    Tensor::from_dispatch(<Dispatch as HostLeakyReluBackend>::host_leaky_relu(x.into_dispatch(), slope as f32))
}

/// Bilinear resizing of `[B, C, H, W]` maps with its own backward pass (the adjoint of the same host pass;
/// burn's form, two gathers per axis, pays a scatter-add into a zeroed full-size gradient per gather).
#[backend_extension(Flex, Autodiff)]
pub trait HostResizeBackend: Backend {
    /// `x [B, C, H, W]` → `[B, C, size[0], size[1]]`, as [`crate::resize::bilinear_resize`].
    fn host_resize(x: FloatTensor<Self>, size: [usize; 2], align_corners: bool) -> FloatTensor<Self>;
}

impl HostResizeBackend for Flex {
    fn host_resize(x: FloatTensor<Self>, size: [usize; 2], align_corners: bool) -> FloatTensor<Self> {
        let [b, c, h, w] = x.shape().dims::<4>();
        let out = resize_planes(slice(&contiguous(x)), [h, w], size, align_corners);
        flex_tensor(out, [b, c, size[0], size[1]])
    }
}

/// The resize's backward step: its input's shape, the output size and the corner alignment.
#[derive(Debug)]
struct HostResizeBackward;

impl Backward<Flex, 1> for HostResizeBackward {
    type State = ([usize; 4], [usize; 2], bool);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node_x] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        let ([b, c, h, w], size, align) = ops.state;
        if let Some(node) = node_x {
            let dx = resize_planes_adjoint(slice(&contiguous(grad)), [h, w], size, align);
            grads.register::<Flex>(node.id, flex_tensor(dx, [b, c, h, w]));
        }
    }
}

impl<C: CheckpointStrategy> HostResizeBackend for Autodiff<Flex, C> {
    fn host_resize(x: FloatTensor<Self>, size: [usize; 2], align_corners: bool) -> FloatTensor<Self> {
        let shape = x.primitive().shape().dims::<4>();
        match HostResizeBackward.prepare::<C>([x.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                prep.finish((shape, size, align_corners), Flex::host_resize(x.into_primitive(), size, align_corners))
            }
            OpsKind::UnTracked(prep) => prep.finish(Flex::host_resize(x.into_primitive(), size, align_corners)),
        }
    }
}

/// The resize through [`HostResizeBackend`].
pub(crate) fn host_resize(x: Tensor<4>, size: [usize; 2], align_corners: bool) -> Tensor<4> {
    ran(Kernel::TrackedResize);
    Tensor::from_dispatch(<Dispatch as HostResizeBackend>::host_resize(x.into_dispatch(), size, align_corners))
}

/// Whether [`host_conv`] takes this convolution: f32 on the flex device, host kernels on, `groups = 1`, no
/// dilation, each side's padding below the kernel, and not 1×1 (flex runs those as one GEMM). Strided or not,
/// tracked or not: untracked, the op reads flex's buffers in place, where the plain lowering's `into_data` copied the
/// input (twice: out of flex's storage, then into an aligned buffer; 2.8 % of an inference forward).
pub(crate) fn takes<const D: usize, const K: usize>(
    x: &Tensor<D>,
    weight: &Tensor<D>,
    groups: usize,
    stride: &[usize; K],
    dilation: &[usize; K],
    padding: &[(usize, usize); K],
) -> bool {
    let dims = weight.dims();
    let kernel = &dims[2..];
    Placement::of(x).flex()
        && Placement::of(weight).flex()
        && groups == 1
        && stride.iter().all(|&s| s >= 1)
        && dilation.iter().all(|&d| d == 1)
        && kernel.iter().zip(padding).all(|(&k, &(a, b))| a < k && b < k)
        && kernel.iter().any(|&k| k > 1)
}

/// Whether [`host_conv_transpose`] takes this transposed convolution: as [`takes`] for the convolution it is the
/// adjoint of (padding on both sides below the kernel), and each output padding below its stride (burn's rule).
pub(crate) fn takes_transpose<const K: usize>(
    x: &Tensor<5>,
    weight: &Tensor<5>,
    groups: usize,
    stride: &[usize; K],
    dilation: &[usize; K],
    padding: &[usize; K],
    padding_out: &[usize; K],
) -> bool {
    let symmetric: [(usize, usize); K] = std::array::from_fn(|i| (padding[i], padding[i]));
    takes(x, weight, groups, stride, dilation, &symmetric) && padding_out.iter().zip(stride).all(|(&o, &s)| o < s)
}

/// The convolution through [`HostConvBackend`]: `x [N, C_in, spatial…]` (2 or 3 spatial axes), `weight
/// [C_out, C_in, k…]`, `bias [C_out]` (zeros, untracked, when the layer has none), `stride` and `padding` per
/// spatial axis.
pub(crate) fn host_conv<const D: usize, const K: usize>(
    x: Tensor<D>,
    weight: Tensor<D>,
    bias: Option<Tensor<1>>,
    stride: [usize; K],
    padding: [(usize, usize); K],
) -> Tensor<D> {
    let (xd, wd) = (x.dims(), weight.dims());
    let as5 = |d: [usize; D]| -> [usize; 5] {
        if D == 4 { [d[0], d[1], 1, d[2], d[3]] } else { std::array::from_fn(|i| d[i]) }
    };
    let padding3: Padding3 =
        if K == 2 { [(0, 0), padding[0], padding[1]] } else { std::array::from_fn(|i| padding[i]) };
    let stride3: Stride3 = if K == 2 { [1, stride[0], stride[1]] } else { std::array::from_fn(|i| stride[i]) };
    ran(Kernel::Convolution);
    let bias = bias.unwrap_or_else(|| Tensor::zeros([wd[0]], &x.device()));
    let out = <Dispatch as HostConvBackend>::host_conv(
        x.reshape(as5(xd)).into_dispatch(),
        weight.reshape(as5(wd)).into_dispatch(),
        bias.into_dispatch(),
        stride3,
        padding3,
    );
    let out = Tensor::<5>::from_dispatch(out);
    let five = out.dims();
    let [n, c, _, oh, ow] = five;
    let dims: [usize; D] = std::array::from_fn(|i| if D == 4 { [n, c, oh, ow][i] } else { five[i] });
    out.reshape(dims)
}

/// The transposed convolution through [`HostConvTransposeBackend`]: `x [N, C_in, D, H, W]`, `weight [C_in, C_out,
/// k…]`, `bias [C_out]` (zeros, untracked, when the layer has none) → `[N, C_out, out…]` with burn's output size
/// `(in − 1)·s − 2p + k + p_out` per axis.
pub(crate) fn host_conv_transpose(
    x: Tensor<5>,
    weight: Tensor<5>,
    bias: Option<Tensor<1>>,
    stride: [usize; 3],
    padding: [usize; 3],
    padding_out: [usize; 3],
) -> Tensor<5> {
    let (xd, wd) = (x.dims(), weight.dims());
    let out: [usize; 3] =
        std::array::from_fn(|i| (xd[i + 2] - 1) * stride[i] + wd[i + 2] + padding_out[i] - 2 * padding[i]);
    ran(Kernel::TransposedConvolution);
    let bias = bias.unwrap_or_else(|| Tensor::zeros([wd[1]], &x.device()));
    Tensor::from_dispatch(<Dispatch as HostConvTransposeBackend>::host_conv_transpose(
        x.into_dispatch(),
        weight.into_dispatch(),
        bias.into_dispatch(),
        stride,
        padding.map(|p| (p, p)),
        out,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::{Rng, to_vec};
    use crate::without_host_kernels;
    use burn::tensor::Device;

    /// (x dims, weight dims, padding per spatial axis).
    type Case<const D: usize, const K: usize> = ([usize; D], [usize; D], [(usize, usize); K]);

    /// (x dims, weight dims, stride, padding per spatial axis).
    type StridedCase<const D: usize, const K: usize> = ([usize; D], [usize; D], [usize; K], [(usize, usize); K]);

    /// Gradients of ⟨conv(x, W, b), R⟩ with respect to x, W and b (each `None` when untracked).
    type Grads = (Option<Vec<f32>>, Vec<f32>, Option<Vec<f32>>, Vec<f32>);

    #[allow(clippy::too_many_arguments)]
    fn conv_and_grads<const D: usize, const K: usize>(
        ours: bool,
        x: &Tensor<D>,
        weight: &Tensor<D>,
        bias: Option<&Tensor<1>>,
        stride: [usize; K],
        padding: [(usize, usize); K],
        probe: &Tensor<D>,
    ) -> Grads {
        let (x, weight) = (x.clone().require_grad(), weight.clone().require_grad());
        let bias = bias.map(|b| b.clone().require_grad());
        // burn's functional convolution of the same rank (its conv3d has no asymmetric padding).
        let y = if ours {
            host_conv(x.clone(), weight.clone(), bias.clone(), stride, padding)
        } else if K == 2 {
            let p: [(usize, usize); 2] = std::array::from_fn(|i| padding[i]);
            let s: [usize; 2] = std::array::from_fn(|i| stride[i]);
            let options = burn::tensor::ops::ConvOptions::new_with_padding(s, p, [1, 1], 1);
            let dims4 = |t: &Tensor<D>| -> [usize; 4] { std::array::from_fn(|i| t.dims()[i]) };
            as_rank(burn::tensor::module::conv2d(
                x.clone().reshape(dims4(&x)),
                weight.clone().reshape(dims4(&weight)),
                bias.clone(),
                options,
            ))
        } else {
            let p: [(usize, usize); 3] = std::array::from_fn(|i| padding[i]);
            let s: [usize; 3] = std::array::from_fn(|i| stride[i]);
            let options = burn::tensor::ops::ConvOptions::new_with_padding(s, p, [1, 1, 1], 1);
            let dims5 = |t: &Tensor<D>| -> [usize; 5] { std::array::from_fn(|i| t.dims()[i]) };
            as_rank(burn::tensor::module::conv3d(
                x.clone().reshape(dims5(&x)),
                weight.clone().reshape(dims5(&weight)),
                bias.clone(),
                options,
            ))
        };
        let out = to_vec(&y);
        let grads = (y * probe.clone()).sum().backward();
        (
            x.grad(&grads).map(|g| to_vec(&g)),
            to_vec(&weight.grad(&grads).expect("the weight is tracked")),
            bias.and_then(|b| b.grad(&grads)).map(|g| to_vec(&g)),
            out,
        )
    }

    /// A tensor of rank `R` as rank `D` (the same rank, for the generic test body).
    fn as_rank<const R: usize, const D: usize>(t: Tensor<R>) -> Tensor<D> {
        let d = t.dims();
        t.reshape(std::array::from_fn::<usize, D, _>(|i| d[i]))
    }

    fn assert_close(what: &str, got: &[f32], want: &[f32]) {
        assert_eq!(got.len(), want.len(), "{what}");
        let scale = want.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-6);
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            assert!((g - w).abs() <= 2e-5 * scale, "{what}[{i}]: {g} vs {w} (scale {scale})");
        }
    }

    #[test]
    fn the_host_convolution_gives_burns_values_and_gradients() {
        let device = Device::flex().autodiff();
        let mut rng = Rng::new(11);
        // (x dims, weight dims, padding): 3×3 same, asymmetric with a 3×2 kernel, 7×7 same on one input channel,
        // valid (no padding); batch 2 where the bias gradient sums over it.
        let cases2: [Case<4, 2>; 4] = [
            ([2, 3, 7, 6], [5, 3, 3, 3], [(1, 1), (1, 1)]),
            ([1, 4, 6, 9], [3, 4, 3, 2], [(2, 0), (0, 1)]),
            ([1, 1, 9, 8], [4, 1, 7, 7], [(3, 3), (3, 3)]),
            ([2, 2, 5, 5], [3, 2, 3, 3], [(0, 0), (0, 0)]),
        ];
        for (xd, wd, padding) in cases2 {
            let x = rng.tensor(xd, -1.0, 1.0, &device);
            let w = rng.tensor(wd, -1.0, 1.0, &device);
            let b = rng.tensor([wd[0]], -1.0, 1.0, &device);
            assert!(takes(&x.clone().require_grad(), &w, 1, &[1, 1], &[1, 1], &padding), "{xd:?} {wd:?}");
            let oh = xd[2] + padding[0].0 + padding[0].1 + 1 - wd[2];
            let ow = xd[3] + padding[1].0 + padding[1].1 + 1 - wd[3];
            let probe = rng.tensor([xd[0], wd[0], oh, ow], -1.0, 1.0, &device);
            for bias in [Some(&b), None] {
                let ours = conv_and_grads(true, &x, &w, bias, [1, 1], padding, &probe);
                let burns = conv_and_grads(false, &x, &w, bias, [1, 1], padding, &probe);
                let case = format!("{xd:?} {wd:?} {padding:?} bias {}", bias.is_some());
                assert_close(&format!("y {case}"), &ours.3, &burns.3);
                assert_close(&format!("dx {case}"), &ours.0.unwrap(), &burns.0.unwrap());
                assert_close(&format!("dW {case}"), &ours.1, &burns.1);
                assert_eq!(ours.2.is_some(), bias.is_some());
                if let (Some(a), Some(b)) = (ours.2, burns.2) {
                    assert_close(&format!("db {case}"), &a, &b);
                }
            }
        }
        // 3-D: 3×3×3 same, and (1, 3, 3) as the regulariser's input layer.
        let cases3: [Case<5, 3>; 2] = [
            ([1, 3, 4, 6, 5], [4, 3, 3, 3, 3], [(1, 1); 3]),
            ([2, 2, 3, 5, 4], [3, 2, 1, 3, 3], [(0, 0), (1, 1), (1, 1)]),
        ];
        for (xd, wd, padding) in cases3 {
            let x = rng.tensor(xd, -1.0, 1.0, &device);
            let w = rng.tensor(wd, -1.0, 1.0, &device);
            let b = rng.tensor([wd[0]], -1.0, 1.0, &device);
            let out: [usize; 3] = std::array::from_fn(|i| xd[i + 2] + padding[i].0 + padding[i].1 + 1 - wd[i + 2]);
            let probe = rng.tensor([xd[0], wd[0], out[0], out[1], out[2]], -1.0, 1.0, &device);
            let ours = conv_and_grads(true, &x, &w, Some(&b), [1; 3], padding, &probe);
            let burns = conv_and_grads(false, &x, &w, Some(&b), [1; 3], padding, &probe);
            assert_close("y 3-D", &ours.3, &burns.3);
            assert_close("dx 3-D", &ours.0.unwrap(), &burns.0.unwrap());
            assert_close("dW 3-D", &ours.1, &burns.1);
            assert_close("db 3-D", &ours.2.unwrap(), &burns.2.unwrap());
        }
    }

    /// The output size along one axis: `(len + before + after − k) / s + 1`.
    fn out_len(len: usize, k: usize, s: usize, (a, b): (usize, usize)) -> usize {
        (len + a + b - k) / s + 1
    }

    #[test]
    fn strided_host_convolutions_give_burns_values_and_gradients() {
        // The FPN's 5×5 and 3×3 stride-2 layers (odd and even sizes: the last row of taps reaches the padding or
        // not), a stride along one axis only, and the regulariser's (1, 3, 3) stride-(1, 2, 2) layer; batch 2.
        let device = Device::flex().autodiff();
        let mut rng = Rng::new(15);
        let cases2: [StridedCase<4, 2>; 4] = [
            ([2, 3, 9, 8], [4, 3, 5, 5], [2, 2], [(2, 2), (2, 2)]),
            ([1, 4, 8, 7], [5, 4, 3, 3], [2, 2], [(1, 1), (1, 1)]),
            ([1, 2, 7, 9], [3, 2, 3, 3], [1, 2], [(1, 1), (1, 1)]),
            ([1, 2, 6, 6], [3, 2, 3, 3], [3, 3], [(0, 0), (1, 1)]),
        ];
        for (xd, wd, stride, padding) in cases2 {
            let x = rng.tensor(xd, -1.0, 1.0, &device);
            let w = rng.tensor(wd, -1.0, 1.0, &device);
            let b = rng.tensor([wd[0]], -1.0, 1.0, &device);
            assert!(takes(&x.clone().require_grad(), &w, 1, &stride, &[1, 1], &padding), "{xd:?} {wd:?}");
            let (oh, ow) = (out_len(xd[2], wd[2], stride[0], padding[0]), out_len(xd[3], wd[3], stride[1], padding[1]));
            let probe = rng.tensor([xd[0], wd[0], oh, ow], -1.0, 1.0, &device);
            let before = crate::host_runs(Kernel::Convolution);
            let ours = conv_and_grads(true, &x, &w, Some(&b), stride, padding, &probe);
            assert_eq!(crate::host_runs(Kernel::Convolution), before + 1, "the op of our own ran");
            let burns = conv_and_grads(false, &x, &w, Some(&b), stride, padding, &probe);
            let case = format!("{xd:?} {wd:?} stride {stride:?} {padding:?}");
            assert_close(&format!("y {case}"), &ours.3, &burns.3);
            assert_close(&format!("dx {case}"), &ours.0.unwrap(), &burns.0.unwrap());
            assert_close(&format!("dW {case}"), &ours.1, &burns.1);
            assert_close(&format!("db {case}"), &ours.2.unwrap(), &burns.2.unwrap());
        }
        // The regulariser's layer on a map of 7×6, and on the coarsest maps of a 64×64 input (4×4 → 2×2, 2×2 → 1×1).
        for xd in [[2, 3, 3, 7, 6], [1, 3, 2, 4, 4], [1, 3, 2, 2, 2]] {
            let (wd, stride, padding) = ([4, 3, 1, 3, 3], [1, 2, 2], [(0, 0), (1, 1), (1, 1)]);
            let x = rng.tensor(xd, -1.0, 1.0, &device);
            let w = rng.tensor(wd, -1.0, 1.0, &device);
            let out: [usize; 3] = std::array::from_fn(|i| out_len(xd[i + 2], wd[i + 2], stride[i], padding[i]));
            let probe = rng.tensor([xd[0], wd[0], out[0], out[1], out[2]], -1.0, 1.0, &device);
            let ours = conv_and_grads(true, &x, &w, None, stride, padding, &probe);
            let burns = conv_and_grads(false, &x, &w, None, stride, padding, &probe);
            assert_close(&format!("y 3-D strided {xd:?}"), &ours.3, &burns.3);
            assert_close(&format!("dx 3-D strided {xd:?}"), &ours.0.unwrap(), &burns.0.unwrap());
            assert_close(&format!("dW 3-D strided {xd:?}"), &ours.1, &burns.1);
        }
    }

    #[test]
    fn the_host_transposed_convolution_gives_burns_values_and_gradients() {
        // The regulariser's (1, 3, 3) stride-(1, 2, 2) layer with padding (0, 1, 1) and output padding (0, 1, 1)
        // (doubles H and W), without and with output padding, a 2×2 stride-2 kernel (DPT-like, no overlap),
        // a stride-1 case with depth taps; with and without a bias; batch 2.
        let device = Device::flex().autodiff();
        let mut rng = Rng::new(16);
        type TransposedCase = ([usize; 5], [usize; 5], [usize; 3], [usize; 3], [usize; 3]);
        let cases: [TransposedCase; 4] = [
            ([2, 4, 3, 5, 4], [4, 3, 1, 3, 3], [1, 2, 2], [0, 1, 1], [0, 1, 1]),
            ([1, 3, 2, 4, 5], [3, 2, 1, 3, 3], [1, 2, 2], [0, 1, 1], [0, 0, 0]),
            ([1, 2, 1, 3, 4], [2, 3, 1, 2, 2], [1, 2, 2], [0, 0, 0], [0, 0, 0]),
            ([1, 2, 4, 3, 3], [2, 2, 3, 3, 3], [1, 1, 1], [1, 1, 1], [0, 0, 0]),
        ];
        for (i, (xd, wd, stride, padding, padding_out)) in cases.into_iter().enumerate() {
            let x = rng.tensor(xd, -1.0, 1.0, &device);
            let w = rng.tensor(wd, -1.0, 1.0, &device);
            let b = (i % 2 == 0).then(|| rng.tensor([wd[1]], -1.0, 1.0, &device));
            assert!(takes_transpose(&x, &w, 1, &stride, &[1; 3], &padding, &padding_out), "{xd:?} {wd:?}");
            let out: [usize; 3] =
                std::array::from_fn(|a| (xd[a + 2] - 1) * stride[a] + wd[a + 2] + padding_out[a] - 2 * padding[a]);
            let probe = rng.tensor([xd[0], wd[1], out[0], out[1], out[2]], -1.0, 1.0, &device);
            let run = |ours: bool| {
                let (x, w) = (x.clone().require_grad(), w.clone().require_grad());
                let b = b.clone().map(Tensor::require_grad);
                let y = if ours {
                    host_conv_transpose(x.clone(), w.clone(), b.clone(), stride, padding, padding_out)
                } else {
                    let options = burn::tensor::ops::ConvTransposeOptions::new(stride, padding, padding_out, [1; 3], 1);
                    burn::tensor::module::conv_transpose3d(x.clone(), w.clone(), b.clone(), options)
                };
                assert_eq!(y.dims(), [xd[0], wd[1], out[0], out[1], out[2]]);
                let values = to_vec(&y);
                let g = (y * probe.clone()).sum().backward();
                let grad = |t: &Tensor<5>| to_vec(&t.grad(&g).expect("tracked"));
                (values, grad(&x), grad(&w), b.and_then(|b| b.grad(&g)).map(|g| to_vec(&g)))
            };
            let before = crate::host_runs(Kernel::TransposedConvolution);
            let ours = run(true);
            assert_eq!(crate::host_runs(Kernel::TransposedConvolution), before + 1, "the op of our own ran");
            let burns = run(false);
            let case = format!("{xd:?} {wd:?} stride {stride:?} padding {padding:?} out {padding_out:?}");
            assert_close(&format!("y {case}"), &ours.0, &burns.0);
            assert_close(&format!("dx {case}"), &ours.1, &burns.1);
            assert_close(&format!("dW {case}"), &ours.2, &burns.2);
            assert_eq!(ours.3.is_some(), b.is_some());
            if let (Some(a), Some(c)) = (ours.3, burns.3) {
                assert_close(&format!("db {case}"), &a, &c);
            }
        }
    }

    #[test]
    fn the_host_resize_gives_the_gathers_values_and_gradients() {
        // Against burn's differentiable form (two gathers per axis, host kernels off): up, down, mixed, one axis
        // kept, both corner conventions.
        let device = Device::flex().autodiff();
        let mut rng = Rng::new(14);
        let x = rng.tensor([2, 3, 5, 7], -1.0, 1.0, &device);
        for size in [[10, 14], [3, 4], [10, 4], [5, 12]] {
            for align in [true, false] {
                let probe = rng.tensor([2, 3, size[0], size[1]], -1.0, 1.0, &device);
                let run = || {
                    let x = x.clone().require_grad();
                    let y = crate::resize::bilinear_resize(x.clone(), size[0], size[1], align);
                    let values = to_vec(&y);
                    let g = (y * probe.clone()).sum().backward();
                    (values, to_vec(&x.grad(&g).expect("tracked")))
                };
                assert!(Placement::of(&x.clone().require_grad()).tracked_flex());
                let before = crate::host_runs(Kernel::TrackedResize);
                let ours = run();
                assert_eq!(crate::host_runs(Kernel::TrackedResize), before + 1, "the op of our own ran");
                let gathers = without_host_kernels(run);
                assert_eq!(crate::host_runs(Kernel::TrackedResize), before + 1, "switched off: the gathers");
                assert_close(&format!("y {size:?} {align}"), &ours.0, &gathers.0);
                assert_close(&format!("dx {size:?} {align}"), &ours.1, &gathers.1);
            }
        }
    }

    #[test]
    fn an_untracked_input_gets_no_gradient_and_the_weight_still_learns() {
        // The first layer of a network: images are constants, the weight is a parameter.
        let device = Device::flex().autodiff();
        let mut rng = Rng::new(12);
        let x = rng.tensor([1, 2, 5, 6], -1.0, 1.0, &device);
        let w = rng.tensor([3, 2, 3, 3], -1.0, 1.0, &device).require_grad();
        let probe = rng.tensor([1, 3, 5, 6], -1.0, 1.0, &device);
        let options = burn::tensor::ops::ConvOptions::new([1, 1], [1, 1], [1, 1], 1);
        let grad = |host: bool| {
            let run = || {
                let y = crate::conv::conv2d(x.clone(), w.clone(), None, options.clone());
                let g = (y * probe.clone()).sum().backward();
                (x.grad(&g).is_none(), to_vec(&w.grad(&g).expect("tracked")))
            };
            if host { run() } else { without_host_kernels(run) }
        };
        let (ours, burns) = (grad(true), grad(false));
        assert!(ours.0 && burns.0, "a constant input has no gradient");
        assert_close("dW", &ours.1, &burns.1);
    }

    #[test]
    fn only_grouped_free_undilated_non_pointwise_flex_convolutions_are_taken() {
        let mut rng = Rng::new(13);
        let flex = Device::flex().autodiff();
        let x = rng.tensor([1, 2, 5, 6], -1.0, 1.0, &flex).require_grad();
        let w = rng.tensor([3, 2, 3, 3], -1.0, 1.0, &flex);
        let same = [(1, 1), (1, 1)];
        assert!(takes(&x, &w, 1, &[1, 1], &[1, 1], &same));
        let constant = rng.tensor([1, 2, 5, 6], -1.0, 1.0, &flex);
        assert!(takes(&constant, &w, 1, &[1, 1], &[1, 1], &same), "untracked on the autodiff device");
        let plain = Device::flex();
        let (xp, wp) = (rng.tensor([1, 2, 5, 6], -1.0, 1.0, &plain), rng.tensor([3, 2, 3, 3], -1.0, 1.0, &plain));
        assert!(takes(&xp, &wp, 1, &[1, 1], &[1, 1], &same), "inference on plain flex");
        assert!(takes(&x, &w, 1, &[2, 1], &[1, 1], &same), "strided");
        assert!(!takes(&x, &w, 2, &[1, 1], &[1, 1], &same), "grouped");
        assert!(!takes(&x, &w, 1, &[1, 1], &[2, 1], &same), "dilated");
        assert!(!takes(&x, &w, 1, &[1, 1], &[1, 1], &[(3, 1), (1, 1)]), "padding beyond the kernel");
        let pointwise = rng.tensor([3, 2, 1, 1], -1.0, 1.0, &flex);
        assert!(!takes(&x, &pointwise, 1, &[1, 1], &[1, 1], &[(0, 0), (0, 0)]), "1×1");
        let nd = crate::test_support::ndarray().autodiff();
        let (xn, wn) =
            (rng.tensor([1, 2, 5, 6], -1.0, 1.0, &nd).require_grad(), rng.tensor([3, 2, 3, 3], -1.0, 1.0, &nd));
        assert!(!takes(&xn, &wn, 1, &[1, 1], &[1, 1], &same), "ndarray keeps burn's convolution");
        assert!(!without_host_kernels(|| takes(&x, &w, 1, &[1, 1], &[1, 1], &same)), "host kernels off");
    }
}

/// The ConvGRU cell around its candidate convolution as one op with its own backward pass ([`crate::gru`]):
/// burn's autodiff runs the cell as a dozen ops, each keeping and reading back full-size maps (narrows, sums,
/// sigmoids, products) and each narrow's backward pass a zeroed full-size gradient; here the forward pass keeps z,
/// r and c = tanh(·) and the backward pass is two element-wise passes around the candidate's input gradient.
#[backend_extension(Flex, Autodiff)]
pub trait HostGruBackend: Backend {
    /// `h [B, n, H, W]`, `from_x [B, 3n, H, W]`, `from_h [B, 2n, H, W]`, the candidate's kernel `[n, n, k, k]`
    /// (odd k, applied with padding k/2, no bias) → h' `[B, n, H, W]` ([`crate::gru::gru_update`]).
    fn host_gru(
        h: FloatTensor<Self>,
        from_x: FloatTensor<Self>,
        from_h: FloatTensor<Self>,
        candidate: FloatTensor<Self>,
    ) -> FloatTensor<Self>;
}

/// What the cell's forward pass keeps for its backward pass, `[B, n, H, W]` each.
#[derive(Clone, Debug)]
struct GruKept {
    z: Vec<f32>,
    r: Vec<f32>,
    c: Vec<f32>,
}

/// The candidate convolution of a cell with hidden state `[B, n, H, W]` and kernel `[n, n, k, k]` (odd k, "same"
/// padding k/2).
fn candidate_geometry(h: [usize; 4], kernel: usize) -> ConvGeometry {
    let [b, n, height, width] = h;
    let padding = kernel / 2;
    ConvGeometry {
        input: [b, n, 1, height, width],
        kernel: [n, 1, kernel, kernel],
        stride: [1; 3],
        padding: [(0, 0), (padding, padding), (padding, padding)],
    }
}

/// The cell's forward pass: h' and what its backward pass keeps.
fn gru_forward(
    h: &[f32],
    fx: &[f32],
    fh: &[f32],
    kernel: &[f32],
    shape: [usize; 4],
    kernel_size: usize,
) -> (Vec<f32>, GruKept) {
    use crate::gru::{blend_keeping, gate_plane, plane_of, update_and_reset_keeping};
    let [b, n, height, width] = shape;
    let plane = height * width;
    let len = b * n * plane;
    let (mut z, mut r, mut rh) = (vec![0.0f32; len], vec![0.0f32; len], vec![0.0f32; len]);
    z.par_chunks_mut(plane).zip(r.par_chunks_mut(plane)).zip(rh.par_chunks_mut(plane)).enumerate().for_each(
        |(bc, ((z, r), rh))| {
            let hp = plane_of(h, plane, bc);
            let (hz, hr) = (gate_plane(fh, plane, 2, n, bc, 0), gate_plane(fh, plane, 2, n, bc, 1));
            let (xz, xr) = (gate_plane(fx, plane, 3, n, bc, 0), gate_plane(fx, plane, 3, n, bc, 1));
            update_and_reset_keeping([z, r, rh], [hz, xz, hr, xr, hp]);
        },
    );
    let (candidate, _) = conv3d_pixel_major(&rh, kernel, None, &candidate_geometry(shape, kernel_size));
    drop(rh);
    let (mut out, mut c) = (vec![0.0f32; len], vec![0.0f32; len]);
    out.par_chunks_mut(plane).zip(c.par_chunks_mut(plane)).enumerate().for_each(|(bc, (o, c))| {
        let at = |v| plane_of(v, plane, bc);
        blend_keeping(o, c, [at(h), at(&z), at(&candidate), gate_plane(fx, plane, 3, n, bc, 2)]);
    });
    (out, GruKept { z, r, c })
}

impl HostGruBackend for Flex {
    fn host_gru(
        h: FloatTensor<Self>,
        from_x: FloatTensor<Self>,
        from_h: FloatTensor<Self>,
        candidate: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        gru_on_flex([h, from_x, from_h, candidate]).0
    }
}

/// [`gru_forward`] on flex tensors `[h, from_x, from_h, candidate]`: h' and what the backward pass keeps.
fn gru_on_flex(inputs: [FloatTensor<Flex>; 4]) -> (FloatTensor<Flex>, GruKept) {
    let (shape, kernel_size) = (inputs[0].shape().dims::<4>(), inputs[3].shape()[2]);
    let [h, fx, fh, w] = inputs.map(contiguous);
    let (out, kept) = gru_forward(slice(&h), slice(&fx), slice(&fh), slice(&w), shape, kernel_size);
    (flex_tensor(out, shape), kept)
}

/// The cell's backward step: parents h, from_x, from_h and the candidate's kernel; state the checkpoints of h
/// and of the kernel and what the forward pass kept.
#[derive(Debug)]
struct HostGruBackward;

impl Backward<Flex, 4> for HostGruBackward {
    type State = (NodeId, NodeId, GruKept);

    fn backward(self, ops: Ops<Self::State, 4>, grads: &mut Gradients, checkpointer: &mut Checkpointer) {
        use crate::gru::{blend_backward, hidden_backward, plane_of, reset_gate_backward, update_gate_backward};
        let [node_h, node_fx, node_fh, node_w] = ops.parents;
        let grad = contiguous(grads.consume::<Flex>(&ops.node));
        let (h_state, w_state, GruKept { z, r, c }) = ops.state;
        let h = contiguous(checkpointer.retrieve_node_output::<FloatTensor<Flex>>(h_state));
        let w = contiguous(checkpointer.retrieve_node_output::<FloatTensor<Flex>>(w_state));
        let (shape, w_shape) = (h.shape().dims::<4>(), w.shape().dims::<4>());
        let [b, n, height, width] = shape;
        let plane = height * width;
        let len = b * n * plane;
        let (g, h, w) = (slice(&grad), slice(&h), slice(&w));
        // Through the blend: ∂z and ∂pre, the candidate's pre-activation gradient.
        let (mut dz, mut dpre) = (vec![0.0f32; len], vec![0.0f32; len]);
        dz.par_chunks_mut(plane).zip(dpre.par_chunks_mut(plane)).enumerate().for_each(|(bc, (dz, dpre))| {
            let at = |v| plane_of(v, plane, bc);
            blend_backward([dz, dpre], [at(g), at(h), at(&z), at(&c)]);
        });
        drop(c);
        // Through the candidate convolution: ∂(r ⊙ h), and its kernel's gradient from r ⊙ h (recomputed in one pass
        // rather than kept: one full-size map less held from the forward pass to the backward).
        let geometry = candidate_geometry(shape, w_shape[2]);
        let drh = conv3d_input_grad_pixel_major(&dpre, w, &geometry);
        if let Some(node) = node_w {
            let rh: Vec<f32> = r.par_iter().zip(h.par_iter()).map(|(r, h)| r * h).collect();
            let dw = conv3d_weight_grad_pixel_major(&rh, &dpre, &geometry);
            grads.register::<Flex>(node.id, flex_tensor(dw, w_shape));
        }
        // Through the gates: ∂(from_x) = [∂a_z, ∂a_r, ∂pre] per item, ∂(from_h) = [∂a_z, ∂a_r].
        let mut dfx = vec![0.0f32; 3 * len];
        dfx.par_chunks_mut(plane).enumerate().for_each(|(j, out)| {
            // Plane j of [B, 3n, plane] is gate j / n % 3 of hidden channel (item j / 3n, channel j % n).
            let at = |v| plane_of(v, plane, j / (3 * n) * n + j % n);
            match j / n % 3 {
                0 => update_gate_backward(out, [at(&dz), at(&z)]),
                1 => reset_gate_backward(out, [at(&drh), at(h), at(&r)]),
                _ => out.copy_from_slice(at(&dpre)),
            }
        });
        if let Some(node) = node_h {
            let mut dh = vec![0.0f32; len];
            dh.par_chunks_mut(plane).enumerate().for_each(|(bc, dh)| {
                let at = |v| plane_of(v, plane, bc);
                hidden_backward(dh, [at(g), at(&drh), at(&r), at(&z)]);
            });
            grads.register::<Flex>(node.id, flex_tensor(dh, shape));
        }
        if let Some(node) = node_fh {
            let mut dfh = vec![0.0f32; 2 * len];
            dfh.par_chunks_mut(2 * n * plane).zip(dfx.par_chunks(3 * n * plane)).for_each(|(dfh, dfx)| {
                dfh.copy_from_slice(&dfx[..2 * n * plane]);
            });
            grads.register::<Flex>(node.id, flex_tensor(dfh, [b, 2 * n, height, width]));
        }
        if let Some(node) = node_fx {
            grads.register::<Flex>(node.id, flex_tensor(dfx, [b, 3 * n, height, width]));
        }
    }
}

impl<C: CheckpointStrategy> HostGruBackend for Autodiff<Flex, C> {
    fn host_gru(
        h: FloatTensor<Self>,
        from_x: FloatTensor<Self>,
        from_h: FloatTensor<Self>,
        candidate: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        let parents = [h.node(), from_x.node(), from_h.node(), candidate.node()];
        match HostGruBackward.prepare::<C>(parents).compute_bound().stateful() {
            OpsKind::Tracked(mut prep) => {
                let h_state = prep.checkpoint(&h);
                let w_state = prep.checkpoint(&candidate);
                let inputs =
                    [h.into_primitive(), from_x.into_primitive(), from_h.into_primitive(), candidate.into_primitive()];
                let (out, kept) = gru_on_flex(inputs);
                prep.finish((h_state, w_state, kept), out)
            }
            OpsKind::UnTracked(prep) => prep.finish(Flex::host_gru(
                h.into_primitive(),
                from_x.into_primitive(),
                from_h.into_primitive(),
                candidate.into_primitive(),
            )),
        }
    }
}

/// The ConvGRU cell through [`HostGruBackend`] (f32 on flex, chosen by [`crate::gru::gru_update`]).
pub(crate) fn host_gru(h: Tensor<4>, from_x: Tensor<4>, from_h: Tensor<4>, candidate: Tensor<4>) -> Tensor<4> {
    let y = Tensor::<4>::from_dispatch(<Dispatch as HostGruBackend>::host_gru(
        h.into_dispatch(),
        from_x.into_dispatch(),
        from_h.into_dispatch(),
        candidate.clone().into_dispatch(),
    ));
    crate::conv::count_macs(&y, &candidate.dims());
    y
}
