//! Tensor operations the modules share: resizing, and host kernels for the CPU backends (inference, and on flex the
//! trained convolutions and resizes with their own backward pass: [`host_conv`]).

pub mod attention;
pub mod conv;
pub mod fast_math;
pub mod host_conv;
pub mod resize;

use std::cell::Cell;

use burn::tensor::{DType, Device, Tensor};

thread_local! {
    static HOST_KERNELS: Cell<bool> = const { Cell::new(true) };
}

/// Runs `f` with the host kernels off on this thread, burn's ops everywhere: for comparisons that must not depend
/// on float summation order (the host kernels agree with burn's only up to rounding).
pub fn without_host_kernels<R>(f: impl FnOnce() -> R) -> R {
    let previous = HOST_KERNELS.with(|on| on.replace(false));
    let result = f();
    HOST_KERNELS.with(|on| on.set(previous));
    result
}

/// f32 on the flex device (or, with `ndarray_too`, the ndarray device), with the host kernels on for this thread
/// (see [`without_host_kernels`]). The GPU backends always keep burn's kernels.
pub(crate) fn on_a_host_device<const D: usize>(x: &Tensor<D>, ndarray_too: bool) -> bool {
    if x.dtype() != DType::F32 || !HOST_KERNELS.with(Cell::get) {
        return false;
    }
    let device = x.device().inner();
    #[allow(deprecated)] // ndarray is still a supported CPU device here
    let ndarray = Device::ndarray();
    device == Device::flex() || (ndarray_too && device == ndarray)
}

/// Whether a host kernel may replace burn's op for `x`: f32 on the flex or ndarray device, and no gradient to keep
/// (an untracked tensor on an autodiff device, as the frozen DFM's in training, counts). Tracked tensors take
/// [`host_conv`]'s ops on flex ([`tracked_on_flex`]) and burn's elsewhere.
pub(crate) fn runs_on_host<const D: usize>(x: &Tensor<D>) -> bool {
    !x.is_tracked() && on_a_host_device(x, true)
}

/// Whether `x` is tracked by autodiff, f32 on the flex device, with the host kernels on: where [`host_conv`]'s ops,
/// which have their own backward pass, replace burn's.
pub(crate) fn tracked_on_flex<const D: usize>(x: &Tensor<D>) -> bool {
    x.is_tracked() && on_a_host_device(x, false)
}
