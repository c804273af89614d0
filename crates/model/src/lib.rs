//! The M2Depth network (paper §III; spec `ARCHITECTURE.md`), as burn modules.
//! Device-agnostic: every tensor carries its runtime `Device`; nothing here names a backend.

pub mod cost_crafter;
pub mod dfm;
pub mod mdr;
pub mod ops;
pub mod outputs;
#[cfg(test)]
pub(crate) mod test_support;

pub use outputs::{CascadeInput, CascadeOutput, MdrTrace, StageOutput};
