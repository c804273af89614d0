//! Tensor operations the modules share: resizing, and host kernels for the CPU backends' inference.

pub mod conv;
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

/// Whether the host kernels are on for this thread (see [`without_host_kernels`]).
pub(crate) fn host_kernels_on() -> bool {
    HOST_KERNELS.with(Cell::get)
}

/// Whether a host kernel may replace burn's op for `x`: f32 on the flex or ndarray device, and no gradient to keep
/// (a tensor tracked by autodiff goes through burn, whose backward pass needs its own op; an untracked one on an
/// autodiff device, as the frozen DFM's in training, does not). The GPU backends always keep burn's kernels.
pub(crate) fn runs_on_host<const D: usize>(x: &Tensor<D>) -> bool {
    if x.dtype() != DType::F32 || x.is_tracked() || !HOST_KERNELS.with(Cell::get) {
        return false;
    }
    let device = x.device().inner();
    #[allow(deprecated)] // ndarray is still a supported CPU device here
    let ndarray = Device::ndarray();
    device == Device::flex() || device == ndarray
}
