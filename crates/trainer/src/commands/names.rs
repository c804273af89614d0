//! The error of the flags that take one of a few names (clap value parsers).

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
