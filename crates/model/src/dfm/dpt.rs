//! The DPT head of Depth Anything V2 (paper §III), as the official `DPTHead` with `use_bn = False`,
//! `use_clstoken = False`: reassemble four token maps at 4×, 2×, 1×, ½× the patch grid, fuse them coarse to fine
//! with residual conv units, and decode to one channel of relative inverse depth at the input size.

use burn::module::Module;
use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, Conv2dConfig, ConvTranspose2d, ConvTranspose2dConfig};
use burn::tensor::Device;
use burn::tensor::Tensor;
use burn::tensor::activation::relu;

use kernels::conv::Convolve;
use kernels::resize::bilinear_resize;

common::settings! {
/// Sizes of the DPT head. The defaults are Depth Anything V2-Small's.
pub struct DptHeadConfig {
    /// Token width D of the encoder (ViT-S: 384).
    pub in_channels: usize = 384 => with_in_channels,
    /// Width of the fusion path, the official `features` (Small: 64).
    pub features: usize = 64 => with_features,
    /// Channels of the four reassembled maps, the official `out_channels` (Small: [48, 96, 192, 384]).
    pub out_channels: [usize; 4] = [48, 96, 192, 384] => with_out_channels,
    /// Hidden width of the last 3×3 conv (official `head_features_2`: 32).
    pub head_features: usize = 32 => with_head_features,
    /// Patch side: the depth is decoded at (patch·gh, patch·gw).
    pub patch_size: usize = 14 => with_patch_size,
}
}

/// The resizes of the four reassembled maps (official `resize_layers.{0,1,3}`; `.2` is the identity).
#[derive(Module, Debug)]
pub struct ResizeLayers {
    /// ConvTranspose2d k4 s4 (×4) on map 1. Weight `[c1, c1, 4, 4]`.
    pub up4: ConvTranspose2d,
    /// ConvTranspose2d k2 s2 (×2) on map 2. Weight `[c2, c2, 2, 2]`.
    pub up2: ConvTranspose2d,
    /// Conv2d k3 s2 p1 (×½) on map 4. Weight `[c4, c4, 3, 3]`.
    pub down2: Conv2d,
}

/// ReLU, 3×3 conv, ReLU, 3×3 conv, plus the input (official `ResidualConvUnit`, no BN).
#[derive(Module, Debug)]
pub struct ResidualConvUnit {
    /// 3×3 conv F → F. Weight `[F, F, 3, 3]`.
    pub conv1: Conv2d,
    /// 3×3 conv F → F. Weight `[F, F, 3, 3]`.
    pub conv2: Conv2d,
}

impl ResidualConvUnit {
    /// `[B, F, h, w] -> [B, F, h, w]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let out = self.conv2.convolve(relu(self.conv1.convolve(relu(x.clone()))));
        out + x
    }
}

/// Official `FeatureFusionBlock`: (x₀ + RCU₁(x₁)) → RCU₂ → bilinear resize (align_corners = true) → 1×1 conv.
#[derive(Module, Debug)]
pub struct FeatureFusionBlock {
    /// 1×1 conv F → F. Weight `[F, F, 1, 1]`.
    pub out_conv: Conv2d,
    /// Applied to the skip input (present in `refinenet4` too, which has no skip input: unused there).
    pub res_conf_unit1: ResidualConvUnit,
    /// Applied to the sum.
    pub res_conf_unit2: ResidualConvUnit,
}

impl FeatureFusionBlock {
    /// `x [B, F, h, w]`, `skip [B, F, h, w]` → `[B, F, size]`; `size = None` doubles h and w.
    pub fn forward(&self, x: Tensor<4>, skip: Option<Tensor<4>>, size: Option<(usize, usize)>) -> Tensor<4> {
        let x = match skip {
            Some(skip) => x + self.res_conf_unit1.forward(skip),
            None => x,
        };
        let x = self.res_conf_unit2.forward(x);
        let [_, _, h, w] = x.dims();
        let (oh, ow) = size.unwrap_or((2 * h, 2 * w));
        self.out_conv.convolve(bilinear_resize(x, oh, ow, true))
    }
}

/// The official `output_conv2` Sequential: 3×3 conv, ReLU, 1×1 conv, ReLU.
#[derive(Module, Debug)]
pub struct OutputConv2 {
    /// 3×3 conv F/2 → 32 (official `output_conv2.0`). Weight `[32, F/2, 3, 3]`.
    pub conv3x3: Conv2d,
    /// 1×1 conv 32 → 1 (official `output_conv2.2`). Weight `[1, 32, 1, 1]`.
    pub conv1x1: Conv2d,
}

/// The official `scratch` module: per-level 3×3 convs to F, the fusion blocks and the output convs.
#[derive(Module, Debug)]
pub struct Scratch {
    /// 3×3 conv c1 → F, no bias. Weight `[F, c1, 3, 3]`.
    pub layer1_rn: Conv2d,
    /// 3×3 conv c2 → F, no bias.
    pub layer2_rn: Conv2d,
    /// 3×3 conv c3 → F, no bias.
    pub layer3_rn: Conv2d,
    /// 3×3 conv c4 → F, no bias.
    pub layer4_rn: Conv2d,
    /// Finest fusion (4× the patch grid).
    pub refinenet1: FeatureFusionBlock,
    /// Fusion at 2×.
    pub refinenet2: FeatureFusionBlock,
    /// Fusion at 1×.
    pub refinenet3: FeatureFusionBlock,
    /// Coarsest fusion (½×), no skip input.
    pub refinenet4: FeatureFusionBlock,
    /// 3×3 conv F → F/2. Weight `[F/2, F, 3, 3]`.
    pub output_conv1: Conv2d,
    /// The last two convs.
    pub output_conv2: OutputConv2,
}

