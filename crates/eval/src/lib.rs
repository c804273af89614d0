//! Inference, fusion and evaluation, and the `m2depth` command.

pub mod backend;
