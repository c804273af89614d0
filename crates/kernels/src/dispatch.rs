//! The one place that decides whether a host kernel or burn's op runs: where a tensor is ([`Placement`]), the
//! switch that turns the host kernels off for comparisons ([`HostKernels`]), and the probe that counts the host
//! kernels that ran ([`host_runs`]).
//!
//! The rule every entry of this crate follows: a host kernel runs for f32 tensors on the flex or ndarray device
//! while the switch is on; which one depends on whether autodiff tracks the input (untracked: a kernel without
//! backward pass; tracked, on flex only: an op of [`crate::flex_autodiff`] with its own backward pass). Everything
//! else — the GPU backends, other dtypes, ndarray's tracked tensors — runs burn's op, unchanged.

use std::cell::Cell;
use std::marker::PhantomData;

use burn::tensor::{DType, Device, Tensor};

thread_local! {
    static HOST_KERNELS: Cell<bool> = const { Cell::new(true) };
    static RUNS: Cell<[u64; Kernel::COUNT]> = const { Cell::new([0; Kernel::COUNT]) };
}

/// The host-kernel switch of this thread, set for as long as the guard lives: while a [`HostKernels::disabled`]
/// guard is held, burn's ops run everywhere, for comparisons that must not depend on float summation order (the
/// host kernels agree with burn's only up to rounding). Dropping the guard restores the state it found, also when
/// the scope unwinds from a panic; guards nest. On by default; the GPU backends always keep burn's kernels.
///
/// ```
/// use kernels::HostKernels;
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
    previous: bool,
    // Not `Send`: the guard must drop on the thread whose switch it set.
    _this_thread: PhantomData<*const ()>,
}

impl HostKernels {
    fn set(on: bool) -> Self {
        Self { previous: HOST_KERNELS.with(|s| s.replace(on)), _this_thread: PhantomData }
    }

    /// Turns the host kernels off on this thread until the guard drops.
    pub fn disabled() -> Self {
        Self::set(false)
    }

    /// Turns the host kernels on on this thread until the guard drops (inside a [`HostKernels::disabled`] scope).
    pub fn enabled() -> Self {
        Self::set(true)
    }

    /// Whether the host kernels may run on this thread now.
    pub fn active() -> bool {
        HOST_KERNELS.with(Cell::get)
    }
}

impl Drop for HostKernels {
    fn drop(&mut self) {
        HOST_KERNELS.with(|s| s.set(self.previous));
    }
}

/// Runs `f` under a [`HostKernels::disabled`] guard: burn's ops everywhere, restored after (also on a panic).
pub fn without_host_kernels<R>(f: impl FnOnce() -> R) -> R {
    let _burn_ops = HostKernels::disabled();
    f()
}

/// The host kernels, as [`host_runs`] counts them: one count per call of an entry that took its host kernel.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Kernel {
    /// A convolution through [`crate::flex_autodiff`]'s op on flex (tracked or not, strided or not).
    Convolution,
    /// A transposed convolution through [`crate::flex_autodiff`]'s op on flex (tracked or not).
    TransposedConvolution,
    /// A convolution through the pixel-major lowering of a host copy (ndarray, where untracked).
    LoweredConvolution,
    /// The bilinear resize in one host pass (untracked).
    Resize,
    /// The bilinear resize with its own backward pass (tracked, flex).
    TrackedResize,
    /// Scaled dot-product attention (untracked).
    Attention,
    /// GELU or SiLU in place (untracked).
    Activation,
    /// The fused cost volume (untracked).
    CostVolume,
    /// The ConvGRU gate arithmetic (untracked).
    GruGates,
    /// The ConvGRU gates and candidate convolution as one op with its own backward pass (tracked, flex).
    TrackedGru,
    /// The leaky ReLU in one pass each way (flex, tracked or not).
    LeakyRelu,
}

impl Kernel {
    const COUNT: usize = 11;

    fn index(self) -> usize {
        self as usize
    }
}

/// How many times `kernel`'s host path ran on this thread since it started: a probe for tests that must know a
/// host kernel ran, not only that the result is right (burn's op would give the same values).
pub fn host_runs(kernel: Kernel) -> u64 {
    RUNS.with(Cell::get)[kernel.index()]
}

/// Counts one run of `kernel` on this thread.
pub(crate) fn ran(kernel: Kernel) {
    bump(&RUNS, kernel.index());
}

/// Adds one to entry `i` of a thread's counters (the host kernels' runs here, the reads of [`crate::readback`]).
pub(crate) fn bump<const N: usize>(counters: &'static std::thread::LocalKey<Cell<[u64; N]>>, i: usize) {
    counters.with(|cell| {
        let mut counts = cell.get();
        counts[i] += 1;
        cell.set(counts);
    });
}

