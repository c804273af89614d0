//! Convolution + batch norm + activation blocks shared by the FPN (paper App. A-1), the side-view attention's
//! projection and the cost-volume regulariser (paper §III).

use burn::module::{Module, ModuleVisitor, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig, Conv3d, Conv3dConfig, ConvTranspose3d, ConvTranspose3dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d, PaddingConfig3d};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};
use kernels::conv::Convolve;

/// The running-statistics momentum of every batch norm in the network (burn's and PyTorch's default). The trainer's
/// statistics recomputation (`trainer::validation::batch_norm`) reads each layer's batch statistics back through it.
pub const BATCH_NORM_MOMENTUM: f64 = 0.1;

/// A batch norm over `channels` with [`BATCH_NORM_MOMENTUM`].
pub fn batch_norm(channels: usize, device: &Device) -> BatchNorm {
    BatchNormConfig::new(channels).with_momentum(BATCH_NORM_MOMENTUM).init(device)
}

/// What a batch norm normalises with where it is not training (inference, validation).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BatchNormStatistics {
    /// The running statistics gathered in training (the standard use).
    #[default]
    #[serde(alias = "Running")]
    Running,
    /// The statistics of the batch it is given, as in training (the running statistics are kept but not read):
    /// trained with one sample per batch, the network then normalises at test time exactly as it learnt to, each
    /// scene by its own statistics (our choice for small-batch recipes, DESIGN.md "Choices").
    #[serde(alias = "Batch")]
    Batch,
}

/// `norm` on `x`: burn's forward (on an autodiff device the batch's statistics, which also update the running
/// ones; elsewhere the running statistics), except that under [`BatchNormStatistics::Batch`] a forward without
/// autodiff normalises with the batch's statistics too, without touching the running ones.
pub fn normalise<const D: usize>(norm: &BatchNorm, statistics: BatchNormStatistics, x: Tensor<D>) -> Tensor<D> {
    if statistics == BatchNormStatistics::Batch && !x.device().is_autodiff() {
        burn::tensor::module::batch_norm_train(x, norm.gamma.val(), norm.beta.val(), norm.epsilon).output
    } else {
        norm.forward(x)
    }
}

/// Whether a parameter's field name is one of the running statistics burn's `BatchNorm` visits as parameters
/// (`running_mean`, `running_var`): state, not trained values.
pub fn is_running_stat(field: &str) -> bool {
    matches!(field, "running_mean" | "running_var")
}

/// The non-linearity after a batch norm.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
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
            Activation::LeakyRelu(slope) => kernels::activation::leaky_relu(x, *slope),
            Activation::Silu => kernels::activation::silu(x),
            Activation::Identity => x,
        }
    }
}

common::settings! {
/// Configuration of a [`ConvBnAct2d`].
pub struct ConvBnAct2dConfig {
    /// Input and output channels.
    pub channels: [usize; 2] => with_channels,
    /// Square kernel size (odd); the padding is `kernel / 2` so stride 1 keeps the size.
    pub kernel: usize => with_kernel,
    /// Stride (2 halves the resolution).
    pub stride: usize = 1 => with_stride,
    /// Whether the convolution has a bias (redundant before BN, so off as in MVSFormer++'s encoder).
    pub bias: bool = false => with_bias,
    /// The activation after the batch norm.
    pub activation: Activation = Activation::Relu => with_activation,
    /// What the batch norm normalises with outside training (the network's `batch_norm` setting).
    pub statistics: BatchNormStatistics = BatchNormStatistics::Running => with_statistics,
}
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
    /// What the batch norm normalises with outside training.
    #[module(skip)]
    pub statistics: BatchNormStatistics,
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
            statistics: self.statistics,
        }
    }
}

impl ConvBnAct2d {
    /// `[N, C_in, H, W] -> [N, C_out, H/s, W/s]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.activation.forward(normalise(&self.norm, self.statistics, self.conv.convolve(x)))
    }
}

common::settings! {
/// Configuration of a [`ConvBnAct3d`].
pub struct ConvBnAct3dConfig {
    /// Input and output channels.
    pub channels: [usize; 2] => with_channels,
    /// Kernel (depth, height, width), each odd; padding is half of each.
    pub kernel: [usize; 3] => with_kernel,
    /// Stride (depth, height, width).
    pub stride: [usize; 3] = [1, 1, 1] => with_stride,
    /// The activation after the batch norm.
    pub activation: Activation = Activation::Relu => with_activation,
    /// What the batch norm normalises with outside training (the network's `batch_norm` setting).
    pub statistics: BatchNormStatistics = BatchNormStatistics::Running => with_statistics,
}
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
    /// What the batch norm normalises with outside training.
    #[module(skip)]
    pub statistics: BatchNormStatistics,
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
            statistics: self.statistics,
        }
    }
}

