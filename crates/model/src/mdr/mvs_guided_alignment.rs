//! MVS-Guided Alignment (MVS-GA, paper §III-B): multi-view geometry updates the monocular depth.
//!
//! x_mvs = [Enc_g(G_mvs), Enc_mvs(D^mvs, C), Enc_mono(D^mono), D^mono] → ConvGRU with h_mono → ΔD^mono = f_θ(h_mono).

use burn::module::Module;
use burn::tensor::{Device, Tensor};

use super::conv_gru::{ConvGru, ConvGruConfig};
use super::encoders::{TwoLayerCnn, depth_encoder, head, volume_encoder};

/// PV_curve[d] = |PV[d+1] − 2·PV[d] + PV[d−1]|, with PV zero-padded at both ends of D (paper eq. 2).
///
/// `[B, D, H, W] -> [B, D, H, W]`.
pub fn curvature_volume(pv: Tensor<4>) -> Tensor<4> {
    let [b, d, h, w] = pv.dims();
    let zero = Tensor::zeros([b, 1, h, w], &pv.device());
    let padded = Tensor::cat(vec![zero.clone(), pv.clone(), zero], 1);
    let next = padded.clone().narrow(1, 2, d);
    let prev = padded.narrow(1, 0, d);
    (next - pv.mul_scalar(2.0) + prev).abs()
}

/// G_mvs = [CV_raw, PV, PV_curve] flattened over D into channels (paper §III-B, eq. 1).
///
/// `cv_raw [B, G, D, H, W]`, `pv [B, D, H, W]` -> `[B, (G + 2)·D, H, W]`.
pub fn geometry_volume(cv_raw: Tensor<5>, pv: Tensor<4>) -> Tensor<4> {
    let [b, g, d, h, w] = cv_raw.dims();
    let curve = curvature_volume(pv.clone());
    Tensor::cat(vec![cv_raw.reshape([b, g * d, h, w]), pv, curve], 1)
}

common::settings! {
/// Configuration of [`MvsGuidedAlignment`].
pub struct MvsGuidedAlignmentConfig {
    /// G: correlation groups of CV_raw.
    pub groups: usize => with_groups,
    /// D: hypotheses of the stage.
    pub hypotheses: usize => with_hypotheses,
    /// Width of the hidden state h_mono and of every encoder's output.
    pub hidden: usize => with_hidden,
}
}

/// The MVS-GA branch.
#[derive(Module, Debug)]
pub struct MvsGuidedAlignment {
    /// Enc_g: G_mvs → features (1×1, 3×3), first weight `[hidden, (G + 2)·D, 1, 1]`.
    pub geometry_encoder: TwoLayerCnn,
    /// Enc_mvs(D^mvs, C): first weight `[hidden, 2, 7, 7]`.
    pub mvs_encoder: TwoLayerCnn,
    /// Enc_mono(D^mono): first weight `[hidden, 1, 7, 7]`.
    pub mono_encoder: TwoLayerCnn,
    /// ConvGRU over x_mvs (3·hidden + 1 channels).
    pub gru: ConvGru,
    /// f_θ: h_mono → ΔD^mono (3×3, ReLU, 3×3).
    pub head: TwoLayerCnn,
}

impl MvsGuidedAlignmentConfig {
    /// Builds the branch on `device`.
    pub fn init(&self, device: &Device) -> MvsGuidedAlignment {
        let h = self.hidden;
        MvsGuidedAlignment {
            geometry_encoder: volume_encoder((self.groups + 2) * self.hypotheses, h, device),
            mvs_encoder: depth_encoder(2, h, device),
            mono_encoder: depth_encoder(1, h, device),
            gru: ConvGruConfig::new(h, 3 * h + 1).init(device),
            head: head(h, h, 1, device),
        }
    }
}

