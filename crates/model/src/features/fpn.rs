//! The feature pyramid of MVSFormer++ (paper App. A-1): a four-level CNN encoder and a top-down decoder giving
//! F_FPN^l with C = [64, 32, 16, 8] channels at 1/8, 1/4, 1/2 and 1 of the input.
//!
//! The encoder and the decoder are separate calls because the 1/8 encoder output is where the frustoconical
//! positional encoding and the side-view attention enter (paper App. A-1) before the decoder runs.

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{BatchNorm, PaddingConfig2d};
use burn::tensor::{Device, Tensor};

use crate::layers::{Activation, BatchNormStatistics, ConvBnAct2d, ConvBnAct2dConfig};
use kernels::conv::Convolve;
use kernels::resize::upsample2x;

common::settings! {
/// Configuration of the [`Fpn`].
pub struct FpnConfig {
    /// Encoder channels at 1, 1/2, 1/4, 1/8 (the decoder outputs them in reverse: 64/32/16/8).
    pub channels: [usize; 4] = [8, 16, 32, 64] => with_channels,
    /// Negative slope of the encoder's LeakyReLU.
    pub leaky_slope: f64 = 0.1 => with_leaky_slope,
}
}

/// The encoder's four levels, finest first.
#[derive(Clone, Debug)]
pub struct FpnLevels {
    /// `[N, 8, H, W]`.
    pub full: Tensor<4>,
    /// `[N, 16, H/2, W/2]`.
    pub half: Tensor<4>,
    /// `[N, 32, H/4, W/4]`.
    pub quarter: Tensor<4>,
    /// `[N, 64, H/8, W/8]`: where FPE and side-view attention are added.
    pub eighth: Tensor<4>,
}

impl FpnLevels {
    /// Image `i` of the batch, each level `[1, C, h, w]`.
    fn image(&self, i: usize) -> Self {
        let one = |t: &Tensor<4>| t.clone().narrow(0, i, 1);
        Self { full: one(&self.full), half: one(&self.half), quarter: one(&self.quarter), eighth: one(&self.eighth) }
    }
}

/// One decoder output: Conv → BN → Swish.
#[derive(Module, Debug)]
pub struct DecoderOut {
    /// Weight `[C_l, 64, k, k]` with bias (as MVSFormer++).
    pub conv: Conv2d,
    /// Normalisation over (N, H, W).
    pub norm: BatchNorm,
    /// What the batch norm normalises with outside training.
    #[module(skip)]
    pub statistics: BatchNormStatistics,
}

impl DecoderOut {
    fn new(channels: [usize; 2], kernel: usize, statistics: BatchNormStatistics, device: &Device) -> Self {
        let p = kernel / 2;
        Self {
            conv: Conv2dConfig::new(channels, [kernel, kernel])
                .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
                .init(device),
            norm: crate::layers::batch_norm(channels[1], device),
            statistics,
        }
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        kernels::activation::silu(crate::layers::normalise(&self.norm, self.statistics, self.conv.convolve(x)))
    }
}

/// The FPN: encoder (Conv → BN → LeakyReLU(0.1)) and top-down decoder.
#[derive(Module, Debug)]
pub struct Fpn {
    /// 3→8, 7×7 and 8→8, 5×5 at full resolution.
    pub level0: Vec<ConvBnAct2d>,
    /// 8→16 5×5 stride 2, then two 16→16 3×3 at 1/2.
    pub level1: Vec<ConvBnAct2d>,
    /// 16→32 5×5 stride 2, then two 3×3 at 1/4.
    pub level2: Vec<ConvBnAct2d>,
    /// 32→64 3×3 stride 2, then two 3×3 at 1/8.
    pub level3: Vec<ConvBnAct2d>,
    /// 1×1, 64→64 + BN + Swish: F_FPN^1 at 1/8.
    pub out0: DecoderOut,
    /// Laterals 1×1 (with bias) from the 1/4, 1/2 and 1 encoder levels to 64 channels.
    pub inner: Vec<Conv2d>,
    /// 3×3, 64→32/16/8 + BN + Swish: F_FPN^2..4.
    pub outs: Vec<DecoderOut>,
    /// What the batch norms normalise with outside training (the network's `batch_norm` setting).
    #[module(skip)]
    pub statistics: BatchNormStatistics,
}

