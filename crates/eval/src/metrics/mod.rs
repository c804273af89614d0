//! The paper's numbers: depth-map metrics (Tables III, V, VI) and point-cloud metrics (Tables I, II, IV–VII).

pub mod cloud;
// The depth-map metrics, moved to the `common` crate (the trainer's validation uses them too); re-exported so that
// `eval::metrics::depth` keeps working.
pub use common::depth_metrics as depth;
