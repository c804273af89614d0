//! What the network takes and returns. The losses, MDR, the CLI and TensorBoard all read these structs.
//! Shapes use B batch, V views (reference first), D_l hypotheses, G_l groups, C_l channels, H_l × W_l the
//! stage-l resolution (l = 1..4 at 1/8, 1/4, 1/2, 1 of H × W).

use burn::tensor::{Device, Tensor};
use kernels::readback::{Readback, read_f32_together};

use crate::error::ModelError;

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
    /// `[B, 1, H/8, W/8]` or `[B, 1, H, W]`, a precomputed monocular prior in depth units (§III's D_mono given
    /// instead of the DFM's: the `precomputed` source, ours); at H × W, stage l reads it at its pixels (every
    /// 2^(3−l)-th input pixel, the data loader's sampling). `None` makes the network run its own DFM on the
    /// reference image.
    pub mono_prior: Option<Tensor<4>>,
}

impl CascadeInput {
    /// The same input on `device` (e.g. a batch made on the CPU for a GPU model).
    pub fn to_device(self, device: &Device) -> Self {
        Self {
            images: self.images.to_device(device),
            intrinsics: self.intrinsics.to_device(device),
            extrinsics: self.extrinsics.to_device(device),
            depth_min: self.depth_min.to_device(device),
            depth_max: self.depth_max.to_device(device),
            mono_prior: self.mono_prior.map(|p| p.to_device(device)),
        }
    }

    /// Checks the batch against the network's input contract (DESIGN.md "Model"): shapes, V ≥ 2, H and W
    /// multiples of 64, 0 < dmin < dmax. Cameras are checked when they are read
    /// ([`crate::cameras::BatchCameras::from_tensors`]).
    pub fn validate(&self) -> Result<(), ModelError> {
        let [b, v, c, h, w] = self.images.dims();
        if c != 3 {
            return Err(ModelError::Shape {
                field: "CascadeInput.images",
                got: self.images.dims().to_vec(),
                expected: "[B, V, 3, H, W]".into(),
            });
        }
        if v < 2 {
            return Err(ModelError::TooFewViews(v));
        }
        if h == 0 || w == 0 || h % 64 != 0 || w % 64 != 0 {
            return Err(ModelError::InputSize { height: h, width: w });
        }
        let shape = |field, got: &[usize], expected: &[usize]| {
            if got == expected {
                Ok(())
            } else {
                Err(ModelError::Shape { field, got: got.to_vec(), expected: format!("{expected:?}") })
            }
        };
        shape("CascadeInput.intrinsics", &self.intrinsics.dims(), &[b, v, 3, 3])?;
        shape("CascadeInput.extrinsics", &self.extrinsics.dims(), &[b, v, 4, 4])?;
        shape("CascadeInput.depth_min", &self.depth_min.dims(), &[b])?;
        shape("CascadeInput.depth_max", &self.depth_max.dims(), &[b])?;
        if let Some(prior) = &self.mono_prior {
            let (eighth, full) = ([b, 1, h / 8, w / 8], [b, 1, h, w]);
            if prior.dims() != eighth && prior.dims() != full {
                return Err(ModelError::Shape {
                    field: "CascadeInput.mono_prior",
                    got: prior.dims().to_vec(),
                    expected: format!("{eighth:?} or {full:?}"),
                });
            }
        }
        let [lo, hi] = read_f32_together([self.depth_min.clone(), self.depth_max.clone()], Readback::DepthRange);
        for (i, (min, max)) in lo.into_iter().zip(hi).enumerate() {
            if !(min.is_finite() && max.is_finite() && min > 0.0 && min < max) {
                return Err(ModelError::DepthRange { batch: i, min, max });
            }
        }
        Ok(())
    }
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
    /// `[B, H, W]`, the final confidence (our choice, DESIGN.md "Choices": mean of the stages' final
    /// confidences, upsampled).
    pub confidence: Tensor<3>,
    /// `[B, H/8, W/8]`, D_mono as it entered stage 1 (after the MAD filter and range mapping).
    pub mono_prior: Option<Tensor<3>>,
}
