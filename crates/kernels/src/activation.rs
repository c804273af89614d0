//! GELU and SiLU on any tensor: the vectorised loops of [`crate::fast_math`] where no gradient is kept on a CPU
//! backend, burn's ops elsewhere. The leaky ReLU: one pass each way on flex, tracked or not
//! ([`crate::flex_autodiff`]), burn's op elsewhere.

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

/// Leaky ReLU (`x < 0 ? slope · x : x`) on any tensor: one pass forward and one backward on flex, tracked or not;
/// burn's op (a comparison, a product and a select; two selects backward) elsewhere.
pub fn leaky_relu<const D: usize>(x: Tensor<D>, slope: f64) -> Tensor<D> {
    if Placement::of(&x).flex() {
        crate::flex_autodiff::host_leaky_relu(x, slope)
    } else {
        burn::tensor::activation::leaky_relu(x, slope)
    }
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
        // The leaky ReLU, on flex tracked or not, elsewhere burn's: the same values (two products of the same
        // floats) and, tracked, the same gradient (slope below 0, 1 from 0 up: burn's select keeps x at 0).
        let cases = [
            (Device::flex(), false, true),
            (Device::flex().autodiff(), true, true),
            (crate::test_support::ndarray().autodiff(), true, false),
        ];
        for (device, tracked, flex) in cases {
            let mut values = Rng::new(6).uniform_vec(3 * 5 * 70, -2.0, 2.0);
            values[..4].copy_from_slice(&[0.0, -0.0, 1e-30, -1e-30]);
            let x = Tensor::<3>::from_data(burn::tensor::TensorData::new(values, [3, 5, 70]), &device);
            let probe = Rng::new(7).tensor([3, 5, 70], -1.0, 1.0, &device);
            let run = |ours: bool| {
                let x = if tracked { x.clone().require_grad() } else { x.clone() };
                let y = if ours {
                    super::leaky_relu(x.clone(), 0.1)
                } else {
                    burn::tensor::activation::leaky_relu(x.clone(), 0.1)
                };
                let values = to_vec(&y);
                let grad = tracked.then(|| {
                    let g = (y * probe.clone()).sum().backward();
                    to_vec(&x.grad(&g).expect("tracked"))
                });
                (values, grad)
            };
            let before = host_runs(Kernel::LeakyRelu);
            let ours = run(true);
            assert_eq!(host_runs(Kernel::LeakyRelu), before + u64::from(flex), "the op ran on flex only: {device:?}");
            assert_eq!(ours, run(false), "leaky ReLU on {device:?}");
        }
        // Tracked: burn's op, no host run.
        let tracked = Rng::new(4).tensor([4], -1.0, 1.0, &Device::flex().autodiff()).require_grad();
        let before = host_runs(Kernel::Activation);
        let _ = super::gelu(tracked);
        assert_eq!(host_runs(Kernel::Activation), before, "a tracked tensor keeps burn's op");
    }
}
