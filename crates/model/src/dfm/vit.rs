//! The DINOv2 ViT encoder of Depth Anything V2 (paper §III), layer for layer as the official `dinov2.py`:
//! patch embedding, cls token, interpolated position embedding, pre-norm blocks with LayerScale, final norm.

use burn::module::{Module, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Initializer, LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::{Device, Tensor};

use super::DinoTokens;
use super::pos_embed::interpolate_pos_embed;
use kernels::conv::Convolve;

common::settings! {
/// Sizes of the DINOv2 encoder. The defaults are ViT-S/14 as Depth Anything V2-Small builds it.
pub struct DinoVisionTransformerConfig {
    /// Token width D (ViT-S: 384).
    pub embed_dim: usize = 384 => with_embed_dim,
    /// Number of transformer blocks (ViT-S: 12).
    pub depth: usize = 12 => with_depth,
    /// Attention heads; D must be divisible by it (ViT-S: 6).
    pub num_heads: usize = 6 => with_num_heads,
    /// MLP hidden width = mlp_ratio · D.
    pub mlp_ratio: usize = 4 => with_mlp_ratio,
    /// Patch side in pixels.
    pub patch_size: usize = 14 => with_patch_size,
    /// Side of the square patch grid the position embedding is stored for (518 / 14 = 37).
    pub pos_grid: usize = 37 => with_pos_grid,
    /// LayerNorm epsilon (DINOv2: 1e-6).
    pub layer_norm_eps: f64 = 1e-6 => with_layer_norm_eps,
    /// LayerScale initial value (Depth Anything V2 builds DINOv2 with `init_values = 1.0`).
    pub layer_scale_init: f64 = 1.0 => with_layer_scale_init,
    /// Offset added to the target grid before computing the bicubic scale factor (DINOv2: 0.1).
    pub interpolate_offset: f64 = 0.1 => with_interpolate_offset,
}
}

/// Patch embedding: a stride-`p` convolution, flattened to tokens.
#[derive(Module, Debug)]
pub struct PatchEmbed {
    /// Conv2d 3 → D, kernel = stride = p. Weight `[D, 3, p, p]`.
    pub proj: Conv2d,
}

/// Multi-head self-attention with one fused qkv projection (the official `attn.qkv` maps onto it 1:1).
#[derive(Module, Debug)]
pub struct Attention {
    /// Linear D → 3D, output laid out as (q | k | v), each split into heads. Weight `[D, 3D]`.
    pub qkv: Linear,
    /// Linear D → D. Weight `[D, D]`.
    pub proj: Linear,
    /// Number of heads.
    pub num_heads: usize,
}

impl Attention {
    /// `[B, N, D] -> [B, N, D]`.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        // softmax(q·kᵀ / √(D/h))·v per head of the fused projection, split as the official reshape/permute.
        let out = kernels::attention::fused_self_attention(self.qkv.forward(x), self.num_heads);
        self.proj.forward(out)
    }
}

/// LayerScale: a learned per-channel gain on a residual branch.
#[derive(Module, Debug)]
pub struct LayerScale {
    /// Gain γ, `[D]`.
    pub gamma: Param<Tensor<1>>,
}

impl LayerScale {
    /// `[B, N, D] -> [B, N, D]`.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        x * self.gamma.val().unsqueeze::<3>()
    }
}

/// The two-layer GELU MLP of a block.
#[derive(Module, Debug)]
pub struct Mlp {
    /// Linear D → r·D. Weight `[D, rD]`.
    pub fc1: Linear,
    /// Linear r·D → D. Weight `[rD, D]`.
    pub fc2: Linear,
}

impl Mlp {
    /// `[B, N, D] -> [B, N, D]`.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        self.fc2.forward(kernels::activation::gelu(self.fc1.forward(x)))
    }
}

/// One pre-norm transformer block: x + ls1(attn(norm1 x)), then x + ls2(mlp(norm2 x)).
#[derive(Module, Debug)]
pub struct Block {
    /// LayerNorm over D.
    pub norm1: LayerNorm,
    /// Self-attention.
    pub attn: Attention,
    /// LayerScale of the attention branch.
    pub ls1: LayerScale,
    /// LayerNorm over D.
    pub norm2: LayerNorm,
    /// Feed-forward.
    pub mlp: Mlp,
    /// LayerScale of the MLP branch.
    pub ls2: LayerScale,
}

impl Block {
    /// `[B, N, D] -> [B, N, D]`.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let x = x.clone() + self.ls1.forward(self.attn.forward(self.norm1.forward(x)));
        x.clone() + self.ls2.forward(self.mlp.forward(self.norm2.forward(x)))
    }
}

