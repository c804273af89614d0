//! The lightweight two-layer CNNs of MDR (paper §III-B, after MonSter): the encoders Enc_g, Enc_mvs,
//! Enc_mono, Enc_cross and the residual and confidence heads f_θ, f_φ, g_ψ.

use burn::module::Module;
use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};
use kernels::conv::Convolve;

common::settings! {
/// Configuration of a [`TwoLayerCnn`].
pub struct TwoLayerCnnConfig {
    /// Input, hidden and output channels.
    pub channels: [usize; 3] => with_channels,
    /// Kernels of the two layers (odd; same padding): 7, 3 for depth maps, 1, 3 for volumes, 3, 3 for heads.
    pub kernels: [usize; 2] => with_kernels,
    /// ReLU after the second layer too (encoders, as MonSter's); off for the heads, whose output is a residual
    /// or a logit.
    pub relu_output: bool = true => with_relu_output,
}
}

/// conv → ReLU → conv (→ ReLU).
#[derive(Module, Debug)]
pub struct TwoLayerCnn {
    /// Weight `[C_hidden, C_in, k1, k1]`.
    pub first: Conv2d,
    /// Weight `[C_out, C_hidden, k2, k2]`.
    pub second: Conv2d,
    #[module(skip)]
    relu_output: bool,
}

impl TwoLayerCnnConfig {
    /// Builds the two layers on `device`.
    pub fn init(&self, device: &Device) -> TwoLayerCnn {
        let [c_in, c_mid, c_out] = self.channels;
        let conv = |c_in: usize, c_out: usize, k: usize| {
            Conv2dConfig::new([c_in, c_out], [k, k])
                .with_padding(PaddingConfig2d::Explicit(k / 2, k / 2, k / 2, k / 2))
                .init(device)
        };
        TwoLayerCnn {
            first: conv(c_in, c_mid, self.kernels[0]),
            second: conv(c_mid, c_out, self.kernels[1]),
            relu_output: self.relu_output,
        }
    }
}

impl TwoLayerCnn {
    /// `[B, C_in, H, W] -> [B, C_out, H, W]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let y = self.second.convolve(relu(self.first.convolve(x)));
        if self.relu_output { relu(y) } else { y }
    }
}

/// An encoder of depth-like maps (7×7 then 3×3, ReLU): `c_in` maps → `width` channels.
pub fn depth_encoder(c_in: usize, width: usize, device: &Device) -> TwoLayerCnn {
    TwoLayerCnnConfig::new([c_in, width, width], [7, 3]).init(device)
}

/// An encoder of a volume flattened into channels (1×1 then 3×3, ReLU).
pub fn volume_encoder(c_in: usize, width: usize, device: &Device) -> TwoLayerCnn {
    TwoLayerCnnConfig::new([c_in, width, width], [1, 3]).init(device)
}

/// A prediction head (3×3, ReLU, 3×3, no output activation): `c_in` → `c_out` maps.
pub fn head(c_in: usize, width: usize, c_out: usize, device: &Device) -> TwoLayerCnn {
    TwoLayerCnnConfig::new([c_in, width, c_out], [3, 3]).with_relu_output(false).init(device)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::{devices, to_vec};
    use burn::tensor::TensorData;

    #[test]
    fn shapes_and_a_hand_computed_response() {
        for device in devices() {
            let enc = depth_encoder(2, 5, &device);
            assert_eq!(enc.forward(Tensor::zeros([1, 2, 9, 8], &device)).dims(), [1, 5, 9, 8]);
            assert_eq!(
                volume_encoder(30, 4, &device).forward(Tensor::zeros([2, 30, 3, 4], &device)).dims(),
                [2, 4, 3, 4]
            );
            // A 1×1 / 1×1 CNN with weights 2 and −1, biases 0: relu(−relu(2x)) = 0, and without the output ReLU −2x.
            let mut h = TwoLayerCnnConfig::new([1, 1, 1], [1, 1]).with_relu_output(false).init(&device);
            h.first.weight = h.first.weight.map(|w| w.ones_like().mul_scalar(2.0));
            h.first.bias = h.first.bias.map(|b| b.map(|b| b.zeros_like()));
            h.second.weight = h.second.weight.map(|w| w.ones_like().neg());
            h.second.bias = h.second.bias.map(|b| b.map(|b| b.zeros_like()));
            let x = Tensor::<4>::from_data(TensorData::new(vec![1.0f32, -3.0], [1, 1, 1, 2]), &device);
            assert_eq!(to_vec(&h.forward(x)), vec![-2.0, 0.0]);
        }
    }
}
