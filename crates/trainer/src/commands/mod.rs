//! The `trainer` subcommands (training itself is the default mode, in `main.rs`).

pub mod export;
pub mod inspect;
pub mod names;
pub mod synth;
pub mod train;
