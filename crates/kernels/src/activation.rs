//! GELU and SiLU on any tensor: the vectorised loops of [`crate::fast_math`] where no gradient is kept on a CPU
//! backend, burn's ops elsewhere.

use burn::tensor::{Tensor, TensorData};
use rayon::prelude::*;

use crate::dispatch::{Kernel, Placement, host_values, ran};
use crate::fast_math::{gelu_in_place, silu_in_place};

/// `f` over the values of `x` on the host (in parallel chunks), or `fallback` (burn's op) where no host kernel
/// applies (a tracked tensor, a GPU backend).
fn on_host_or<const D: usize>(x: Tensor<D>, f: fn(&mut [f32]), fallback: fn(Tensor<D>) -> Tensor<D>) -> Tensor<D> {
    if !Placement::of(&x).untracked_host() {
        return fallback(x);
    }
    ran(Kernel::Activation);
    let (shape, device) = (x.dims(), x.device());
    let mut values = host_values(x);
    values.par_chunks_mut(1 << 14).for_each(f);
    Tensor::from_data(TensorData::new(values, shape), &device)
}

/// GELU (erf form) on any tensor: [`gelu_in_place`] where no gradient is kept on a CPU backend, burn's op elsewhere.
pub fn gelu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    on_host_or(x, gelu_in_place, burn::tensor::activation::gelu)
}

/// SiLU on any tensor: [`silu_in_place`] where no gradient is kept on a CPU backend, burn's op elsewhere.
pub fn silu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    on_host_or(x, silu_in_place, burn::tensor::activation::silu)
}

#[cfg(test)]
mod tests {
    use burn::tensor::{Device, Tensor};

    use crate::test_support::{Rng, devices, to_vec};
    use crate::{Kernel, host_runs};

    #[test]
    fn the_entries_run_the_host_loops_with_burns_values() {
        for device in devices() {
            let x = Rng::new(4).tensor([3, 5, 7], -6.0, 6.0, &device);
            type Activation = fn(Tensor<3>) -> Tensor<3>;
            let cases: [(&str, Activation, Activation); 2] = [
                ("gelu", super::gelu, burn::tensor::activation::gelu),
                ("silu", super::silu, burn::tensor::activation::silu),
            ];
            for (name, ours, burns) in cases {
                let before = host_runs(Kernel::Activation);
                let got = to_vec(&ours(x.clone()));
                assert_eq!(host_runs(Kernel::Activation), before + 1, "{name}: the host loop ran on {device:?}");
                for (g, w) in got.iter().zip(to_vec(&burns(x.clone()))) {
                    assert!((g - w).abs() < 2e-6 * (1.0 + w.abs()), "{name}: {g} vs {w}");
                }
            }
        }
        // Tracked: burn's op, no host run.
        let tracked = Rng::new(4).tensor([4], -1.0, 1.0, &Device::flex().autodiff()).require_grad();
        let before = host_runs(Kernel::Activation);
        let _ = super::gelu(tracked);
        assert_eq!(host_runs(Kernel::Activation), before, "a tracked tensor keeps burn's op");
    }
}
