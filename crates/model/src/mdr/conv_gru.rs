//! The convolutional GRU of both MDR branches (paper §III-B, the z/r/h̃ equations; 3×3 kernels).

use burn::module::{Initializer, Module};
use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use std::ops::Range;

use burn::tensor::ops::ConvOptions;
use burn::tensor::{Device, Tensor};
use kernels::conv::{Convolve, conv2d};
use kernels::gru::gru_update;

common::settings! {
/// Configuration of a [`ConvGru`].
pub struct ConvGruConfig {
    /// Channels of the hidden state h.
    pub hidden: usize => with_hidden,
    /// Channels of the conditioning input x.
    pub input: usize => with_input,
    /// Kernel of the three gate convolutions (odd; same padding).
    pub kernel: usize = 3 => with_kernel,
}
}

/// z = σ(Conv([h, x], W_z) + c_z), r = σ(Conv([h, x], W_r) + c_r), h̃ = tanh(Conv([r ⊙ h, x], W_h) + c_h),
/// h' = (1 − z) ⊙ h + z ⊙ h̃.
///
/// Each kernel W_* = [W_*h | W_*x] is stored split by input: a convolution is linear in its input channels, so
/// Conv([h, x], W) = Conv(h, W_h) + Conv(x, W_x). The x parts of all three gates then share one convolution
/// (one im2col of the wide input instead of three), as do the h parts of z and r — the same function, faster.
#[derive(Module, Debug)]
pub struct ConvGru {
    /// [W_zx; W_rx; W_hx] and [c_z; c_r; c_h]: weight `[3·hidden, input, k, k]`, bias `[3·hidden]`.
    pub input_gates: Conv2d,
    /// [W_zh; W_rh]: weight `[2·hidden, hidden, k, k]`, no bias.
    pub hidden_gates: Conv2d,
    /// W_hh (applied to r ⊙ h): weight `[hidden, hidden, k, k]`, no bias.
    pub hidden_candidate: Conv2d,
    #[module(skip)]
    hidden: usize,
}

impl ConvGruConfig {
    /// Builds the three gates on `device`.
    pub fn init(&self, device: &Device) -> ConvGru {
        let (h, p, k) = (self.hidden, self.kernel / 2, self.kernel);
        // PyTorch-style init of one [h, h + x, k, k] kernel per gate: bound from fan-in (h + x)·k².
        let fan_in = (self.hidden + self.input) * k * k;
        let init = Initializer::KaimingUniform { gain: 1.0 / 3f64.sqrt(), fan_out_only: false };
        let conv = |c_in: usize, c_out: usize, bias: bool| {
            let mut conv = Conv2dConfig::new([c_in, c_out], [k, k])
                .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
                .with_bias(bias)
                .init(device);
            conv.weight = init.init_with([c_out, c_in, k, k], Some(fan_in), None, device);
            if bias {
                conv.bias = Some(init.init_with([c_out], Some(fan_in), None, device));
            }
            conv
        };
        ConvGru {
            input_gates: conv(self.input, 3 * h, true),
            hidden_gates: conv(h, 2 * h, false),
            hidden_candidate: conv(h, h, false),
            hidden: h,
        }
    }
}

impl ConvGru {
    /// Channels of the hidden state.
    pub fn hidden(&self) -> usize {
        self.hidden
    }

    /// `h [B, hidden, H, W]`, `x [B, input, H, W]` -> h' `[B, hidden, H, W]`.
    pub fn forward(&self, h: Tensor<4>, x: Tensor<4>) -> Tensor<4> {
        self.forward_gates(h, self.input_gates.convolve(x))
    }

    /// The input gates' pre-activation from the input channels `channels` alone, with the bias: for the part of x
    /// that stays the same over MDR's iterations, computed once per stage (a convolution is linear in its input
    /// channels, so the parts add up to `input_gates(x)`).
    ///
    /// `x_static [B, channels.len(), H, W]` -> `[B, 3·hidden, H, W]`.
    pub fn static_input(&self, x_static: Tensor<4>, channels: Range<usize>) -> Tensor<4> {
        let weight = self.input_gates.weight.val().narrow(1, channels.start, channels.len());
        conv2d(x_static, weight, self.input_gates.bias.as_ref().map(burn::module::Param::val), self.same_padding())
    }

