//! The trainer's error types: [`TrainerError`], whose messages name the file and the field, and the
//! [`FieldError`] of a config value (without its file, which the loader adds).

use std::path::{Path, PathBuf};

/// Everything that can stop a training run or a trainer command.
#[derive(Debug, thiserror::Error)]
pub enum TrainerError {
    /// A config value is out of range or inconsistent.
    #[error("{file}: `{field}` {message}")]
    InvalidField { file: String, field: String, message: String },
    /// A config file is not valid TOML or has unknown/mistyped keys.
    #[error("{file}: {source}")]
    ConfigSyntax { file: String, source: toml::de::Error },
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    /// A checkpoint is missing, incomplete or does not fit the model.
    #[error("checkpoint {}: {message}", path.display())]
    Checkpoint { path: PathBuf, message: String },
    /// `--config NAME` names no file.
    #[error("config {}: no such file (also looked for {} and {})", arg.display(), in_configs.display(), with_ext.display())]
    ConfigNotFound { arg: PathBuf, in_configs: PathBuf, with_ext: PathBuf },
    /// The data crate could not provide a sample or a batch.
    #[error("data: {0}")]
    Data(#[from] data::DataError),
    /// A batch the network cannot train or validate on.
    #[error("data: {0}")]
    Batch(#[from] BatchError),
    /// The data of a run do not fit its recipe (the message says how).
    #[error("data: {0}")]
    DataMismatch(String),
    /// The network could not be built from the recipe.
    #[error(transparent)]
    Model(#[from] model::ModelError),
    /// The frozen DFM's weights could not be loaded.
    #[error(transparent)]
    Dfm(#[from] model::dfm::DfmError),
    /// Exported weights (`run.init_from`) that do not fit the network.
    #[error(transparent)]
    Weights(#[from] runtime::WeightsError),
    /// Evaluation (metrics, atomic writes of the evaluation crate) failed.
    #[error(transparent)]
    Eval(#[from] eval::EvalError),
    /// The backend of `--backend` or `run.backend` cannot be used.
    #[error("{0}")]
    Backend(#[from] runtime::BackendError),
    /// burn-train's multi-device step failed.
    #[error("multi-device step: {0}")]
    MultiDevice(String),
    /// The TensorBoard log could not be written (or read back).
    #[error(transparent)]
    Tensorboard(#[from] crate::tensorboard::TensorboardError),
    /// A JSON file of the trainer could not be written or read.
    #[error("{}: {source}", path.display())]
    Json { path: PathBuf, source: serde_json::Error },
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

/// A config value that failed validation: the dotted field name and what is wrong with it.
#[derive(Clone, Debug, PartialEq)]
pub struct FieldError {
    /// Dotted path of the field, e.g. `optim.lr`.
    pub field: String,
    /// What is wrong, phrased to follow the field name.
    pub message: String,
}

impl FieldError {
    /// A new error for `field`.
    pub fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self { field: field.into(), message: message.into() }
    }

    /// Attaches the config file's name.
    pub fn in_file(self, file: &str) -> TrainerError {
        TrainerError::InvalidField { file: file.into(), field: self.field, message: self.message }
    }
}

/// Why a batch cannot be used at all: it stops the run.
#[derive(Debug, thiserror::Error)]
pub enum BatchError {
    /// The batch violates the network's input contract (shapes, depth range, prior).
    #[error("the network refused batch {batch}: {source}")]
    Refused { batch: String, source: model::ModelError },
    /// A training or validation batch without ground-truth depth and masks for the four stages.
    #[error("batch {batch} has no ground-truth depth")]
    NoGroundTruth { batch: String },
}
