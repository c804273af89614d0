//! What the network takes and returns. The losses, MDR, the CLI and TensorBoard all read these structs.
//! Shapes use B batch, V views (reference first), D_l hypotheses, G_l groups, C_l channels, H_l × W_l the
//! stage-l resolution (l = 1..4 at 1/8, 1/4, 1/2, 1 of H × W).

use burn::tensor::Tensor;

/// One batch for the cascade forward pass (DESIGN.md "Model").
#[derive(Clone, Debug)]
pub struct CascadeInput {
    /// `[B, V, 3, H, W]`, ImageNet-normalised RGB; H and W multiples of 64.
    pub images: Tensor<5>,
    /// `[B, V, 3, 3]`, intrinsics at the input resolution H × W.
    pub intrinsics: Tensor<4>,
    /// `[B, V, 4, 4]`, world → camera.
    pub extrinsics: Tensor<4>,
    /// `[B]`, nearest plausible depth.
    pub depth_min: Tensor<1>,
    /// `[B]`, farthest plausible depth.
    pub depth_max: Tensor<1>,
    /// `[B, 1, H/8, W/8]`, a precomputed monocular prior in depth units (spec §2, `precomputed` source);
    /// `None` makes the network run its own DFM on the reference image.
    pub mono_prior: Option<Tensor<4>>,
}

/// Everything MDR produced at one stage: all K intermediate iterates (paper §III-B).
#[derive(Clone, Debug)]
pub struct MdrTrace {
    /// K × `[B, H_l, W_l]`: D_k^mvs for k = 1..K.
    pub mvs: Vec<Tensor<3>>,
    /// K × `[B, H_l, W_l]`: D_k^mono for k = 1..K.
    pub mono: Vec<Tensor<3>>,
    /// K × `[B, H_l, W_l]`: C_k for k = 1..K.
    pub confidence: Vec<Tensor<3>>,
    /// `[B, H_l, W_l]`: D_0^mono, the incoming prior after the global least-squares scale–shift.
    pub mono_initial: Tensor<3>,
}

/// The outputs of one cascade stage.
#[derive(Clone, Debug)]
pub struct StageOutput {
    /// `[B, D_l, H_l, W_l]`, depth hypotheses (ascending depth along D).
    pub hypotheses: Tensor<4>,
    /// `[B, G_l, D_l, H_l, W_l]`, CV_raw: the visibility-weighted group-wise correlation.
    pub cost_volume_raw: Tensor<5>,
    /// `[B, C, D_l, H_l, W_l]`, CV_reg: the regulariser trunk's output before its probability head.
    pub cost_volume_reg: Tensor<5>,
    /// `[B, D_l, H_l, W_l]`, pre-softmax scores (from Cost-Crafter at stage 1 when it is on).
    pub logits: Tensor<4>,
    /// `[B, D_l, H_l, W_l]`, PV = softmax_D(logits).
    pub probability_volume: Tensor<4>,
    /// `[B, H_l, W_l]`, D_0^mvs: the read-out of PV (argmax by default).
    pub depth_readout: Tensor<3>,
    /// `[B, H_l, W_l]`, C_0 = max_D PV.
    pub confidence_readout: Tensor<3>,
    /// MDR's iterates, when MDR is on.
    pub mdr: Option<MdrTrace>,
    /// `[B, H_l, W_l]`, the stage's final D_mvs (D_K^mvs with MDR, the read-out without).
    pub depth: Tensor<3>,
    /// `[B, H_l, W_l]`, the stage's final confidence (C_K with MDR, C_0 without).
    pub confidence: Tensor<3>,
    /// `[B, H_l, W_l]`, the monocular depth handed on (D_K^mono with MDR), when a prior exists.
    pub mono: Option<Tensor<3>>,
}

/// The whole cascade's outputs.
#[derive(Clone, Debug)]
pub struct CascadeOutput {
    /// The four stages, coarse to fine.
    pub stages: Vec<StageOutput>,
    /// `[B, H, W]`, the final depth (stage 4's D_K^mvs).
    pub depth: Tensor<3>,
    /// `[B, H, W]`, the final confidence (spec §4: mean of the stages' final confidences, upsampled).
    pub confidence: Tensor<3>,
    /// `[B, H/8, W/8]`, D_mono as it entered stage 1 (after the MAD filter and range mapping).
    pub mono_prior: Option<Tensor<3>>,
}
