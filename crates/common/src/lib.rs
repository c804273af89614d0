//! What `trainer`, `eval` (the `m2depth` command) and `data` share that needs no burn: output files that are
//! complete or absent ([`atomic`]), the host allocator set for tensor work ([`allocator`]), the paper's depth-map
//! metrics ([`depth_metrics`]), the Turbo colour map of depth pictures ([`colormap`]) and the progress bars of
//! per-view loops ([`progress`]); and, for the tests of every
//! crate, the one rule for a test whose tool is missing: skip, or fail under `M2DEPTH_REQUIRE_TOOLS=1` ([`test_tools`]).
//!
//! And the one way every configuration type of the workspace is declared ([`settings!`], module [`settings`]).
//!
//! A leaf crate: it depends on no crate of the workspace, so neither binary crate needs the other for these.
#![warn(missing_docs)]

pub mod allocator;
pub mod atomic;
pub mod colormap;
pub mod depth_metrics;
pub mod progress;
pub mod settings;
pub mod test_tools;
