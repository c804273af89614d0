//! Depth Anything V2 (paper §III): the DINOv2 encoder and the DPT head, as the official `DepthAnythingV2`, and
//! the frozen form M2Depth holds it in.

use burn::module::Module;
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

use super::DinoTokens;
use super::dpt::{DptHead, DptHeadConfig};
use super::vit::{DinoVisionTransformer, DinoVisionTransformerConfig};

common::settings! {
/// Depth Anything V2: encoder sizes, head sizes and which blocks feed the head.
pub struct DepthAnythingConfig {
    /// The DINOv2 encoder.
    pub encoder: DinoVisionTransformerConfig = DinoVisionTransformerConfig::new() => with_encoder,
    /// The DPT head (its `in_channels` must equal the encoder's `embed_dim`).
    pub head: DptHeadConfig = DptHeadConfig::new() => with_head,
    /// 0-based blocks whose normed outputs feed the head (official `intermediate_layer_idx['vits']`).
    pub intermediate_layers: [usize; 4] = [2, 5, 8, 11] => with_intermediate_layers,
    /// The pretrained weights (official `.pth` or Hugging Face `.safetensors`) the trainer loads into the DFM when
    /// it builds the network (the network itself reads no files); absent: random weights (tests, quickstart).
    pub weights: Option<std::path::PathBuf> = None => with_weights,
}
}

impl DepthAnythingConfig {
    /// Depth Anything V2-Small (`vits`): ViT-S/14 (384, 12 blocks, 6 heads), DPT features 64,
    /// out_channels [48, 96, 192, 384]; 24,785,089 parameters in 239 tensors.
    pub fn vits() -> Self {
        Self::new()
    }

    /// A configuration with other widths but the same key layout (for tests and small experiments).
    pub fn small(embed_dim: usize, num_heads: usize, features: usize, out_channels: [usize; 4]) -> Self {
        Self::new()
            .with_encoder(DinoVisionTransformerConfig::new().with_embed_dim(embed_dim).with_num_heads(num_heads))
            .with_head(
                DptHeadConfig::new()
                    .with_in_channels(embed_dim)
                    .with_features(features)
                    .with_out_channels(out_channels),
            )
    }

    /// Builds the model (random weights; load real ones with `dfm::weights`).
    pub fn init(&self, device: &Device) -> DepthAnything {
        assert_eq!(
            self.head.in_channels, self.encoder.embed_dim,
            "DepthAnythingConfig: head.in_channels must equal encoder.embed_dim"
        );
        assert_eq!(self.head.patch_size, self.encoder.patch_size, "DepthAnythingConfig: patch sizes differ");
        assert!(
            self.intermediate_layers.iter().all(|&i| i < self.encoder.depth),
            "DepthAnythingConfig: intermediate_layers {:?} exceed depth {}",
            self.intermediate_layers,
            self.encoder.depth
        );
        DepthAnything {
            pretrained: self.encoder.init(device),
            depth_head: self.head.init(device),
            intermediate_layers: self.intermediate_layers.to_vec(),
        }
    }
}

/// Depth Anything V2. Field names follow the official checkpoint (`pretrained.*`, `depth_head.*`).
#[derive(Module, Debug)]
pub struct DepthAnything {
    /// The DINOv2 encoder.
    pub pretrained: DinoVisionTransformer,
    /// The DPT head.
    pub depth_head: DptHead,
    /// Blocks feeding the head.
    pub intermediate_layers: Vec<usize>,
}

impl DepthAnything {
    /// Patch side p (14): inputs must be multiples of it.
    pub fn patch_size(&self) -> usize {
        self.pretrained.patch_size
    }

    /// The encoder tokens the head and the MVS network use (F_DINO).
    /// `[B, 3, h, w]` (ImageNet-normalised RGB, h and w multiples of 14) `-> DinoTokens { 4 × [B, gh·gw, D] }`.
    pub fn forward_tokens(&self, img: Tensor<4>) -> DinoTokens {
        let device = img.device();
        kernels::profile::section("vit_encoder", &device, || {
            self.pretrained.intermediate_layers(img, &self.intermediate_layers)
        })
    }

    /// The DPT head on tokens of `forward_tokens`: `-> [B, 1, 14·gh, 14·gw]` relative inverse depth.
    pub fn depth_from_tokens(&self, tokens: &DinoTokens) -> Tensor<4> {
        let device = tokens.layers[0].device();
        kernels::profile::section("dpt_head", &device, || relu(self.depth_head.forward(&tokens.layers, tokens.grid)))
    }

    /// Relative inverse depth, `[B, 3, h, w] -> [B, 1, h, w]` (the official `forward`, channel kept).
    pub fn forward(&self, img: Tensor<4>) -> Tensor<4> {
        self.depth_from_tokens(&self.forward_tokens(img))
    }

    /// Both the tokens and the depth of one pass, `[B, 3, h, w] -> (DinoTokens, [B, 1, h, w])`.
    pub fn forward_with_tokens(&self, img: Tensor<4>) -> (DinoTokens, Tensor<4>) {
        let tokens = self.forward_tokens(img);
        let depth = self.depth_from_tokens(&tokens);
        (tokens, depth)
    }
}

