//! The `m2depth` subcommands of inference and evaluation (each a thin layer over the `eval` library).

pub mod args;
pub mod eval_cloud;
pub mod eval_depth;
pub mod fuse;
pub mod import_colmap;
pub mod infer;
pub mod mono;
