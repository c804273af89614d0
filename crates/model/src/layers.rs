//! Convolution + batch norm + activation blocks shared by the FPN (paper App. A-1), the side-view attention's
//! projection and the cost-volume regulariser (paper §III, App. A-1).

use crate::ops::conv::Convolve;
use burn::config::Config;
use burn::module::{Module, ModuleVisitor, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig, Conv3d, Conv3dConfig, ConvTranspose3d, ConvTranspose3dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d, PaddingConfig3d};
use burn::tensor::activation::{leaky_relu, relu};
use burn::tensor::{Device, Tensor};

/// The running-statistics momentum of every batch norm in the network (burn's and PyTorch's default). The trainer's
/// statistics recomputation (`trainer::batch_norm`) reads each layer's batch statistics back through it.
pub const BATCH_NORM_MOMENTUM: f64 = 0.1;

/// A batch norm over `channels` with [`BATCH_NORM_MOMENTUM`].
pub fn batch_norm(channels: usize, device: &Device) -> BatchNorm {
    BatchNormConfig::new(channels).with_momentum(BATCH_NORM_MOMENTUM).init(device)
}

/// Whether a parameter's field name is one of the running statistics burn's `BatchNorm` visits as parameters
/// (`running_mean`, `running_var`): state, not trained values.
pub fn is_running_stat(field: &str) -> bool {
    matches!(field, "running_mean" | "running_var")
}

/// The non-linearity after a batch norm.
#[derive(Config, Debug, Copy, PartialEq)]
pub enum Activation {
    /// max(x, 0) (the regulariser, MonoMVSNet `ConvBnReLU3D`).
    Relu,
    /// LeakyReLU with this negative slope (the FPN encoder, slope 0.1).
    LeakyRelu(f64),
    /// x·sigmoid(x), a.k.a. Swish (the FPN decoder, the side-view projection).
    Silu,
    /// No activation.
    Identity,
}

impl Activation {
    /// Applies the activation element-wise.
    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        match self {
            Activation::Relu => relu(x),
            Activation::LeakyRelu(slope) => leaky_relu(x, *slope),
            Activation::Silu => crate::ops::fast_math::silu_any(x),
            Activation::Identity => x,
        }
    }
}

/// Configuration of a [`ConvBnAct2d`].
#[derive(Config, Debug)]
pub struct ConvBnAct2dConfig {
    /// Input and output channels.
    pub channels: [usize; 2],
    /// Square kernel size (odd); the padding is `kernel / 2` so stride 1 keeps the size.
    pub kernel: usize,
    /// Stride (2 halves the resolution).
    #[config(default = 1)]
    pub stride: usize,
    /// Whether the convolution has a bias (redundant before BN, so off as in MVSFormer++'s encoder).
    #[config(default = false)]
    pub bias: bool,
    /// The activation after the batch norm.
    #[config(default = "Activation::Relu")]
    pub activation: Activation,
}

/// Conv2d → BatchNorm → activation.
#[derive(Module, Debug)]
pub struct ConvBnAct2d {
    /// Weight `[C_out, C_in, k, k]`.
    pub conv: Conv2d,
    /// Per-channel normalisation over (N, H, W).
    pub norm: BatchNorm,
    /// The activation.
    #[module(skip)]
    pub activation: Activation,
}

impl ConvBnAct2dConfig {
    /// Builds the block on `device`.
    pub fn init(&self, device: &Device) -> ConvBnAct2d {
        let p = self.kernel / 2;
        ConvBnAct2d {
            conv: Conv2dConfig::new(self.channels, [self.kernel, self.kernel])
                .with_stride([self.stride, self.stride])
                .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
                .with_bias(self.bias)
                .init(device),
            norm: batch_norm(self.channels[1], device),
            activation: self.activation,
        }
    }
}

impl ConvBnAct2d {
    /// `[N, C_in, H, W] -> [N, C_out, H/s, W/s]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.activation.forward(self.norm.forward(self.conv.convolve(x)))
    }
}

/// Configuration of a [`ConvBnAct3d`].
#[derive(Config, Debug)]
pub struct ConvBnAct3dConfig {
    /// Input and output channels.
    pub channels: [usize; 2],
    /// Kernel (depth, height, width), each odd; padding is half of each.
    pub kernel: [usize; 3],
    /// Stride (depth, height, width).
    #[config(default = "[1, 1, 1]")]
    pub stride: [usize; 3],
    /// The activation after the batch norm.
    #[config(default = "Activation::Relu")]
    pub activation: Activation,
}

/// Conv3d (no bias) → BatchNorm → activation (MonoMVSNet `ConvBnReLU3D`).
#[derive(Module, Debug)]
pub struct ConvBnAct3d {
    /// Weight `[C_out, C_in, k_d, k_h, k_w]`.
    pub conv: Conv3d,
    /// Per-channel normalisation over (N, D, H, W).
    pub norm: BatchNorm,
    /// The activation.
    #[module(skip)]
    pub activation: Activation,
}