    /// One step given the static part of the input (from [`ConvGru::static_input`]) and the varying channels
    /// `x_dynamic`, which hold the input channel ranges `dynamic` one after the other; together with the static
    /// channels they cover the input once. Equals [`ConvGru::forward`] on the whole input.
    ///
    /// `h [B, hidden, H, W]`, `x_dynamic [B, Σ len, H, W]`, `static_input [B, 3·hidden, H, W]` -> `[B, hidden, H, W]`.
    pub fn forward_with_static(
        &self,
        h: Tensor<4>,
        x_dynamic: Tensor<4>,
        dynamic: &[Range<usize>],
        static_input: Tensor<4>,
    ) -> Tensor<4> {
        let weight = self.input_gates.weight.val();
        let parts: Vec<Tensor<4>> = dynamic.iter().map(|r| weight.clone().narrow(1, r.start, r.len())).collect();
        let weight =
            if parts.len() == 1 { parts.into_iter().next().expect("one range") } else { Tensor::cat(parts, 1) };
        let from_x = conv2d(x_dynamic, weight, None, self.same_padding()) + static_input;
        self.forward_gates(h, from_x)
    }

    fn same_padding(&self) -> ConvOptions<2> {
        let [k, _] = self.input_gates.kernel_size;
        ConvOptions::new([1, 1], [k / 2, k / 2], [1, 1], 1)
    }