impl ConvBnAct3d {
    /// `[N, C_in, D, H, W] -> [N, C_out, D/s_d, H/s_h, W/s_w]`.
    pub fn forward(&self, x: Tensor<5>) -> Tensor<5> {
        self.activation.forward(normalise(&self.norm, self.statistics, self.conv.convolve(x)))
    }
}

common::settings! {
/// Configuration of a [`DeconvBnAct3d`]: a (1, 3, 3) transposed convolution, stride (1, 2, 2), that doubles
/// H and W exactly (padding (0, 1, 1), output padding (0, 1, 1), as MonoMVSNet's `reg2d`).
pub struct DeconvBnAct3dConfig {
    /// Input and output channels.
    pub channels: [usize; 2] => with_channels,
    /// The activation after the batch norm.
    pub activation: Activation = Activation::Relu => with_activation,
    /// What the batch norm normalises with outside training (the network's `batch_norm` setting).
    pub statistics: BatchNormStatistics = BatchNormStatistics::Running => with_statistics,
}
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
    /// What the batch norm normalises with outside training.
    #[module(skip)]
    pub statistics: BatchNormStatistics,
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
            statistics: self.statistics,
        }
    }
}

impl DeconvBnAct3d {
    /// `[N, C_in, D, H, W] -> [N, C_out, D, 2H, 2W]`.
    pub fn forward(&self, x: Tensor<5>) -> Tensor<5> {
        self.activation.forward(normalise(&self.norm, self.statistics, self.conv.convolve(x)))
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
    use burn::tensor::TensorData;

    #[test]
    fn outside_training_batch_statistics_normalise_each_channel_by_the_batchs_own_mean_and_variance() {
        for device in crate::test_support::devices() {
            // [N = 2, C = 2, 2, 3], γ = (2, 0.5), β = (1, −1), running statistics (10, 4) that must not be read.
            let x: Vec<f32> = (0..24).map(|i| ((i * 7) % 11) as f32 - 3.0).collect();
            let mut norm = batch_norm(2, &device);
            norm.gamma = Param::from_tensor(Tensor::from_data(TensorData::new(vec![2.0f32, 0.5], [2]), &device));
            norm.beta = Param::from_tensor(Tensor::from_data(TensorData::new(vec![1.0f32, -1.0], [2]), &device));
            norm.running_mean = burn::module::RunningState::new(Tensor::full([2], 10.0, &device));
            norm.running_var = burn::module::RunningState::new(Tensor::full([2], 4.0, &device));
            let input = || Tensor::<4>::from_data(TensorData::new(x.clone(), [2, 2, 2, 3]), &device);
            // By hand (f64): per channel c, the mean and the biased variance over (N, H, W).
            let channel = |c: usize| -> Vec<(usize, f64)> {
                (0..24).filter(|i| (i / 6) % 2 == c).map(|i| (i, f64::from(x[i]))).collect()
            };
            let (gamma, beta) = ([2.0, 0.5], [1.0, -1.0]);
            let mut batch = vec![0f64; 24];
            let mut running = vec![0f64; 24];
            for c in 0..2 {
                let v = channel(c);
                let mean = v.iter().map(|(_, x)| x).sum::<f64>() / v.len() as f64;
                let var = v.iter().map(|(_, x)| (x - mean).powi(2)).sum::<f64>() / v.len() as f64;
                for (i, xi) in v {
                    batch[i] = (xi - mean) / (var + 1e-5).sqrt() * gamma[c] + beta[c];
                    running[i] = (xi - 10.0) / (4.0f64 + 1e-5).sqrt() * gamma[c] + beta[c];
                }
            }
            let close = |got: Tensor<4>, want: &[f64], what: &str| {
                for (g, w) in crate::test_support::to_vec(&got).iter().zip(want) {
                    assert!((f64::from(*g) - w).abs() < 1e-4, "{what}: {g} vs {w}");
                }
            };
            close(normalise(&norm, BatchNormStatistics::Running, input()), &running, "running");
            close(normalise(&norm, BatchNormStatistics::Batch, input()), &batch, "batch");
            // The running statistics were not moved by the batch form.
            close(normalise(&norm, BatchNormStatistics::Running, input()), &running, "running again");
            assert_eq!(crate::test_support::to_vec(&norm.running_mean.value()), vec![10.0, 10.0]);
        }
    }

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
