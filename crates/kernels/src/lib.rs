//! The CPU host kernels of M2Depth and the one entry per operation that chooses between them and burn's op.
//!
//! Every operation the network runs through a host kernel has one entry here, and the entry alone decides
//! ([`dispatch`]): f32 on the flex or ndarray device runs the host kernel — where no gradient is kept one without a
//! backward pass, tracked on flex an op with its own backward pass ([`flex_autodiff`]) — and everything else,
//! the GPU backends included, runs burn's op unchanged. The network (crate `model`) calls these entries and never
//! branches on a backend itself.
//!
//! | operation | entry | host kernel |
//! |---|---|---|
//! | convolution 2-D / 3-D | [`conv::Convolve`], [`conv::conv2d`] | [`conv::conv3d_pixel_major`] (pixel-major GEMM lowering), with its backward pass on flex |
//! | bilinear resize | [`resize::bilinear_resize`], [`resize::upsample2x`] | [`resize::resize_planes`] and its adjoint [`resize::resize_planes_adjoint`] |
//! | attention | [`attention::attention`], [`attention::fused_self_attention`] | [`attention::attention_host`] (two GEMMs around a vectorised softmax) |
//! | GELU, SiLU | [`activation::gelu`], [`activation::silu`] | [`fast_math`]'s vectorised loops |
//! | the MVS cost volume | [`cost_volume::cost_volume`] | one pass per reference pixel (warp, sample, group correlation, visibility weights) |
//! | the ConvGRU gates | [`gru::gru_update`] | two passes over the gate maps around the candidate convolution; tracked on flex, the cell as one op with its own backward pass |
//!
//! The general kernels (the convolution lowering and its weight gradient, the resize and its adjoint, the
//! attention, the vectorised activations) take slices and shapes only, no M2Depth type. [`profile`] times the
//! network's modules and counts the convolutions' multiply–accumulates; [`host_runs`] counts the host kernels that
//! ran, for tests; [`readback`] is the one way the network reads a tensor back to the host, counted per reason.
//!
//! ```
//! use burn::tensor::{Device, Tensor};
//! use kernels::{Kernel, host_runs, resize::bilinear_resize};
//!
//! let x = Tensor::<4>::ones([1, 2, 4, 4], &Device::flex());
//! let before = host_runs(Kernel::Resize);
//! let y = bilinear_resize(x, 8, 8, false);
//! assert_eq!(y.dims(), [1, 2, 8, 8]);
//! assert_eq!(host_runs(Kernel::Resize), before + 1, "an untracked f32 tensor on flex: the host pass ran");
//! ```
#![warn(missing_docs)]

pub mod activation;
pub mod attention;
pub mod conv;
pub mod cost_volume;
pub mod dispatch;
pub mod fast_math;
pub mod flex_autodiff;
mod gemm;
pub mod gru;
pub mod profile;
pub mod readback;
pub mod resize;
#[doc(hidden)]
pub mod test_support;
pub mod transpose;

pub use dispatch::{HostKernels, Kernel, host_runs, without_host_kernels};
