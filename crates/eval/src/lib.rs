//! Inference, fusion and evaluation, and the `m2depth` command.

pub mod atomic;
pub mod colormap;
pub mod error;
pub mod fusion;
pub mod infer;
pub mod kdtree;
pub mod mat;
pub mod metrics;
pub mod ply;
pub mod predictions;
pub mod progress;
pub mod report;

pub use error::EvalError;
