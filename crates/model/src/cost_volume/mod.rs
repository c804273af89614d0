//! Cascade cost volumes (paper §III; MVSFormer++'s and MonoMVSNet's cascade): depth hypotheses, differentiable
//! warping, group-wise correlation with visibility-weighted aggregation (CV_raw), the regulariser (trunk → CV_reg,
//! head → logits) and the read-out.

pub mod correlation;
pub mod hypotheses;
pub mod readout;
pub mod regularizer;
pub mod warp;

pub use correlation::{VisibilityAggregation, cost_volume, group_correlation, group_correlation_channels_last};
pub use hypotheses::{RangeSchedule, initial_hypotheses, refined_hypotheses};
pub use readout::{DepthReadout, Readout, read_out};
pub use regularizer::{ProbabilityHead, Regularizer, RegularizerConfig, RegularizerTrunk};
pub use warp::{WarpGrid, warp_features, warp_grid};
