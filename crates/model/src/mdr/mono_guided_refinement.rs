//! Mono-Guided Refinement (Mono-GR, paper §III-B): the scale-aligned monocular structure updates the
//! MVS depth.
//!
//! x_mono = [Enc_mono(D^mono), Enc_cross(D^mono, D^mvs, C), F_FPN^l, Enc_mvs(D^mvs)] → ConvGRU with h_mvs →
//! ΔD^mvs = f_φ(h_mvs).

use burn::module::Module;
use burn::tensor::{Device, Tensor};

use super::conv_gru::{ConvGru, ConvGruConfig};
use super::encoders::{TwoLayerCnn, depth_encoder, head};

/// The inputs of Enc_cross: the confidence-gated discrepancy (1 − C)·(D^mono − D^mvs) with the raw maps.
///
/// `mono`, `mvs`, `confidence [B, 1, H, W]` -> `[B, 4, H, W]` = [(1 − C)(D^mono − D^mvs), D^mono, D^mvs, C].
pub fn cross_modal_inputs(mono: Tensor<4>, mvs: Tensor<4>, confidence: Tensor<4>) -> Tensor<4> {
    let gated = (mono.clone() - mvs.clone()) * (confidence.ones_like() - confidence.clone());
    Tensor::cat(vec![gated, mono, mvs, confidence], 1)
}

common::settings! {
/// Configuration of [`MonoGuidedRefinement`].
pub struct MonoGuidedRefinementConfig {
    /// C_l: channels of the stage's reference FPN feature.
    pub feature_channels: usize => with_feature_channels,
    /// Width of the hidden state h_mvs and of every encoder's output.
    pub hidden: usize => with_hidden,
}
}

/// The Mono-GR branch.
#[derive(Module, Debug)]
pub struct MonoGuidedRefinement {
    /// Enc_mono(D^mono): first weight `[hidden, 1, 7, 7]`.
    pub mono_encoder: TwoLayerCnn,
    /// Enc_cross: first weight `[hidden, 4, 7, 7]`.
    pub cross_encoder: TwoLayerCnn,
    /// Enc_mvs(D^mvs): first weight `[hidden, 1, 7, 7]`.
    pub mvs_encoder: TwoLayerCnn,
    /// ConvGRU over x_mono (3·hidden + C_l channels).
    pub gru: ConvGru,
    /// f_φ: h_mvs → ΔD^mvs (3×3, ReLU, 3×3).
    pub head: TwoLayerCnn,
    /// C_l.
    #[module(skip)]
    feature_channels: usize,
}

impl MonoGuidedRefinementConfig {
    /// Builds the branch on `device`.
    pub fn init(&self, device: &Device) -> MonoGuidedRefinement {
        let h = self.hidden;
        MonoGuidedRefinement {
            mono_encoder: depth_encoder(1, h, device),
            cross_encoder: depth_encoder(4, h, device),
            mvs_encoder: depth_encoder(1, h, device),
            gru: ConvGruConfig::new(h, 3 * h + self.feature_channels).init(device),
            head: head(h, h, 1, device),
            feature_channels: self.feature_channels,
        }
    }
}

impl MonoGuidedRefinement {
    /// The share of the GRU's input gates that comes from F_FPN^l (input channels `2·hidden..2·hidden + C_l`),
    /// with their bias: the same at every iteration, so computed once per stage.
    ///
    /// `features [B, C_l, H, W] -> [B, 3·hidden, H, W]`.
    pub fn feature_gates(&self, features: Tensor<4>) -> Tensor<4> {
        let h = self.gru.hidden();
        self.gru.static_input(features, 2 * h..2 * h + self.feature_channels)
    }

    /// One Mono-GR step: the new h_mvs and ΔD^mvs (before anchoring).
    ///
    /// The GRU's input is x = [Enc_mono, Enc_cross, F_FPN^l, Enc_mvs]; F_FPN^l is the same at every iteration and
    /// arrives as its input-gate share ([`Self::feature_gates`]).
    ///
    /// `hidden [B, hidden, H, W]`, `mono`, `mvs`, `confidence [B, 1, H, W]` (normalised depth),
    /// `feature_gates [B, 3·hidden, H, W]` -> (`[B, hidden, H, W]`, `[B, 1, H, W]`).
    pub fn step(
        &self,
        hidden: Tensor<4>,
        mono: Tensor<4>,
        mvs: Tensor<4>,
        confidence: Tensor<4>,
        feature_gates: Tensor<4>,
    ) -> (Tensor<4>, Tensor<4>) {
        let h = self.gru.hidden();
        let x_dynamic = Tensor::cat(
            vec![
                self.mono_encoder.forward(mono.clone()),
                self.cross_encoder.forward(cross_modal_inputs(mono, mvs.clone(), confidence)),
                self.mvs_encoder.forward(mvs),
            ],
            1,
        );
        let c = self.feature_channels;
        let hidden = self.gru.forward_with_static(hidden, x_dynamic, &[0..2 * h, 2 * h + c..3 * h + c], feature_gates);
        let delta = self.head.forward(hidden.clone());
        (hidden, delta)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::{devices, to_vec};
    use burn::tensor::TensorData;

    #[test]
    fn discrepancy_is_gated_by_the_confidence() {
        for device in devices() {
            let t = |v: Vec<f32>| Tensor::<4>::from_data(TensorData::new(v, [1, 1, 1, 3]), &device);
            let x = cross_modal_inputs(t(vec![0.5, 0.5, 0.9]), t(vec![0.3, 0.3, 0.1]), t(vec![0.0, 1.0, 0.75]));
            assert_eq!(x.dims(), [1, 4, 1, 3]);
            let v = to_vec(&x);
            // (1 − C)(mono − mvs): full where MVS is unsure, none where it is sure.
            for (g, e) in v[..3].iter().zip([0.2f32, 0.0, 0.2]) {
                assert!((g - e).abs() < 1e-6, "{v:?}");
            }
            assert_eq!(&v[3..], &[0.5, 0.5, 0.9, 0.3, 0.3, 0.1, 0.0, 1.0, 0.75]);
        }
    }
}
