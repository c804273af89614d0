//! Cost-volume regularisation (paper §III: the 3D U-Net that refines the raw volume; MonoMVSNet `reg2d`), split into
//! a trunk that yields CV_reg (what Cost-Crafter refines as CV_multi at stage 1 by default: our choice, DESIGN.md
//! "Choices"; the paper's CV_multi is the raw volume, §III-B) and a probability head that turns it into logits.
//!
//! Trunk: (1,3,3) conv G→8; three levels of a (1,3,3) stride-(1,2,2) conv doubling the channels (8→16→32→64)
//! each followed by a 3×3×3 conv; three (1,3,3) transposed convs back up with skip-adds. H_l and W_l must
//! therefore divide by 8, which H, W multiples of 64 guarantee at every stage.

use burn::module::Module;
use burn::nn::conv::{Conv3d, Conv3dConfig};
use burn::tensor::{Device, Tensor};

use crate::layers::{BatchNormStatistics, ConvBnAct3d, ConvBnAct3dConfig, DeconvBnAct3d, DeconvBnAct3dConfig};
use kernels::conv::Convolve;

common::settings! {
/// Configuration of a [`Regularizer`].
pub struct RegularizerConfig {
    /// Input channels: the stage's correlation groups G_l.
    pub groups: usize => with_groups,
    /// Base width of the U-Net, also the channel count C of CV_reg.
    pub base_channels: usize = 8 => with_base_channels,
    /// Whether the stage has its own probability head (off at stage 1 when Cost-Crafter gives the logits).
    pub probability_head: bool = true => with_probability_head,
    /// Whether the stage has a trunk (off at stage 1 when Cost-Crafter refines CV_raw itself); without one,
    /// CV_reg is CV_raw.
    pub trunk: bool = true => with_trunk,
}
}

/// The U-Net trunk: CV_raw `[B, G, D, H, W]` → CV_reg `[B, C, D, H, W]`.
#[derive(Module, Debug)]
pub struct RegularizerTrunk {
    /// (1,3,3) conv G → C.
    pub input: ConvBnAct3d,
    /// Per level: (1,3,3) stride (1,2,2) conv, channels ×2.
    pub down: Vec<ConvBnAct3d>,
    /// Per level: 3×3×3 conv at that level.
    pub mix: Vec<ConvBnAct3d>,
    /// Per level, coarse to fine: (1,3,3) transposed conv, channels ÷2, H and W ×2.
    pub up: Vec<DeconvBnAct3d>,
}

/// The probability head: a 1×1×1 conv C → 1 (no bias), CV_reg → logits `[B, D, H, W]`.
#[derive(Module, Debug)]
pub struct ProbabilityHead {
    /// Weight `[1, C, 1, 1, 1]`.
    pub conv: Conv3d,
}

/// Trunk + head of one stage.
#[derive(Module, Debug)]
pub struct Regularizer {
    /// CV_raw → CV_reg; `None` where Cost-Crafter takes CV_raw directly (our choice, DESIGN.md "Choices").
    pub trunk: Option<RegularizerTrunk>,
    /// CV_reg → logits; `None` where Cost-Crafter replaces it (stage 1, paper §III-A).
    pub head: Option<ProbabilityHead>,
}

impl RegularizerConfig {
    /// Builds the regulariser on `device`, its batch norms reading `statistics` outside training.
    pub fn init(&self, statistics: BatchNormStatistics, device: &Device) -> Regularizer {
        let c = self.base_channels;
        let widths = [c, 2 * c, 4 * c, 8 * c];
        let conv = |i, o, kernel, stride| {
            ConvBnAct3dConfig::new([i, o], kernel).with_stride(stride).with_statistics(statistics).init(device)
        };
        let up = |i, o| DeconvBnAct3dConfig::new([i, o]).with_statistics(statistics).init(device);
        let trunk = self.trunk.then(|| RegularizerTrunk {
            input: conv(self.groups, c, [1, 3, 3], [1, 1, 1]),
            down: (0..3).map(|l| conv(widths[l], widths[l + 1], [1, 3, 3], [1, 2, 2])).collect(),
            mix: (1..4).map(|l| conv(widths[l], widths[l], [3, 3, 3], [1, 1, 1])).collect(),
            up: (1..4).rev().map(|l| up(widths[l], widths[l - 1])).collect(),
        });
        let head = self
            .probability_head
            .then(|| ProbabilityHead { conv: Conv3dConfig::new([c, 1], [1, 1, 1]).with_bias(false).init(device) });
        Regularizer { trunk, head }
    }
}

impl RegularizerTrunk {
    /// CV_raw `[B, G, D, H, W]` → CV_reg `[B, C, D, H, W]`.
    pub fn forward(&self, cost_volume: Tensor<5>) -> Tensor<5> {
        let mut skips = vec![self.input.forward(cost_volume)];
        for (down, mix) in self.down.iter().zip(&self.mix) {
            let x = mix.forward(down.forward(skips.last().expect("non-empty").clone()));
            skips.push(x);
        }
        let mut x = skips.pop().expect("coarsest level");
        for up in &self.up {
            x = skips.pop().expect("one skip per level") + up.forward(x);
        }
        x
    }
}

impl ProbabilityHead {
    /// CV_reg `[B, C, D, H, W]` → logits `[B, D, H, W]`.
    pub fn forward(&self, cost_volume_reg: Tensor<5>) -> Tensor<4> {
        let [b, _, d, h, w] = cost_volume_reg.dims();
        self.conv.convolve(cost_volume_reg).reshape([b, d, h, w])
    }
}

impl Regularizer {
    /// CV_raw → CV_reg (CV_raw itself without a trunk).
    pub fn regularize(&self, cost_volume: Tensor<5>) -> Tensor<5> {
        match &self.trunk {
            Some(trunk) => trunk.forward(cost_volume),
            None => cost_volume,
        }
    }

    /// CV_raw → (CV_reg, logits); CV_reg = CV_raw without a trunk, no logits without a head.
    pub fn forward(&self, cost_volume: Tensor<5>) -> (Tensor<5>, Option<Tensor<4>>) {
        let reg = self.regularize(cost_volume);
        let logits = self.head.as_ref().map(|head| head.forward(reg.clone()));
        (reg, logits)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;

    #[test]
    fn trunk_keeps_the_volume_size_and_has_eight_channels() {
        for device in crate::test_support::devices() {
            let reg = RegularizerConfig::new(4).init(BatchNormStatistics::Running, &device);
            let cv = Tensor::<5>::random([2, 4, 4, 16, 24], Distribution::Default, &device);
            let (cv_reg, logits) = reg.forward(cv);
            assert_eq!(cv_reg.dims(), [2, 8, 4, 16, 24]);
            assert_eq!(logits.expect("a head").dims(), [2, 4, 16, 24]);
        }
    }

    #[test]
    fn parameter_count_matches_the_layer_list() {
        let reg = RegularizerConfig::new(8).init(BatchNormStatistics::Running, &crate::test_support::ndarray());
        let bn = |c: usize| 2 * c;
        let expect = (8 * 8 * 9 + bn(8))
            + (8 * 16 * 9 + bn(16))
            + (16 * 32 * 9 + bn(32))
            + (32 * 64 * 9 + bn(64))
            + (16 * 16 * 27 + bn(16))
            + (32 * 32 * 27 + bn(32))
            + (64 * 64 * 27 + bn(64))
            + (64 * 32 * 9 + bn(32))
            + (32 * 16 * 9 + bn(16))
            + (16 * 8 * 9 + bn(8))
            + 8;
        assert_eq!(crate::layers::trainable_parameter_count(&reg), expect);
    }
}
