//! The convolutional GRU of both MDR branches (paper §III-B, the z/r/h̃ equations; spec §6: 3×3).

use burn::config::Config;
use burn::module::Module;
use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::tensor::activation::{sigmoid, tanh};
use burn::tensor::{Device, Tensor};

/// Configuration of a [`ConvGru`].
#[derive(Config, Debug)]
pub struct ConvGruConfig {
    /// Channels of the hidden state h.
    pub hidden: usize,
    /// Channels of the conditioning input x.
    pub input: usize,
    /// Kernel of the three gate convolutions (odd; same padding).
    #[config(default = 3)]
    pub kernel: usize,
}

/// z = σ(Conv([h, x])), r = σ(Conv([h, x])), h̃ = tanh(Conv([r ⊙ h, x])), h' = (1 − z) ⊙ h + z ⊙ h̃.
#[derive(Module, Debug)]
pub struct ConvGru {
    /// W_z, c_z: weight `[hidden, hidden + input, k, k]`.
    pub update: Conv2d,
    /// W_r, c_r: weight `[hidden, hidden + input, k, k]`.
    pub reset: Conv2d,
    /// W_h, c_h: weight `[hidden, hidden + input, k, k]`.
    pub candidate: Conv2d,
}

impl ConvGruConfig {
    /// Builds the three gates on `device`.
    pub fn init(&self, device: &Device) -> ConvGru {
        let p = self.kernel / 2;
        let conv = || {
            Conv2dConfig::new([self.hidden + self.input, self.hidden], [self.kernel, self.kernel])
                .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
                .init(device)
        };
        ConvGru { update: conv(), reset: conv(), candidate: conv() }
    }
}

impl ConvGru {
    /// `h [B, hidden, H, W]`, `x [B, input, H, W]` -> h' `[B, hidden, H, W]`.
    pub fn forward(&self, h: Tensor<4>, x: Tensor<4>) -> Tensor<4> {
        let hx = Tensor::cat(vec![h.clone(), x.clone()], 1);
        let z = sigmoid(self.update.forward(hx.clone()));
        let r = sigmoid(self.reset.forward(hx));
        let candidate = tanh(self.candidate.forward(Tensor::cat(vec![r * h.clone(), x], 1)));
        h.clone() - z.clone() * h + z * candidate
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::{Rng, devices, to_vec};

    #[test]
    fn matches_the_gru_equations_with_one_by_one_kernels() {
        for device in devices() {
            // 1×1 kernels, one hidden and one input channel: the GRU is scalar per pixel.
            let gru = ConvGruConfig::new(1, 1).with_kernel(1).init(&device);
            let w = |c: &Conv2d| (to_vec(&c.weight.val()), to_vec(&c.bias.as_ref().unwrap().val())[0]);
            let ((wz, bz), (wr, br), (wh, bh)) = (w(&gru.update), w(&gru.reset), w(&gru.candidate));
            let mut rng = Rng::new(2);
            let h = rng.tensor([1, 1, 2, 3], -1.0, 1.0, &device);
            let x = rng.tensor([1, 1, 2, 3], -1.0, 1.0, &device);
            let got = to_vec(&gru.forward(h.clone(), x.clone()));
            let sig = |v: f32| 1.0 / (1.0 + (-v).exp());
            for ((g, h), x) in got.iter().zip(to_vec(&h)).zip(to_vec(&x)) {
                let z = sig(wz[0] * h + wz[1] * x + bz);
                let r = sig(wr[0] * h + wr[1] * x + br);
                let cand = (wh[0] * r * h + wh[1] * x + bh).tanh();
                let expect = (1.0 - z) * h + z * cand;
                assert!((g - expect).abs() < 1e-5, "{g} vs {expect}");
            }
            assert_eq!(
                ConvGruConfig::new(4, 3)
                    .init(&device)
                    .forward(Tensor::zeros([2, 4, 5, 6], &device), Tensor::zeros([2, 3, 5, 6], &device),)
                    .dims(),
                [2, 4, 5, 6]
            );
        }
    }
}
