//! Inference, fusion and evaluation, and the `m2depth` command.

pub mod error;
pub mod fusion;
pub mod infer;
pub mod kdtree;
pub mod mat;
pub mod metrics;
pub mod ply;
pub mod predictions;
pub mod report;

pub use error::EvalError;

// Moved to the `common` crate (shared with the trainer and the data crate); re-exported so that
// `eval::atomic`, `eval::colormap` and `eval::progress` keep working.
pub use common::{atomic, colormap, progress};
