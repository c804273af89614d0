//! Side View Attention (paper App. A-1; details our choice): the reference view's DINOv2 tokens F_DINO
//! (blocks 5, 8, 11) are refined by two self-attention blocks with level-wise residual mixing, then every view's
//! 1/8 FPN feature, projected to the token width, cross-attends to them (three blocks). The result is projected
//! (3×3 conv + BN + SiLU) to 64 channels and bilinearly resized onto the 1/8 map, to be added there.
//!
//! The queries live on the token grid (⌊H/14⌋ × ⌊W/14⌋): the 1/8 features are resized to it first, since the
//! two grids do not divide (36×45 vs 64×80 at 512×640). All V views of an item share one query sequence, so
//! the reference tokens are never copied per view.

use burn::module::{Module, Param};
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::{Device, Tensor};

use super::attention::{AttentionBlock, AttentionBlockConfig, AttentionKind};
use crate::dfm::DinoTokens;
use crate::error::ModelError;
use crate::layers::{Activation, BatchNormStatistics, ConvBnAct2d, ConvBnAct2dConfig};
use kernels::resize::bilinear_resize;

common::settings! {
/// Configuration of the [`SideViewAttention`].
pub struct SideViewAttentionConfig {
    /// Token width (DINOv2 ViT-S: 384).
    pub token_dim: usize = 384 => with_token_dim,
    /// Attention heads.
    pub heads: usize = 6 => with_heads,
    /// Channels of the 1/8 FPN map (input and output).
    pub feature_channels: usize = 64 => with_feature_channels,
    /// Indices into `DinoTokens::layers` (blocks 2, 5, 8, 11) of the three levels used: blocks 5, 8, 11.
    pub token_layers: [usize; 3] = [1, 2, 3] => with_token_layers,
    /// Linear (elu+1, default) or softmax attention.
    pub attention: AttentionKind = AttentionKind::Linear => with_attention,
    /// MLP hidden width as a multiple of the token width.
    pub mlp_ratio: usize = 4 => with_mlp_ratio,
    /// Initial LayerScale.
    pub layer_scale_init: f64 = 1.0 => with_layer_scale_init,
    /// Initial weight of the level-wise residual mixing.
    pub mix_init: f64 = 0.5 => with_mix_init,
}
}

/// The side-view attention module.
#[derive(Module, Debug)]
pub struct SideViewAttention {
    /// Two self-attention blocks on the reference tokens.
    pub self_blocks: Vec<AttentionBlock>,
    /// LayerNorm after each level's mixing.
    pub mix_norms: Vec<LayerNorm>,
    /// Mixing weights `[2]` (init 0.5): r_i = LN(w_i·SA_i(r_{i−1}) + t_i).
    pub mix: Param<Tensor<1>>,
    /// 1/8 feature → token width, weight `[64, 384]`.
    pub query_projection: Linear,
    /// Three cross-attention blocks (queries: the views, context: the refined reference tokens).
    pub cross_blocks: Vec<AttentionBlock>,
    /// 3×3 conv 384 → 64 + BN + SiLU.
    pub output: ConvBnAct2d,
    /// Which token levels are used.
    #[module(skip)]
    pub token_layers: [usize; 3],
}

impl SideViewAttentionConfig {
    /// Builds the module on `device`, its batch norm reading `statistics` outside training.
    pub fn init(&self, statistics: BatchNormStatistics, device: &Device) -> SideViewAttention {
        let block = |cross| {
            AttentionBlockConfig::new(self.token_dim, self.heads, cross)
                .with_kind(self.attention)
                .with_mlp_ratio(self.mlp_ratio)
                .with_layer_scale_init(self.layer_scale_init)
                .init(device)
        };
        SideViewAttention {
            self_blocks: (0..2).map(|_| block(false)).collect(),
            mix_norms: (0..2).map(|_| LayerNormConfig::new(self.token_dim).with_epsilon(1e-6).init(device)).collect(),
            mix: Param::from_tensor(Tensor::full([2], self.mix_init, device)),
            query_projection: LinearConfig::new(self.feature_channels, self.token_dim).init(device),
            cross_blocks: (0..3).map(|_| block(true)).collect(),
            output: ConvBnAct2dConfig::new([self.token_dim, self.feature_channels], 3)
                .with_bias(true)
                .with_activation(Activation::Silu)
                .with_statistics(statistics)
                .init(device),
            token_layers: self.token_layers,
        }
    }
}