impl FpnConfig {
    /// Builds the FPN on `device`, its batch norms reading `statistics` outside training.
    pub fn init(&self, statistics: BatchNormStatistics, device: &Device) -> Fpn {
        let [c0, c1, c2, c3] = self.channels;
        let act = Activation::LeakyRelu(self.leaky_slope);
        let conv = |i, o, k, s| {
            ConvBnAct2dConfig::new([i, o], k)
                .with_stride(s)
                .with_activation(act)
                .with_statistics(statistics)
                .init(device)
        };
        let top = c3;
        Fpn {
            level0: vec![conv(3, c0, 7, 1), conv(c0, c0, 5, 1)],
            level1: vec![conv(c0, c1, 5, 2), conv(c1, c1, 3, 1), conv(c1, c1, 3, 1)],
            level2: vec![conv(c1, c2, 5, 2), conv(c2, c2, 3, 1), conv(c2, c2, 3, 1)],
            level3: vec![conv(c2, c3, 3, 2), conv(c3, c3, 3, 1), conv(c3, c3, 3, 1)],
            out0: DecoderOut::new([top, c3], 1, statistics, device),
            inner: [c2, c1, c0].iter().map(|&c| Conv2dConfig::new([c, top], [1, 1]).init(device)).collect(),
            outs: [c2, c1, c0].iter().map(|&c| DecoderOut::new([top, c], 3, statistics, device)).collect(),
            statistics,
        }
    }

    /// Output channels of the four stages, coarse to fine: C_l = [64, 32, 16, 8].
    pub fn stage_channels(&self) -> [usize; 4] {
        let [c0, c1, c2, c3] = self.channels;
        [c3, c2, c1, c0]
    }
}

fn chain(blocks: &[ConvBnAct2d], x: Tensor<4>) -> Tensor<4> {
    blocks.iter().fold(x, |x, b| b.forward(x))
}

impl Fpn {
    /// The encoder: `[N, 3, H, W]` (N = B·V views) → the four levels.
    pub fn encode(&self, images: Tensor<4>) -> FpnLevels {
        let full = chain(&self.level0, images);
        let half = chain(&self.level1, full.clone());
        let quarter = chain(&self.level2, half.clone());
        let eighth = chain(&self.level3, quarter.clone());
        FpnLevels { full, half, quarter, eighth }
    }

    /// The decoder from the encoder levels and the (fused) 1/8 map `top [N, 64, H/8, W/8]`:
    /// F_FPN^l for l = 1..4, `[N, 64, H/8, W/8]`, `[N, 32, H/4, W/4]`, `[N, 16, H/2, W/2]`, `[N, 8, H, W]`.
    ///
    /// Without autodiff, one image at a time (unless batch norms read the batch's statistics at inference,
    /// [`crate::layers::BatchNormStatistics::Batch`]): BatchNorm then uses its running statistics and every op is per
    /// image, so the result is the same, and the 64-channel full-size maps (upsampled, lateral and their sum) exist
    /// for one image instead of N (at 832×1152, N = 5: 3 × 1.2 GB → 3 × 0.25 GB at the peak).
    pub fn decode(&self, levels: &FpnLevels, top: Tensor<4>) -> Vec<Tensor<4>> {
        let images = top.dims()[0];
        // Under batch statistics the images share them, as in training: one batch.
        if images < 2 || top.device().is_autodiff() || self.statistics == BatchNormStatistics::Batch {
            return self.decode_batch(levels, top);
        }
        let per_image: Vec<Vec<Tensor<4>>> =
            (0..images).map(|i| self.decode_batch(&levels.image(i), top.clone().narrow(0, i, 1))).collect();
        (0..per_image[0].len()).map(|l| Tensor::cat(per_image.iter().map(|o| o[l].clone()).collect(), 0)).collect()
    }

