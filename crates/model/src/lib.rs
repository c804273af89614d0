//! The M2Depth network (paper §III; spec `ARCHITECTURE.md`), as burn modules.
//! Device-agnostic: every tensor carries its runtime `Device`; nothing here names a backend.

pub mod dfm;
pub mod ops;
pub mod outputs;

pub use outputs::{CascadeInput, CascadeOutput, MdrTrace, StageOutput};