impl SideViewAttention {
    /// Checks that `tokens` hold the configured levels as `[B, gh·gw, C]` for `batch` items.
    pub fn check_tokens(&self, tokens: &DinoTokens, batch: usize) -> Result<(), ModelError> {
        let (gh, gw) = tokens.grid;
        let dim = self.query_projection.weight.dims()[1];
        for &i in &self.token_layers {
            let got = tokens.layers.get(i).map(|t| t.dims().to_vec()).unwrap_or_default();
            if got != [batch, gh * gw, dim] {
                return Err(ModelError::Shape {
                    field: "DinoTokens.layers",
                    got,
                    expected: format!("level {i} as [{batch}, {}, {dim}]", gh * gw),
                });
            }
        }
        Ok(())
    }

    /// `features [B·V, 64, h, w]` (item-major views), the reference tokens → the residual `[B·V, 64, h, w]`
    /// to add to the 1/8 map.
    pub fn forward(&self, features: Tensor<4>, tokens: &DinoTokens, views: usize) -> Tensor<4> {
        let [n, c, h, w] = features.dims();
        let batch = n / views;
        let (gh, gw) = tokens.grid;
        let levels: Vec<Tensor<3>> = self.token_layers.iter().map(|&i| tokens.layers[i].clone()).collect();

        // Reference tokens: r_0 = t_0, r_i = LN(w_i·SA(r_{i−1}) + t_i).
        let mut context = vec![levels[0].clone()];
        for (i, (block, norm)) in self.self_blocks.iter().zip(&self.mix_norms).enumerate() {
            let refined = block.forward(context[i].clone(), None);
            let weight = self.mix.val().slice([i..i + 1]).unsqueeze::<3>();
            context.push(norm.forward(refined.mul(weight) + levels[i + 1].clone()));
        }

        // Queries: every view's 1/8 map on the token grid, all views of an item in one sequence.
        let dim = self.query_projection.weight.dims()[1];
        let grid = bilinear_resize(features, gh, gw, true); // [N, 64, gh, gw]
        let queries = grid.reshape([n, c, gh * gw]).swap_dims(1, 2); // [N, gh·gw, 64]
        let mut x = self.query_projection.forward(queries).reshape([batch, views * gh * gw, dim]);
        for (block, ctx) in self.cross_blocks.iter().zip(context) {
            x = block.forward(x, Some(ctx));
        }
        let x = x.reshape([n, gh * gw, dim]).swap_dims(1, 2).reshape([n, dim, gh, gw]);
        bilinear_resize(self.output.forward(x), h, w, true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;

    fn random_tokens(batch: usize, grid: (usize, usize), dim: usize, device: &Device) -> DinoTokens {
        let layers = (0..4)
            .map(|_| Tensor::random([batch, grid.0 * grid.1, dim], Distribution::Normal(0., 1.), device))
            .collect();
        DinoTokens { layers, grid }
    }

    fn small() -> SideViewAttentionConfig {
        SideViewAttentionConfig::new().with_token_dim(32).with_heads(4).with_feature_channels(16)
    }

    #[test]
    fn output_shape_and_both_attention_kinds() {
        for device in crate::test_support::devices() {
            for kind in [AttentionKind::Linear, AttentionKind::Softmax] {
                let sva = small().with_attention(kind).init(BatchNormStatistics::Running, &device);
                let tokens = random_tokens(2, (4, 5), 32, &device);
                sva.check_tokens(&tokens, 2).unwrap();
                let feats = Tensor::<4>::random([6, 16, 8, 10], Distribution::Default, &device);
                assert_eq!(sva.forward(feats, &tokens, 3).dims(), [6, 16, 8, 10]);
            }
        }
    }

    #[test]
    fn wrong_tokens_are_refused() {
        let device = crate::test_support::ndarray();
        let sva = small().init(BatchNormStatistics::Running, &device);
        let tokens = random_tokens(2, (4, 5), 24, &device);
        let err = sva.check_tokens(&tokens, 2).unwrap_err();
        assert!(err.to_string().starts_with("DinoTokens.layers"), "{err}");
    }

    #[test]
    fn each_view_sees_the_reference_tokens() {
        // Changing the reference tokens changes every view's output, since all views attend to them.
        let device = Device::flex();
        let sva = small().init(BatchNormStatistics::Running, &device);
        let feats = Tensor::<4>::random([3, 16, 8, 10], Distribution::Default, &device);
        let a = sva.forward(feats.clone(), &random_tokens(1, (4, 5), 32, &device), 3);
        let b = sva.forward(feats, &random_tokens(1, (4, 5), 32, &device), 3);
        let per_view: Vec<f32> =
            (a - b).abs().sum_dim(3).sum_dim(2).sum_dim(1).reshape([3]).to_data().try_to_vec().unwrap();
        assert!(per_view.iter().all(|d| *d > 1e-3), "{per_view:?}");
    }
}
