//! From logits to a depth map (paper §III): PV = softmax_D(logits); D_mvs = the hypothesis of highest probability
//! (the paper, training and test), or the MVSFormer++ temperature expectation Σ softmax(t·logits)·d as an
//! option; the initial confidence C_0 = max_D PV.

use burn::tensor::Tensor;
use burn::tensor::activation::softmax;

/// How D_mvs is read from the probability volume.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DepthReadout {
    /// The hypothesis of highest probability (no gradient to the logits).
    #[serde(alias = "Argmax")]
    Argmax,
    /// Σ_d softmax(t·logits)_d·d with the stage's temperature t (MVSFormer++, t = [5, 5, 5, 1]).
    #[serde(alias = "Expectation")]
    Expectation,
}

/// What a stage reads from its logits.
#[derive(Clone, Debug)]
pub struct Readout {
    /// `[B, D, H, W]`: PV = softmax_D(logits).
    pub probability_volume: Tensor<4>,
    /// `[B, H, W]`: D_0^mvs.
    pub depth: Tensor<3>,
    /// `[B, H, W]`: C_0 = max_D PV.
    pub confidence: Tensor<3>,
}

/// `logits [B, D, H, W]`, `hypotheses [B, D, H, W]` → [`Readout`]; `temperature` is used by `Expectation` only.
pub fn read_out(logits: Tensor<4>, hypotheses: Tensor<4>, mode: DepthReadout, temperature: f64) -> Readout {
    let [b, _, h, w] = logits.dims();
    let probability_volume = softmax(logits.clone(), 1);
    let depth = match mode {
        DepthReadout::Argmax => {
            let index = probability_volume.clone().argmax(1); // [B, 1, H, W]
            hypotheses.gather(1, index)
        }
        DepthReadout::Expectation => {
            let weights = softmax(logits.mul_scalar(temperature), 1);
            weights.mul(hypotheses).sum_dim(1)
        }
    };
    let confidence = probability_volume.clone().max_dim(1).reshape([b, h, w]);
    Readout { probability_volume, depth: depth.reshape([b, h, w]), confidence }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    #[test]
    fn argmax_and_expectation_on_a_hand_example() {
        for device in crate::test_support::devices() {
            // One pixel, D = 3, hypotheses 1, 2, 4; logits favour plane 2.
            let logits = Tensor::<4>::from_data(TensorData::new(vec![0.0f32, 1.0, 2.0], [1, 3, 1, 1]), &device);
            let hyp = Tensor::<4>::from_data(TensorData::new(vec![1.0f32, 2.0, 4.0], [1, 3, 1, 1]), &device);
            let arg = read_out(logits.clone(), hyp.clone(), DepthReadout::Argmax, 1.0);
            assert_eq!(arg.depth.into_scalar::<f32>(), 4.0);
            let z = 1.0 + 1f32.exp() + 2f32.exp();
            assert!((arg.confidence.into_scalar::<f32>() - 2f32.exp() / z).abs() < 1e-6);
            let pv: Vec<f32> = arg.probability_volume.to_data().try_to_vec().unwrap();
            assert!((pv.iter().sum::<f32>() - 1.0).abs() < 1e-6);
            let exp = read_out(logits, hyp, DepthReadout::Expectation, 2.0);
            let z2 = 1.0 + 2f32.exp() + 4f32.exp();
            let expect = (1.0 + 2.0 * 2f32.exp() + 4.0 * 4f32.exp()) / z2;
            assert!((exp.depth.into_scalar::<f32>() - expect).abs() < 1e-5);
        }
    }
}
