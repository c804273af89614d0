//! The `trainer` subcommands (training itself is the default mode, in `main.rs`).

pub mod export;
pub mod inspect;
pub mod synth;
pub mod train;

/// A command-line value that is not one of the names a flag accepts (clap prints it with the flag).
#[derive(Debug, thiserror::Error)]
#[error("unknown {what} {got:?}: use {expected}")]
pub struct UnknownName {
    /// What the flag names, e.g. `layout`.
    pub what: &'static str,
    /// The value given.
    pub got: String,
    /// The accepted names, as a phrase.
    pub expected: &'static str,
}
