//! The depth foundation model: Depth Anything V2-Small (spec §1) and the monocular prior it yields (spec §2).

use burn::tensor::Tensor;

/// The DINOv2 tokens the MVS network reuses (F_DINO, spec §3).
#[derive(Clone, Debug)]
pub struct DinoTokens {
    /// Four × `[B, gh·gw, C]`: outputs of blocks 2, 5, 8, 11, each through the final norm, cls token dropped.
    pub layers: Vec<Tensor<3>>,
    /// The patch grid (gh, gw) = (h/14, w/14) of the input.
    pub grid: (usize, usize),
}
