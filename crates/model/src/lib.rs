//! The M2Depth network (paper §III; DESIGN.md), as burn modules.
//! Device-agnostic: every tensor carries its runtime `Device`, and no module names a backend or chooses a kernel.
//! The operations that have CPU host kernels (convolutions, resizes, attention, GELU/SiLU, the cost volume, the
//! ConvGRU gates) go through their one entry in the `kernels` crate, which decides (DESIGN.md "Conventions").
#![warn(missing_docs)]

pub mod cameras;
pub mod cascade;
pub mod config;
pub mod cost_crafter;
pub mod cost_volume;
pub mod dfm;
pub mod error;
pub mod features;
pub mod layers;
pub mod mdr;
pub mod names;
pub mod outputs;
pub mod recompute;
#[cfg(test)]
pub(crate) mod test_support;

pub use cascade::M2Depth;
pub use config::M2DepthConfig;
pub use error::ModelError;
pub use outputs::{CascadeInput, CascadeOutput, MdrTrace, StageOutput};