/// The DFM as M2Depth holds it inside the trainable network (paper App. A-2: frozen while training, so it has no
/// gradients, no optimizer state, and runs in eval mode).
///
/// Built with burn's `Module::freeze` (no parameter requires a gradient, training flags off; a later
/// `train()` on the parent does not undo it), and its outputs are detached, so no gradient can reach these
/// parameters even if a checkpoint round trip reset their flags. Optimizers keep state only for parameters that
/// received gradients, so the DFM gets none. Its weights are saved and loaded with the parent like any field.
#[derive(Module, Debug)]
pub struct FrozenDepthAnything {
    /// The frozen model.
    pub model: DepthAnything,
}

impl FrozenDepthAnything {
    /// Freezes `model`.
    pub fn new(model: DepthAnything) -> Self {
        Self { model: model.freeze() }
    }

    /// Tokens and relative inverse depth, both detached: `[B, 3, h, w] -> (DinoTokens, [B, 1, h, w])`.
    pub fn forward(&self, img: Tensor<4>) -> (DinoTokens, Tensor<4>) {
        let (tokens, depth) = self.model.forward_with_tokens(img.detach());
        let layers = tokens.layers.into_iter().map(Tensor::detach).collect();
        (DinoTokens { layers, grid: tokens.grid }, depth.detach())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::{ModuleVisitor, Param};
    use burn::nn::{Linear, LinearConfig};
    use burn::optim::{AdamConfig, GradientsParams};
    use burn::tensor::Gradients;

    /// A 4-block, 8-wide model: small enough for autodiff tests, same structure.
    fn tiny() -> DepthAnythingConfig {
        DepthAnythingConfig::small(8, 2, 4, [2, 2, 4, 4])
            .with_encoder(DinoVisionTransformerConfig::new().with_embed_dim(8).with_num_heads(2).with_depth(4))
            .with_intermediate_layers([0, 1, 2, 3])
    }

    /// A trainable network that holds the frozen DFM, as M2Depth does.
    #[derive(Module, Debug)]
    struct Holder {
        dfm: FrozenDepthAnything,
        head: Linear,
    }

    /// Counts the float parameters that have a gradient.
    struct GradCount<'a> {
        grads: &'a Gradients,
        with: usize,
        total: usize,
    }

    impl ModuleVisitor for GradCount<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.total += 1;
            if param.val().grad(self.grads).is_some() {
                self.with += 1;
            }
        }
    }

    #[test]
    fn shapes_of_tokens_and_depth() {
        for device in crate::dfm::test_devices() {
            let model = tiny().init(&device);
            let (tokens, depth) = model.forward_with_tokens(Tensor::zeros([2, 3, 42, 28], &device));
            assert_eq!(tokens.grid, (3, 2));
            assert_eq!(tokens.layers.len(), 4);
            assert!(tokens.layers.iter().all(|t| t.dims() == [2, 6, 8]));
            assert_eq!(depth.dims(), [2, 1, 42, 28]);
            assert!(
                depth.to_data().try_to_vec::<f32>().unwrap().iter().all(|v| *v >= 0.0),
                "relative inverse depth ≥ 0"
            );
        }
    }

    #[test]
    fn frozen_dfm_gets_no_gradients_and_no_optimizer_state() {
        for device in crate::dfm::test_devices() {
            let device = device.autodiff();
            let holder = Holder {
                dfm: FrozenDepthAnything::new(tiny().init(&device)),
                head: LinearConfig::new(8, 1).init(&device),
            }
            // The trainer switches the whole network to training: the freeze must survive it.
            .train();
            let img = Tensor::<4>::ones([1, 3, 28, 28], &device).require_grad();
            let (tokens, depth) = holder.dfm.forward(img.clone());
            let loss = holder.head.forward(tokens.layers[3].clone()).sum() + depth.sum();
            let grads = loss.backward();

            let mut count = GradCount { grads: &grads, with: 0, total: 0 };
            holder.dfm.visit(&mut count);
            assert!(count.total > 50, "{} DFM tensors", count.total);
            assert_eq!(count.with, 0, "DFM parameters received gradients");
            assert!(holder.head.weight.val().grad(&grads).is_some(), "the trainable head has a gradient");
            assert!(img.grad(&grads).is_none(), "nothing flows back through the DFM");

            let before: Vec<f32> =
                holder.dfm.model.depth_head.scratch.output_conv1.weight.val().to_data().try_to_vec().unwrap();
            let grads = GradientsParams::from_grads(grads, &holder);
            assert_eq!(grads.len(), 2, "only the head's weight and bias");
            let mut optim = AdamConfig::new().init();
            let holder = optim.step(1e-2, holder, grads);
            // Adam keeps two moments per parameter it updated: the head's two, none for the DFM.
            assert_eq!(optim.to_record().len(), 4);
            let after: Vec<f32> =
                holder.dfm.model.depth_head.scratch.output_conv1.weight.val().to_data().try_to_vec().unwrap();
            assert_eq!(before, after);
        }
    }
}
