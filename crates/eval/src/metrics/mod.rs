//! The paper's numbers: depth-map metrics (Tables III, V, VI) and point-cloud metrics (Tables I, II, IV–VII).

pub mod cloud;
pub mod depth;
