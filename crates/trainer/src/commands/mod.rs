//! The `trainer` subcommands (training itself is the default mode, in `main.rs`).

pub mod inspect;
pub mod synth;