    /// The GRU update from the input gates' pre-activation `from_x [B, 3·hidden, H, W]`.
    fn forward_gates(&self, h: Tensor<4>, from_x: Tensor<4>) -> Tensor<4> {
        let from_h = self.hidden_gates.convolve(h.clone());
        gru_update(h, from_x, from_h, &self.hidden_candidate)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::{Rng, devices, to_vec};
    use burn::module::Param;
    use burn::tensor::activation::sigmoid;

    #[test]
    fn matches_the_gru_equations_with_one_by_one_kernels() {
        for device in devices() {
            // 1×1 kernels, one hidden and one input channel: the GRU is scalar per pixel.
            let gru = ConvGruConfig::new(1, 1).with_kernel(1).init(&device);
            let wx = to_vec(&gru.input_gates.weight.val()); // [W_zx, W_rx, W_hx]
            let c = to_vec(&gru.input_gates.bias.as_ref().unwrap().val()); // [c_z, c_r, c_h]
            let wh = to_vec(&gru.hidden_gates.weight.val()); // [W_zh, W_rh]
            let whh = to_vec(&gru.hidden_candidate.weight.val())[0];
            let mut rng = Rng::new(2);
            let h = rng.tensor([1, 1, 2, 3], -1.0, 1.0, &device);
            let x = rng.tensor([1, 1, 2, 3], -1.0, 1.0, &device);
            let got = to_vec(&gru.forward(h.clone(), x.clone()));
            let sig = |v: f32| 1.0 / (1.0 + (-v).exp());
            for ((g, h), x) in got.iter().zip(to_vec(&h)).zip(to_vec(&x)) {
                let z = sig(wh[0] * h + wx[0] * x + c[0]);
                let r = sig(wh[1] * h + wx[1] * x + c[1]);
                let cand = (whh * r * h + wx[2] * x + c[2]).tanh();
                let expect = (1.0 - z) * h + z * cand;
                assert!((g - expect).abs() < 1e-5, "{g} vs {expect}");
            }
        }
    }

    #[test]
    fn the_host_gate_pass_gives_the_burn_ops_values() {
        // Two items, three hidden channels: the plane and channel offsets of both passes are exercised.
        for device in devices() {
            device.seed(3);
            let gru = ConvGruConfig::new(3, 4).init(&device);
            let mut rng = Rng::new(21);
            let h = rng.tensor([2, 3, 6, 5], -2.0, 2.0, &device);
            let x = rng.tensor([2, 4, 6, 5], -2.0, 2.0, &device);
            let before = kernels::host_runs(kernels::Kernel::GruGates);
            let host = to_vec(&gru.forward(h.clone(), x.clone()));
            assert_eq!(kernels::host_runs(kernels::Kernel::GruGates), before + 1, "the host gates ran on {device:?}");
            let burn = to_vec(&kernels::without_host_kernels(|| gru.forward(h, x)));
            assert_eq!(kernels::host_runs(kernels::Kernel::GruGates), before + 1, "switched off: burn's ops");
            let worst = host.iter().zip(&burn).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
            assert!(worst < 1e-5, "{worst}");
            assert!(burn.iter().any(|v| v.abs() > 0.1), "a non-trivial step");
        }
    }

    /// The tracked cell on flex (one op with its own backward pass) against the cell written in burn's ops (the
    /// convolutions as in training, burn's σ and tanh): h', and the gradients of h, x and every kernel and bias
    /// under a loss that weights each output differently, up to the rounding of the vectorised σ and tanh; and its
    /// h' against the untracked cell's (inference), bit for bit: training runs the function the test time runs.
    #[test]
    fn the_tracked_cell_gives_burns_values_and_gradients_and_the_inference_values() {
        use burn::tensor::activation::tanh;
        let device = Device::flex().autodiff();
        // Two items, three hidden channels, 6×5, 3×3 kernels: every plane and gate offset of both passes.
        let gru = ConvGruConfig::new(3, 4).init(&device);
        let n = gru.hidden();
        let mut rng = Rng::new(23);
        let x = rng.tensor([2, 4, 6, 5], -2.0, 2.0, &device).require_grad();
        let weights = rng.tensor([2, 3, 6, 5], -1.0, 1.0, &device);
        let in_burn_ops = |h: Tensor<4>, x: Tensor<4>| {
            let (from_x, from_h) = (gru.input_gates.convolve(x), gru.hidden_gates.convolve(h.clone()));
            let z = sigmoid(from_h.clone().narrow(1, 0, n) + from_x.clone().narrow(1, 0, n));
            let r = sigmoid(from_h.narrow(1, n, n) + from_x.clone().narrow(1, n, n));
            let c = tanh(gru.hidden_candidate.convolve(r * h.clone()) + from_x.narrow(1, 2 * n, n));
            h.clone() - z.clone() * h + z * c
        };
        for h_tracked in [true, false] {
            let h = rng.tensor([2, 3, 6, 5], -2.0, 2.0, &device);
            let h = if h_tracked { h.require_grad() } else { h };
            let run = |cell: &dyn Fn(Tensor<4>, Tensor<4>) -> Tensor<4>| {
                let y = cell(h.clone(), x.clone());
                let grads = (y.clone() * weights.clone()).sum().backward();
                let kernels =
                    [gru.input_gates.weight.val(), gru.hidden_gates.weight.val(), gru.hidden_candidate.weight.val()]
                        .map(|w| to_vec(&w.grad(&grads).expect("every kernel is trained")));
                let bias = to_vec(&gru.input_gates.bias.as_ref().unwrap().val().grad(&grads).unwrap());
                let dh = h.grad(&grads).map(|g| to_vec(&g));
                (to_vec(&y), [to_vec(&x.grad(&grads).unwrap()), bias], kernels, dh)
            };
            let before = kernels::host_runs(kernels::Kernel::TrackedGru);
            let fused = run(&|h, x| gru.forward(h, x));
            assert_eq!(kernels::host_runs(kernels::Kernel::TrackedGru), before + 1, "the tracked op ran");
            let burn = run(&in_burn_ops);
            kernels::without_host_kernels(|| gru.forward(h.clone(), x.clone()));
            assert_eq!(kernels::host_runs(kernels::Kernel::TrackedGru), before + 1, "switched off: burn's ops");
            let inference = to_vec(&gru.valid().forward(h.clone().without_autodiff(), x.clone().without_autodiff()));
            assert!(inference == fused.0, "the tracked cell's h' is the untracked cell's");
            // σ and tanh are the vectorised ones (≈ 1e-7 from the C library's): every value within 1e-5 of the
            // largest.
            let same = |a: &[f32], b: &[f32], what: &str| {
                let worst = a.iter().zip(b).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
                let scale = b.iter().fold(0f32, |m, v| m.max(v.abs()));
                assert!(scale > 1e-3, "{what}: a non-trivial value");
                assert!(worst <= 1e-5 * scale, "{what}: {worst} off at scale {scale}");
            };
            same(&fused.0, &burn.0, "h'");
            for (i, (a, b)) in fused.1.iter().zip(&burn.1).enumerate() {
                same(a, b, ["∂x", "∂bias"][i]);
            }
            for (i, (a, b)) in fused.2.iter().zip(&burn.2).enumerate() {
                same(a, b, ["∂W_x", "∂W_zr,h", "∂W_hh"][i]);
            }
            assert_eq!(fused.3.is_some(), h_tracked, "∂h exactly where h is tracked");
            if let (Some(a), Some(b)) = (&fused.3, &burn.3) {
                same(a, b, "∂h");
            }
        }
    }

    #[test]
    fn a_precomputed_static_part_gives_the_same_step_as_the_whole_input() {
        for device in devices() {
            // Input channels [a (2) | static (3) | b (1)], as Mono-GR's [encoders | features | encoder].
            let gru = ConvGruConfig::new(2, 6).init(&device);
            let mut rng = Rng::new(9);
            let h = rng.tensor([2, 2, 5, 4], -1.0, 1.0, &device);
            let (a, st, b) = (
                rng.tensor([2, 2, 5, 4], -1.0, 1.0, &device),
                rng.tensor([2, 3, 5, 4], -1.0, 1.0, &device),
                rng.tensor([2, 1, 5, 4], -1.0, 1.0, &device),
            );
            let whole = gru.forward(h.clone(), Tensor::cat(vec![a.clone(), st.clone(), b.clone()], 1));
            let split = gru.forward_with_static(
                h.clone(),
                Tensor::cat(vec![a, b], 1),
                &[0..2, 5..6],
                gru.static_input(st, 2..5),
            );
            let diff = to_vec(&(whole.clone() - split).abs()).into_iter().fold(0f32, f32::max);
            assert!(diff < 1e-6, "{diff}");
            // The static part matters: a different one changes the step.
            let other = gru.forward_with_static(
                h,
                rng.tensor([2, 3, 5, 4], -1.0, 1.0, &device),
                &[0..3],
                gru.static_input(rng.tensor([2, 3, 5, 4], -1.0, 1.0, &device), 3..6),
            );
            assert!(to_vec(&(whole - other).abs()).into_iter().fold(0f32, f32::max) > 1e-3);
        }
    }

    #[test]
    fn split_kernels_equal_one_convolution_over_the_concatenation() {
        for device in devices() {
            // The z gate of a 3×3 GRU (hidden 2, input 3) against Conv([h, x], [W_zh | W_zx]) + c_z.
            let gru = ConvGruConfig::new(2, 3).init(&device);
            let mut rng = Rng::new(4);
            let (h, x) = (rng.tensor([1, 2, 5, 4], -1.0, 1.0, &device), rng.tensor([1, 3, 5, 4], -1.0, 1.0, &device));
            let w = Tensor::cat(
                vec![gru.hidden_gates.weight.val().narrow(0, 0, 2), gru.input_gates.weight.val().narrow(0, 0, 2)],
                1,
            );
            let mut joint =
                Conv2dConfig::new([5, 2], [3, 3]).with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1)).init(&device);
            joint.weight = Param::from_tensor(w);
            joint.bias = Some(Param::from_tensor(gru.input_gates.bias.as_ref().unwrap().val().narrow(0, 0, 2)));
            let z_joint = sigmoid(joint.forward(Tensor::cat(vec![h.clone(), x.clone()], 1)));
            let z_split = sigmoid(
                gru.hidden_gates.forward(h.clone()).narrow(1, 0, 2)
                    + gru.input_gates.forward(x.clone()).narrow(1, 0, 2),
            );
            let diff = to_vec(&(z_joint - z_split).abs()).into_iter().fold(0f32, f32::max);
            assert!(diff < 1e-5, "{diff}");
            assert_eq!(gru.forward(h, x).dims(), [1, 2, 5, 4]);
            // Parameters: three [2, 5, 3, 3] kernels and three biases of 2, as the unsplit GRU.
            assert_eq!(gru.num_params(), 3 * (2 * 5 * 9 + 2));
        }
    }
}