/// The DPT head.
#[derive(Module, Debug)]
pub struct DptHead {
    /// Four 1×1 convs D → c_i. Weights `[c_i, D, 1, 1]`.
    pub projects: Vec<Conv2d>,
    /// The resizes of maps 1, 2 and 4.
    pub resize_layers: ResizeLayers,
    /// Fusion path and output convs.
    pub scratch: Scratch,
    /// Patch side.
    pub patch_size: usize,
}

fn conv(cin: usize, cout: usize, k: usize, stride: usize, bias: bool, device: &Device) -> Conv2d {
    let pad = k / 2;
    Conv2dConfig::new([cin, cout], [k, k])
        .with_stride([stride, stride])
        .with_padding(PaddingConfig2d::Explicit(pad, pad, pad, pad))
        .with_bias(bias)
        .init(device)
}

impl DptHeadConfig {
    /// Builds the head.
    pub fn init(&self, device: &Device) -> DptHead {
        let f = self.features;
        let c = self.out_channels;
        let fusion = || FeatureFusionBlock {
            out_conv: conv(f, f, 1, 1, true, device),
            res_conf_unit1: ResidualConvUnit {
                conv1: conv(f, f, 3, 1, true, device),
                conv2: conv(f, f, 3, 1, true, device),
            },
            res_conf_unit2: ResidualConvUnit {
                conv1: conv(f, f, 3, 1, true, device),
                conv2: conv(f, f, 3, 1, true, device),
            },
        };
        DptHead {
            projects: c.iter().map(|&ci| conv(self.in_channels, ci, 1, 1, true, device)).collect(),
            resize_layers: ResizeLayers {
                up4: ConvTranspose2dConfig::new([c[0], c[0]], [4, 4]).with_stride([4, 4]).init(device),
                up2: ConvTranspose2dConfig::new([c[1], c[1]], [2, 2]).with_stride([2, 2]).init(device),
                down2: conv(c[3], c[3], 3, 2, true, device),
            },
            scratch: Scratch {
                layer1_rn: conv(c[0], f, 3, 1, false, device),
                layer2_rn: conv(c[1], f, 3, 1, false, device),
                layer3_rn: conv(c[2], f, 3, 1, false, device),
                layer4_rn: conv(c[3], f, 3, 1, false, device),
                refinenet1: fusion(),
                refinenet2: fusion(),
                refinenet3: fusion(),
                refinenet4: fusion(),
                output_conv1: conv(f, f / 2, 3, 1, true, device),
                output_conv2: OutputConv2 {
                    conv3x3: conv(f / 2, self.head_features, 3, 1, true, device),
                    conv1x1: conv(self.head_features, 1, 1, 1, true, device),
                },
            },
            patch_size: self.patch_size,
        }
    }
}

fn hw(x: &Tensor<4>) -> (usize, usize) {
    let [_, _, h, w] = x.dims();
    (h, w)
}

impl DptHead {
    /// Four token maps `[B, gh·gw, D]` on the (gh, gw) patch grid `-> [B, 1, p·gh, p·gw]`, relative inverse
    /// depth after the head's final ReLU.
    pub fn forward(&self, layers: &[Tensor<3>], grid: (usize, usize)) -> Tensor<4> {
        assert_eq!(layers.len(), 4, "the DPT head takes 4 token maps, got {}", layers.len());
        let (gh, gw) = grid;
        let maps: Vec<Tensor<4>> = layers
            .iter()
            .zip(&self.projects)
            .enumerate()
            .map(|(i, (tokens, project))| {
                let [b, n, d] = tokens.dims();
                assert_eq!(n, gh * gw, "token map {i} has {n} tokens for a {gh}×{gw} grid");
                // [B, N, D] -> [B, D, gh, gw]
                let x = project.convolve(tokens.clone().swap_dims(1, 2).reshape([b, d, gh, gw]));
                match i {
                    0 => self.resize_layers.up4.forward(x),
                    1 => self.resize_layers.up2.forward(x),
                    2 => x,
                    _ => self.resize_layers.down2.convolve(x),
                }
            })
            .collect();
        let s = &self.scratch;
        let [l1, l2, l3, l4]: [Tensor<4>; 4] = maps.try_into().expect("four maps");
        let l1 = s.layer1_rn.convolve(l1);
        let l2 = s.layer2_rn.convolve(l2);
        let l3 = s.layer3_rn.convolve(l3);
        let l4 = s.layer4_rn.convolve(l4);
        let path4 = s.refinenet4.forward(l4, None, Some(hw(&l3)));
        let path3 = s.refinenet3.forward(path4, Some(l3), Some(hw(&l2)));
        let path2 = s.refinenet2.forward(path3, Some(l2), Some(hw(&l1)));
        let path1 = s.refinenet1.forward(path2, Some(l1), None);
        let out = s.output_conv1.convolve(path1);
        let out = bilinear_resize(out, self.patch_size * gh, self.patch_size * gw, true);
        relu(s.output_conv2.conv1x1.convolve(relu(s.output_conv2.conv3x3.convolve(out))))
    }
}