impl MvsGuidedAlignment {
    /// Enc_g(G_mvs), computed once per stage (G_mvs does not change over the iterations).
    ///
    /// `[B, (G + 2)·D, H, W] -> [B, hidden, H, W]`.
    pub fn encode_geometry(&self, geometry: Tensor<4>) -> Tensor<4> {
        self.geometry_encoder.forward(geometry)
    }

    /// The share of the GRU's input gates that comes from Enc_g(G_mvs) (input channels `0..hidden`), with their
    /// bias: the same at every iteration, so computed once per stage.
    ///
    /// `geometry` (Enc_g's output) `[B, hidden, H, W] -> [B, 3·hidden, H, W]`.
    pub fn geometry_gates(&self, geometry: Tensor<4>) -> Tensor<4> {
        let h = self.gru.hidden();
        self.gru.static_input(geometry, 0..h)
    }

    /// One MVS-GA step: the new h_mono and ΔD^mono. The GRU's input is x = [Enc_g(G_mvs), Enc_mvs(D^mvs, C),
    /// Enc_mono(D^mono), D^mono]; the first part arrives as its input-gate share ([`Self::geometry_gates`]).
    ///
    /// `hidden [B, hidden, H, W]`, `geometry_gates [B, 3·hidden, H, W]`, `mvs`, `confidence`, `mono`
    /// `[B, 1, H, W]` (normalised depth) -> (`[B, hidden, H, W]`, `[B, 1, H, W]`).
    pub fn step(
        &self,
        hidden: Tensor<4>,
        geometry_gates: Tensor<4>,
        mvs: Tensor<4>,
        confidence: Tensor<4>,
        mono: Tensor<4>,
    ) -> (Tensor<4>, Tensor<4>) {
        let h = self.gru.hidden();
        let x_dynamic = Tensor::cat(
            vec![
                self.mvs_encoder.forward(Tensor::cat(vec![mvs, confidence], 1)),
                self.mono_encoder.forward(mono.clone()),
                // The raw D^mono bypass keeps detail the encoders would smooth (paper §III-B).
                mono,
            ],
            1,
        );
        let hidden = self.gru.forward_with_static(hidden, x_dynamic, &[h..3 * h + 1], geometry_gates);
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
    fn curvature_is_the_absolute_second_difference_with_zero_ends() {
        for device in devices() {
            // One pixel, D = 5: PV = [0.1, 0.6, 0.2, 0.05, 0.05].
            let pv = Tensor::<4>::from_data(TensorData::new(vec![0.1f32, 0.6, 0.2, 0.05, 0.05], [1, 5, 1, 1]), &device);
            let got = to_vec(&curvature_volume(pv));
            // |0.6 − 0.2 + 0|, |0.2 − 1.2 + 0.1|, |0.05 − 0.4 + 0.6|, |0.05 − 0.1 + 0.2|, |0 − 0.1 + 0.05|.
            let expect = [0.4f32, 0.9, 0.25, 0.15, 0.05];
            for (g, e) in got.iter().zip(expect) {
                assert!((g - e).abs() < 1e-6, "{got:?} vs {expect:?}");
            }
        }
    }

    #[test]
    fn geometry_volume_stacks_cost_probability_and_curvature() {
        let device = Device::flex();
        let cv = Tensor::<5>::ones([2, 3, 4, 2, 2], &device);
        let pv = Tensor::<4>::full([2, 4, 2, 2], 0.25, &device);
        let g = geometry_volume(cv, pv);
        assert_eq!(g.dims(), [2, 20, 2, 2]);
        let v = to_vec(&g);
        // Per image: 12 channels of CV (1), 4 of PV (0.25), then curvature |0.25·(1 − 2 + 1)| = 0 inside, 0.25 at
        // both ends.
        let channel = |b: usize, c: usize| v[(b * 20 + c) * 4];
        assert_eq!(channel(1, 11), 1.0);
        assert_eq!(channel(1, 12), 0.25);
        assert_eq!([channel(1, 16), channel(1, 17), channel(1, 18), channel(1, 19)], [0.25, 0.0, 0.0, 0.25]);
    }
}
