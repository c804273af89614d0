//! The M2Depth network (paper §III; DESIGN.md), as burn modules.
//! Device-agnostic: every tensor carries its runtime `Device`, and the modules never name a backend. Two files of
//! [`ops`] do, for the CPU host kernels: `ops/host_conv.rs` implements its ops for `Flex` and `Autodiff<Flex>`
//! (burn's `#[backend_extension]` is written against concrete backend types), and `ops/mod.rs` compares a
//! tensor's device with `Device::flex()` / `Device::ndarray()` to pick a host kernel (DESIGN.md "Conventions").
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
pub mod ops;
pub mod outputs;
pub mod profile;
pub mod recompute;
#[macro_use]
pub mod settings;
#[cfg(test)]
pub(crate) mod test_support;

pub use cascade::M2Depth;
pub use config::M2DepthConfig;
pub use error::ModelError;
pub use outputs::{CascadeInput, CascadeOutput, MdrTrace, StageOutput};
