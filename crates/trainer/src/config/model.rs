//! `[model]`: the network switches a recipe sets (Cost-Crafter form, MDR, K, prior source), mapped onto
//! `model::M2DepthConfig`.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::error::FieldError;

/// Cost-Crafter variants of the paper's Table V (paper §III-A).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CostCrafterMode {
    /// MV and BM (rows D, F–H).
    #[default]
    Full,
    /// Monocular volume fusion only (row B).
    MonoVolume,
    /// Bin-mask attention only (row C).
    BinAttention,
    /// Neither: the regulariser's own head gives PV (rows A, E).
    Off,
}

/// Where D_mono comes from (paper §III).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PriorSource {
    /// The frozen DAv2-Small on the reference image.
    #[default]
    Dfm,
    /// Prior maps stored with the dataset (`mono_prior` of the sample).
    Precomputed,
}

/// `[model]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    /// Cost-Crafter form: `full`, `mono_volume`, `bin_attention` or `off`.
    pub cost_crafter: CostCrafterMode,
    /// Mutual Depth Refinement at every stage.
    pub mdr: bool,
    /// K per stage in training (paper: [12, 8, 5, 3]; Table VII sweeps it).
    pub mdr_iterations: [usize; 4],
    /// K per stage in forward passes without autodiff (validation, inference); absent = `mdr_iterations`.
    pub mdr_test_iterations: Option<[usize; 4]>,
    /// `dfm` or `precomputed`.
    pub mono_prior: PriorSource,
    /// Side-view attention of the DINOv2 reference tokens into the 1/8 features (supplementary §A).
    pub side_view_attention: bool,
    /// DAv2-Small weights (official `.pth` or Hugging Face `.safetensors`); absent = random (tests only).
    pub dfm_weights: Option<PathBuf>,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            cost_crafter: CostCrafterMode::Full,
            mdr: true,
            mdr_iterations: [12, 8, 5, 3],
            mdr_test_iterations: None,
            mono_prior: PriorSource::Dfm,
            side_view_attention: true,
            dfm_weights: None,
        }
    }
}

impl ModelConfig {
    /// Checks K and the weights path.
    pub fn validate(&self) -> Result<(), FieldError> {
        if self.mdr && self.mdr_iterations.contains(&0) {
            return Err(FieldError::new(
                "model.mdr_iterations",
                format!("must be ≥ 1 at every stage while MDR is on, got {:?}", self.mdr_iterations),
            ));
        }
        if self.mdr && self.mdr_test_iterations.is_some_and(|k| k.contains(&0)) {
            return Err(FieldError::new(
                "model.mdr_test_iterations",
                format!("must be ≥ 1 at every stage, got {:?}", self.mdr_test_iterations),
            ));
        }
        if let Some(p) = &self.dfm_weights
            && !p.is_file()
        {
            return Err(FieldError::new("model.dfm_weights", format!("{} does not exist", p.display())));
        }
        Ok(())
    }
}
