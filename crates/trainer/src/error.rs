//! The trainer's error type: messages name the file and the field.

use std::path::{Path, PathBuf};

/// Everything that can stop a training run or a trainer command.
#[derive(Debug, thiserror::Error)]
pub enum TrainerError {
    /// A config value is out of range or inconsistent.
    #[error("{file}: `{field}` {message}")]
    InvalidField { file: String, field: String, message: String },
    /// A config file is not valid TOML or has unknown/mistyped keys.
    #[error("{file}: {message}")]
    ConfigSyntax { file: String, message: String },
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    /// A checkpoint is missing, incomplete or does not fit the model.
    #[error("checkpoint {}: {message}", path.display())]
    Checkpoint { path: PathBuf, message: String },
    /// The data crate could not provide a sample.
    #[error("data: {0}")]
    Data(String),
    /// Too many batches in a row gave a NaN/inf loss or gradient.
    #[error(
        "training aborted at step {step}: {count} non-finite losses or gradients (limit `checkpoint.max_nonfinite` = {limit})"
    )]
    NonFinite { step: u64, count: usize, limit: usize },
    /// Another trainer holds the run directory's lock.
    #[error(
        "{}: the run directory is in use by another trainer (PID {pid} on {host}); one trainer per run directory: \
         wait for it or stop it (if no such trainer runs, delete the lock file)",
        path.display()
    )]
    Locked { path: PathBuf, pid: u32, host: String },
    /// A training sample failed to load (`data.on_bad_sample = "stop"`), or too many did (`"skip"`).
    #[error("{0}")]
    BadSample(String),
    /// Anything else that is invalid (the message says what).
    #[error("{0}")]
    Invalid(String),
}

impl TrainerError {
    /// An I/O error on `path`.
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io { path: path.to_path_buf(), source }
    }

    /// A checkpoint error on `path`.
    pub fn checkpoint(path: &Path, message: impl Into<String>) -> Self {
        Self::Checkpoint { path: path.to_path_buf(), message: message.into() }
    }
}