    fn decode_batch(&self, levels: &FpnLevels, top: Tensor<4>) -> Vec<Tensor<4>> {
        let mut outputs = vec![self.out0.forward(top.clone())];
        let laterals = [&levels.quarter, &levels.half, &levels.full];
        let mut intra = top;
        for ((lateral, inner), out) in laterals.iter().zip(&self.inner).zip(&self.outs) {
            // ×2 bilinear, align_corners = true (MVSFormer++), as matmuls so it trains on every backend.
            intra = upsample2x(intra) + inner.convolve((*lateral).clone());
            outputs.push(out.forward(intra.clone()));
        }
        outputs
    }

    /// Encoder then decoder with nothing added at 1/8.
    pub fn forward(&self, images: Tensor<4>) -> Vec<Tensor<4>> {
        let levels = self.encode(images);
        let top = levels.eighth.clone();
        self.decode(&levels, top)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decoding_one_image_at_a_time_keeps_each_image_in_its_place() {
        // Without autodiff the decoder runs image by image; its result must be the batch's, image for image, at
        // every level: each image decoded alone (a batch of one takes the batched path) is the reference.
        for device in crate::test_support::devices() {
            let fpn = FpnConfig::new().init(BatchNormStatistics::Running, &device);
            let mut rng = crate::test_support::Rng::new(3);
            // Independent random levels, so that every image's features differ everywhere.
            let mut level = |c, h, w| rng.tensor([3, c, h, w], -3.0, 3.0, &device);
            let levels = FpnLevels {
                full: level(8, 32, 48),
                half: level(16, 16, 24),
                quarter: level(32, 8, 12),
                eighth: level(64, 4, 6),
            };
            let top = level(64, 4, 6);
            let batched = fpn.decode(&levels, top.clone());
            for i in 0..3 {
                let alone = fpn.decode_batch(&levels.image(i), top.clone().narrow(0, i, 1));
                for (l, (b, a)) in batched.iter().zip(&alone).enumerate() {
                    let (b, a) =
                        (crate::test_support::to_vec(&b.clone().narrow(0, i, 1)), crate::test_support::to_vec(a));
                    let worst = b.iter().zip(&a).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
                    assert!(worst < 1e-5, "image {i}, level {l}: differs by {worst}");
                }
            }
        }
    }

    #[test]
    fn pyramid_shapes_and_parameter_count() {
        for device in crate::test_support::devices() {
            let config = FpnConfig::new();
            let fpn = config.init(BatchNormStatistics::Running, &device);
            let out = fpn.forward(Tensor::random([2, 3, 64, 128], burn::tensor::Distribution::Default, &device));
            let dims: Vec<[usize; 4]> = out.iter().map(Tensor::dims).collect();
            assert_eq!(dims, vec![[2, 64, 8, 16], [2, 32, 16, 32], [2, 16, 32, 64], [2, 8, 64, 128]]);
            assert_eq!(config.stage_channels(), [64, 32, 16, 8]);
            // Hand count: encoder convs (no bias) + BN (γ, β), decoder convs (bias) + BN.
            let enc = 3 * 8 * 49
                + 8 * 8 * 25
                + 8 * 16 * 25
                + 2 * 16 * 16 * 9
                + 16 * 32 * 25
                + 2 * 32 * 32 * 9
                + 32 * 64 * 9
                + 2 * 64 * 64 * 9;
            let enc_bn = 2 * (8 * 2 + 16 * 3 + 32 * 3 + 64 * 3);
            let dec = (64 * 64 + 64 + 128) + (32 * 64 + 64) + (16 * 64 + 64) + (8 * 64 + 64);
            let dec_out = (64 * 32 * 9 + 32 + 64) + (64 * 16 * 9 + 16 + 32) + (64 * 8 * 9 + 8 + 16);
            assert_eq!(crate::layers::trainable_parameter_count(&fpn), enc + enc_bn + dec + dec_out);
        }
    }
}
