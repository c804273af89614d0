//! Tensor operations the modules share: resizing, and host kernels for the CPU backends (inference, and on flex the
//! trained convolutions and resizes with their own backward pass: [`host_conv`]).

pub(crate) mod attention;
pub mod conv;
pub(crate) mod fast_math;
pub(crate) mod host_conv;
pub(crate) mod resize;

use std::cell::Cell;
use std::thread::LocalKey;

use burn::tensor::{DType, Device, Tensor};

thread_local! {
    static HOST_KERNELS: Cell<bool> = const { Cell::new(true) };
}

/// Runs `f` with the host kernels off on this thread, burn's ops everywhere: for comparisons that must not depend
/// on float summation order (the host kernels agree with burn's only up to rounding).
pub fn without_host_kernels<R>(f: impl FnOnce() -> R) -> R {
    with_thread_flag(&HOST_KERNELS, false, f)
}

/// Runs `f` with this thread's `flag` set to `value`, and restores it after.
pub(crate) fn with_thread_flag<R>(flag: &'static LocalKey<Cell<bool>>, value: bool, f: impl FnOnce() -> R) -> R {
    let previous = flag.with(|on| on.replace(value));
    let result = f();
    flag.with(|on| on.set(previous));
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

/// The values of an f32 tensor on the host, for the host kernels (after [`runs_on_host`] or [`tracked_on_flex`]).
pub(crate) fn host_values<const D: usize>(x: Tensor<D>) -> Vec<f32> {
    x.into_data().try_into_vec::<f32>().expect("f32, checked by runs_on_host")
}

/// One operand of [`gemm_strided`]: `(buffer, offset, row stride, column stride)`.
pub(crate) type Operand<'a> = (&'a [f32], usize, usize, usize);

/// `dst[i·rs + j·cs] (+)= Σ_l lhs[i, l]·rhs[l, j]` for `[m, n, k]` (accumulated into `dst` where `accumulate`,
/// overwritten otherwise), every operand addressed through its strides: the one checked entry to `gemm::gemm`
/// (a pointer-and-strides API) for the host kernels.
#[allow(unsafe_code)]
pub(crate) fn gemm_strided(
    dst: &mut [f32],
    [m, n, k]: [usize; 3],
    (dst_rs, dst_cs): (usize, usize),
    (lhs, lhs_at, lhs_rs, lhs_cs): Operand<'_>,
    (rhs, rhs_at, rhs_rs, rhs_cs): Operand<'_>,
    accumulate: bool,
    parallelism: gemm::Parallelism,
) {
    let last = |at: usize, rs: usize, cs: usize, rows: usize, cols: usize| at + (rows - 1) * rs + (cols - 1) * cs;
    if m == 0 || n == 0 {
        return;
    }
    assert!(last(0, dst_rs, dst_cs, m, n) < dst.len(), "output bounds");
    assert!(k == 0 || last(lhs_at, lhs_rs, lhs_cs, m, k) < lhs.len(), "left operand bounds");
    assert!(k == 0 || last(rhs_at, rhs_rs, rhs_cs, k, n) < rhs.len(), "right operand bounds");
    // SAFETY: the asserts keep every access in bounds (the largest index of each operand is checked, strides are
    // non-negative). `dst` is a distinct mutable borrow, so it aliases neither operand; unless `accumulate`,
    // `read_dst = false`, so `dst` need not be initialised.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            dst_cs as isize,
            dst_rs as isize,
            accumulate,
            lhs.as_ptr().add(lhs_at),
            lhs_cs as isize,
            lhs_rs as isize,
            rhs.as_ptr().add(rhs_at),
            rhs_cs as isize,
            rhs_rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}
