//! The depth foundation model: Depth Anything V2-Small (paper §III, App. A-1) and the monocular prior it yields
//! (paper §III, App. A-2).
//!
//! `vit` (DINOv2 encoder) and `dpt` (DPT head) make `depth_anything::DepthAnything`; `weights` loads the
//! official and Hugging Face checkpoints; `preprocess` holds the official `infer_image` path and the M2Depth
//! resize; `prior` turns the DFM output (or a precomputed depth map) into D_mono at 1/8.

use burn::tensor::Tensor;

pub mod depth_anything;
pub mod dpt;
pub mod error;
pub mod pos_embed;
pub mod preprocess;
pub mod prior;
pub mod vit;
pub mod weights;

pub use depth_anything::{DepthAnything, DepthAnythingConfig, FrozenDepthAnything};
pub use error::DfmError;
pub use prior::{MonoPriorConfig, PriorRange, PriorSource};
pub use weights::{LoadReport, WeightsLayout, load_weights};

/// The DINOv2 tokens the MVS network reuses (F_DINO, paper App. A-1).
#[derive(Clone, Debug)]
pub struct DinoTokens {
    /// Four × `[B, gh·gw, C]`: outputs of blocks 2, 5, 8, 11, each through the final norm, cls token dropped.
    pub layers: Vec<Tensor<3>>,
    /// The patch grid (gh, gw) = (h/14, w/14) of the input.
    pub grid: (usize, usize),
}

/// The CPU devices the DFM's unit tests run on.
#[cfg(test)]
pub(crate) fn test_devices() -> Vec<burn::tensor::Device> {
    crate::test_support::devices()
}