/// The DINOv2 vision transformer (no register tokens, no head).
#[derive(Module, Debug)]
pub struct DinoVisionTransformer {
    /// Patch embedding.
    pub patch_embed: PatchEmbed,
    /// Class token, `[1, 1, D]`.
    pub cls_token: Param<Tensor<3>>,
    /// Position embedding of the cls token and the stored g×g grid, `[1, 1 + g², D]`.
    pub pos_embed: Param<Tensor<3>>,
    /// Mask token of DINOv2 pretraining, `[1, D]`: in the checkpoint, unused at inference.
    pub mask_token: Param<Tensor<2>>,
    /// The transformer blocks.
    pub blocks: Vec<Block>,
    /// Final LayerNorm, applied to every returned intermediate output.
    pub norm: LayerNorm,
    /// Patch side p.
    pub patch_size: usize,
    /// Stored grid side g.
    pub pos_grid: usize,
    /// Bicubic scale-factor offset (0.1).
    pub interpolate_offset: f64,
}

impl DinoVisionTransformerConfig {
    /// Builds the encoder with the official initialisation's shapes (values are replaced when weights load).
    pub fn init(&self, device: &Device) -> DinoVisionTransformer {
        assert!(
            self.num_heads > 0 && self.embed_dim.is_multiple_of(self.num_heads),
            "DinoVisionTransformerConfig: embed_dim {} is not divisible by num_heads {}",
            self.embed_dim,
            self.num_heads
        );
        let d = self.embed_dim;
        let p = self.patch_size;
        let norm = || LayerNormConfig::new(d).with_epsilon(self.layer_norm_eps).init(device);
        let trunc = Initializer::Normal { mean: 0.0, std: 0.02 };
        let blocks = (0..self.depth)
            .map(|_| Block {
                norm1: norm(),
                attn: Attention {
                    qkv: LinearConfig::new(d, 3 * d).with_initializer(trunc.clone()).init(device),
                    proj: LinearConfig::new(d, d).with_initializer(trunc.clone()).init(device),
                    num_heads: self.num_heads,
                },
                ls1: LayerScale { gamma: Initializer::Constant { value: self.layer_scale_init }.init([d], device) },
                norm2: norm(),
                mlp: Mlp {
                    fc1: LinearConfig::new(d, self.mlp_ratio * d).with_initializer(trunc.clone()).init(device),
                    fc2: LinearConfig::new(self.mlp_ratio * d, d).with_initializer(trunc.clone()).init(device),
                },
                ls2: LayerScale { gamma: Initializer::Constant { value: self.layer_scale_init }.init([d], device) },
            })
            .collect();
        DinoVisionTransformer {
            patch_embed: PatchEmbed { proj: Conv2dConfig::new([3, d], [p, p]).with_stride([p, p]).init(device) },
            cls_token: Initializer::Normal { mean: 0.0, std: 1e-6 }.init([1, 1, d], device),
            pos_embed: trunc.init([1, 1 + self.pos_grid * self.pos_grid, d], device),
            mask_token: Initializer::Zeros.init([1, d], device),
            blocks,
            norm: norm(),
            patch_size: p,
            pos_grid: self.pos_grid,
            interpolate_offset: self.interpolate_offset,
        }
    }
}

impl DinoVisionTransformer {
    /// Token width D.
    pub fn embed_dim(&self) -> usize {
        self.norm.gamma.lazy_shape().dims::<1>()[0]
    }

    /// Patch tokens with the cls token in front and the (interpolated) position embedding added.
    /// `[B, 3, h, w] -> [B, 1 + gh·gw, D]`, gh = h/p, gw = w/p (h, w multiples of p).
    pub fn prepare_tokens(&self, x: Tensor<4>) -> Tensor<3> {
        let [b, _, h, w] = x.dims();
        let p = self.patch_size;
        assert!(
            h.is_multiple_of(p) && w.is_multiple_of(p) && h > 0 && w > 0,
            "DINOv2 input {h}×{w} is not a positive multiple of the patch size {p}"
        );
        let tokens = self.patch_embed.proj.convolve(x).flatten::<3>(2, 3).swap_dims(1, 2);
        let d = self.embed_dim();
        let cls = self.cls_token.val().expand([b, 1, d]);
        let tokens = Tensor::cat(vec![cls, tokens], 1);
        let pos = interpolate_pos_embed(self.pos_embed.val(), self.pos_grid, h, w, p, self.interpolate_offset);
        tokens + pos
    }

    /// The outputs of the blocks in `layers` (0-based), each through the final norm, cls token dropped.
    /// `[B, 3, h, w] -> DinoTokens { layers: len(layers) × [B, gh·gw, D], grid: (gh, gw) }`.
    pub fn intermediate_layers(&self, x: Tensor<4>, layers: &[usize]) -> DinoTokens {
        let [_, _, h, w] = x.dims();
        let grid = (h / self.patch_size, w / self.patch_size);
        let last = layers.iter().copied().max().unwrap_or(0);
        assert!(last < self.blocks.len(), "intermediate layer {last} ≥ depth {}", self.blocks.len());
        let mut x = self.prepare_tokens(x);
        let mut outputs = Vec::with_capacity(layers.len());
        for (i, block) in self.blocks.iter().enumerate().take(last + 1) {
            x = block.forward(x);
            if layers.contains(&i) {
                let normed = self.norm.forward(x.clone());
                let [b, n, d] = normed.dims();
                outputs.push(normed.slice([0..b, 1..n, 0..d]));
            }
        }
        DinoTokens { layers: outputs, grid }
    }
}