/// Where a tensor is, as far as the choice of kernel goes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Placement {
    /// burn's ops: a GPU backend, a dtype other than f32, or the host kernels switched off.
    Burn,
    /// f32 on the flex device (under autodiff or not); `tracked` when autodiff keeps its gradient.
    Flex {
        /// Whether autodiff tracks the tensor.
        tracked: bool,
    },
    /// f32 on the ndarray device.
    Ndarray {
        /// Whether autodiff tracks the tensor.
        tracked: bool,
    },
}

impl Placement {
    /// Where `x` is; [`Placement::Burn`] while a [`HostKernels::disabled`] guard is held.
    pub(crate) fn of<const D: usize>(x: &Tensor<D>) -> Self {
        if x.dtype() != DType::F32 || !HostKernels::active() {
            return Self::Burn;
        }
        let device = x.device().inner();
        #[allow(deprecated)] // ndarray is still a supported CPU device here
        let ndarray = Device::ndarray();
        let tracked = x.is_tracked();
        if device == Device::flex() {
            Self::Flex { tracked }
        } else if device == ndarray {
            Self::Ndarray { tracked }
        } else {
            Self::Burn
        }
    }

    /// An untracked f32 tensor on a CPU backend: a host kernel without backward pass may replace burn's op.
    pub(crate) fn untracked_host(self) -> bool {
        matches!(self, Self::Flex { tracked: false } | Self::Ndarray { tracked: false })
    }

    /// f32 on flex, tracked or not: the ops of [`crate::flex_autodiff`] apply.
    pub(crate) fn flex(self) -> bool {
        matches!(self, Self::Flex { .. })
    }

    /// Tracked f32 on flex: an op of [`crate::flex_autodiff`] with its own backward pass replaces burn's.
    pub(crate) fn tracked_flex(self) -> bool {
        self == Self::Flex { tracked: true }
    }
}

/// Whether every tensor is untracked f32 on a CPU backend ([`Placement::untracked_host`]).
pub(crate) fn all_untracked_host<const D: usize>(xs: &[&Tensor<D>]) -> bool {
    xs.iter().all(|x| Placement::of(x).untracked_host())
}

/// The values of an f32 tensor on the host, for the host kernels (after [`Placement`] chose one).
pub(crate) fn host_values<const D: usize>(x: Tensor<D>) -> Vec<f32> {
    x.into_data().try_into_vec::<f32>().expect("f32, checked by Placement::of")
}

#[cfg(test)]
mod tests {
    use super::*;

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
            let unwound = std::panic::catch_unwind(|| without_host_kernels(|| panic!("inside the closure")));
            assert!(unwound.is_err());
            assert!(!HostKernels::active(), "the closure form restores too");
        }
        assert!(HostKernels::active());
    }

    #[test]
    fn placement_follows_device_dtype_tracking_and_the_switch() {
        let flex = Device::flex();
        let x = Tensor::<2>::zeros([2, 2], &flex);
        assert_eq!(Placement::of(&x), Placement::Flex { tracked: false });
        let ad = flex.autodiff();
        let untracked = Tensor::<2>::zeros([2, 2], &ad);
        assert_eq!(Placement::of(&untracked), Placement::Flex { tracked: false }, "autodiff, no gradient kept");
        let tracked = untracked.require_grad();
        assert!(Placement::of(&tracked).tracked_flex() && !Placement::of(&tracked).untracked_host());
        let nd = crate::test_support::ndarray();
        assert_eq!(Placement::of(&Tensor::<2>::zeros([2, 2], &nd)), Placement::Ndarray { tracked: false });
        let tracked_nd = Tensor::<2>::zeros([2, 2], &nd.autodiff()).require_grad();
        assert!(!Placement::of(&tracked_nd).untracked_host() && !Placement::of(&tracked_nd).flex());
        assert_eq!(Placement::of(&x.clone().cast(DType::F64)), Placement::Burn, "f64: burn's ops");
        let _off = HostKernels::disabled();
        assert_eq!(Placement::of(&x), Placement::Burn, "switched off");
    }

    #[test]
    fn the_probe_counts_per_kernel_and_thread() {
        let before = host_runs(Kernel::Resize);
        ran(Kernel::Resize);
        assert_eq!(host_runs(Kernel::Resize), before + 1);
        let other = std::thread::spawn(|| host_runs(Kernel::Resize)).join().unwrap();
        assert_eq!(other, 0, "another thread's count is its own");
    }
}
