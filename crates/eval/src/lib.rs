//! Inference, fusion and evaluation, and the `m2depth` command. A Rust program that wants depth maps from an
//! exported network needs only `runtime::Network` (the `runtime` crate's front page has the example); this
//! crate adds the test-set loop and its files (`infer`), fusion, and the metrics.
#![warn(missing_docs)]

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