impl ConvBnAct3dConfig {
    /// Builds the block on `device`.
    pub fn init(&self, device: &Device) -> ConvBnAct3d {
        let [kd, kh, kw] = self.kernel;
        ConvBnAct3d {
            conv: Conv3dConfig::new(self.channels, self.kernel)
                .with_stride(self.stride)
                .with_padding(PaddingConfig3d::Explicit(kd / 2, kh / 2, kw / 2))
                .with_bias(false)
                .init(device),
            norm: batch_norm(self.channels[1], device),
            activation: self.activation,
        }
    }
}

impl ConvBnAct3d {
    /// `[N, C_in, D, H, W] -> [N, C_out, D/s_d, H/s_h, W/s_w]`.
    pub fn forward(&self, x: Tensor<5>) -> Tensor<5> {
        self.activation.forward(self.norm.forward(self.conv.convolve(x)))
    }
}

/// Configuration of a [`DeconvBnAct3d`]: a (1, 3, 3) transposed convolution, stride (1, 2, 2), that doubles
/// H and W exactly (padding (0, 1, 1), output padding (0, 1, 1), as MonoMVSNet's `reg2d`).
#[derive(Config, Debug)]
pub struct DeconvBnAct3dConfig {
    /// Input and output channels.
    pub channels: [usize; 2],
    /// The activation after the batch norm.
    #[config(default = "Activation::Relu")]
    pub activation: Activation,
}

/// ConvTranspose3d (no bias) → BatchNorm → activation.
#[derive(Module, Debug)]
pub struct DeconvBnAct3d {
    /// Weight `[C_in, C_out, 1, 3, 3]`.
    pub conv: ConvTranspose3d,
    /// Per-channel normalisation over (N, D, H, W).
    pub norm: BatchNorm,
    /// The activation.
    #[module(skip)]
    pub activation: Activation,
}

impl DeconvBnAct3dConfig {
    /// Builds the block on `device`.
    pub fn init(&self, device: &Device) -> DeconvBnAct3d {
        DeconvBnAct3d {
            conv: ConvTranspose3dConfig::new(self.channels, [1, 3, 3])
                .with_stride([1, 2, 2])
                .with_padding([0, 1, 1])
                .with_padding_out([0, 1, 1])
                .with_bias(false)
                .init(device),
            norm: batch_norm(self.channels[1], device),
            activation: self.activation,
        }
    }
}

impl DeconvBnAct3d {
    /// `[N, C_in, D, H, W] -> [N, C_out, D, 2H, 2W]`.
    pub fn forward(&self, x: Tensor<5>) -> Tensor<5> {
        self.activation.forward(self.norm.forward(self.conv.forward(x)))
    }
}

/// Number of trainable values of a module: `num_params` less the batch norms' running statistics (burn visits
/// those as parameters too).
pub fn trainable_parameter_count<M: Module>(module: &M) -> usize {
    struct Count {
        field: Vec<String>,
        total: usize,
    }
    impl ModuleVisitor for Count {
        fn enter_module(&mut self, name: &str, _: &str) {
            self.field.push(name.to_string());
        }
        fn exit_module(&mut self, _: &str, _: &str) {
            self.field.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let running = self.field.last().is_some_and(|f| is_running_stat(f));
            if !running {
                self.total += param.lazy_shape().num_elements();
            }
        }
    }
    let mut count = Count { field: Vec::new(), total: 0 };
    module.visit(&mut count);
    count.total
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocks_keep_or_halve_or_double_the_size() {
        for device in crate::test_support::devices() {
            let c2 = ConvBnAct2dConfig::new([3, 4], 5).with_stride(2).init(&device);
            assert_eq!(c2.forward(Tensor::zeros([2, 3, 8, 12], &device)).dims(), [2, 4, 4, 6]);
            let c3 = ConvBnAct3dConfig::new([2, 4], [1, 3, 3]).with_stride([1, 2, 2]).init(&device);
            let y = c3.forward(Tensor::ones([1, 2, 3, 8, 8], &device));
            assert_eq!(y.dims(), [1, 4, 3, 4, 4]);
            let up = DeconvBnAct3dConfig::new([4, 2]).init(&device);
            assert_eq!(up.forward(y).dims(), [1, 2, 3, 8, 8]);
        }
    }

    #[test]
    fn activations_match_their_definitions() {
        let device = crate::test_support::ndarray();
        let x = Tensor::<1>::from_floats([-2.0, 0.0, 3.0], &device);
        let leaky: Vec<f32> = Activation::LeakyRelu(0.1).forward(x.clone()).to_data().try_to_vec().unwrap();
        assert_eq!(leaky, vec![-0.2, 0.0, 3.0]);
        let s: Vec<f32> = Activation::Silu.forward(x).to_data().try_to_vec().unwrap();
        let expect = [-2.0 / (1.0 + 2f32.exp()), 0.0, 3.0 / (1.0 + (-3f32).exp())];
        for (a, b) in s.iter().zip(expect) {
            assert!((a - b).abs() < 1e-6);
        }
    }
}
