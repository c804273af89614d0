//! Tensor operations the modules share: resizing, and host kernels for the CPU backends (inference, and on flex the
//! trained convolutions and resizes with their own backward pass: [`host_conv`]).

pub(crate) mod attention;
pub mod conv;
pub(crate) mod fast_math;
pub(crate) mod host_conv;
pub(crate) mod resize;

use std::cell::Cell;
use std::marker::PhantomData;
use std::thread::LocalKey;

use burn::tensor::{DType, Device, Tensor};

thread_local! {
    static HOST_KERNELS: Cell<bool> = const { Cell::new(true) };
}

/// The host-kernel switch of this thread, set for as long as the guard lives: while a [`HostKernels::disabled`]
/// guard is held, burn's ops run everywhere, for comparisons that must not depend on float summation order (the
/// host kernels agree with burn's only up to rounding). Dropping the guard restores the state it found, also when
/// the scope unwinds from a panic; guards nest. On by default; the GPU backends always keep burn's kernels.
///
/// ```
/// use model::ops::HostKernels;
/// assert!(HostKernels::active());
/// {
///     let _burn_ops = HostKernels::disabled();
///     assert!(!HostKernels::active());
/// }
/// assert!(HostKernels::active());
/// ```
#[derive(Debug)]
#[must_use = "the host kernels come back on when the guard drops: bind it (`let _guard = ...`)"]
pub struct HostKernels {
    _switch: ThreadFlag,
}

impl HostKernels {
    /// Turns the host kernels off on this thread until the guard drops.
    pub fn disabled() -> Self {
        Self { _switch: ThreadFlag::set(&HOST_KERNELS, false) }
    }

    /// Turns the host kernels on on this thread until the guard drops (inside a [`HostKernels::disabled`] scope).
    pub fn enabled() -> Self {
        Self { _switch: ThreadFlag::set(&HOST_KERNELS, true) }
    }

    /// Whether the host kernels may run on this thread now.
    pub fn active() -> bool {
        HOST_KERNELS.with(Cell::get)
    }
}

/// Runs `f` under a [`HostKernels::disabled`] guard: burn's ops everywhere, restored after (also on a panic).
pub fn without_host_kernels<R>(f: impl FnOnce() -> R) -> R {
    let _burn_ops = HostKernels::disabled();
    f()
}

/// A thread-local flag set to a value for a scope: dropping the guard restores the value it found, so a panic
/// inside the scope cannot leave the flag set. Not `Send` (it must drop on the thread whose flag it set).
#[derive(Debug)]
#[must_use = "the flag is restored when the guard drops"]
pub(crate) struct ThreadFlag {
    flag: &'static LocalKey<Cell<bool>>,
    previous: bool,
    _this_thread: PhantomData<*const ()>,
}

impl ThreadFlag {
    /// Sets this thread's `flag` to `value` until the guard drops.
    pub(crate) fn set(flag: &'static LocalKey<Cell<bool>>, value: bool) -> Self {
        let previous = flag.with(|on| on.replace(value));
        Self { flag, previous, _this_thread: PhantomData }
    }
}

impl Drop for ThreadFlag {
    fn drop(&mut self) {
        self.flag.with(|on| on.set(self.previous));
    }
}

/// f32 on the flex device (or, with `ndarray_too`, the ndarray device), with the host kernels on for this thread
/// (see [`HostKernels`]). The GPU backends always keep burn's kernels.
pub(crate) fn on_a_host_device<const D: usize>(x: &Tensor<D>, ndarray_too: bool) -> bool {
    if x.dtype() != DType::F32 || !HostKernels::active() {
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

#[cfg(test)]
mod tests {
    use super::HostKernels;

    #[test]
    fn a_panic_inside_a_host_kernel_guard_restores_the_switch() {
        assert!(HostKernels::active(), "on by default");
        let unwound = std::panic::catch_unwind(|| {
            let _burn_ops = HostKernels::disabled();
            assert!(!HostKernels::active(), "off inside the guarded scope");
            panic!("a panic inside the guarded scope");
        });
        assert!(unwound.is_err(), "the scope panicked");
        assert!(HostKernels::active(), "the guard restored the switch on unwind");
        // Guards nest: each drop restores what its guard found.
        {
            let _off = HostKernels::disabled();
            {
                let _on = HostKernels::enabled();
                assert!(HostKernels::active());
            }
            assert!(!HostKernels::active(), "the inner guard restored the outer one's state");
            let unwound = std::panic::catch_unwind(|| super::without_host_kernels(|| panic!("inside the closure")));
            assert!(unwound.is_err());
            assert!(!HostKernels::active(), "the closure form restores too");
        }
        assert!(HostKernels::active());
    }
}
