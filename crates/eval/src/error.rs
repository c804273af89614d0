//! The one error type of the `eval` library. Messages name the file and the field at fault.

use std::path::PathBuf;

/// Errors of inference, fusion, metrics and the file formats this crate reads (PLY, MATLAB v5).
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },

    #[error("{path}: PLY header: {reason}")]
    PlyHeader { path: PathBuf, reason: String },

    #[error("{path}: PLY data: {reason}")]
    PlyData { path: PathBuf, reason: String },

    #[error("{path}: MATLAB file header: {reason}")]
    MatHeader { path: PathBuf, reason: String },

    #[error("{path}: MATLAB variable `{name}`: {reason}")]
    MatVariable { path: PathBuf, name: String, reason: String },

    /// A JSON file of this crate could not be parsed or serialized.
    #[error("{path}: {source}")]
    Json { path: PathBuf, source: serde_json::Error },

    /// A JSON file that parses but does not hold what it should (a Tanks and Temples crop file's fields).
    #[error("{path}: {reason}")]
    JsonContent { path: PathBuf, reason: String },

    /// The network configuration beside exported weights is missing or is not an `M2DepthConfig`.
    #[error("{path}: not the network configuration `trainer export` writes beside {weights}: {source}")]
    NetworkConfig { path: PathBuf, weights: PathBuf, source: runtime::export::ConfigReadError },

    /// A dataset file (PFM, cam, pair, image, list) could not be read.
    #[error(transparent)]
    Data(#[from] data::DataError),

    /// The network refused its input or configuration.
    #[error(transparent)]
    Model(#[from] model::ModelError),

    /// The depth foundation model's weights or input.
    #[error(transparent)]
    Dfm(#[from] model::dfm::DfmError),

    /// Exported network weights that do not fit the network.
    #[error(transparent)]
    Weights(#[from] runtime::WeightsError),

    /// A tensor could not be read back to the host.
    #[error("reading {what} back from the device: {error:?}")]
    Readback { what: String, error: burn::tensor::DataError },

    /// Inputs that disagree with each other (sizes, counts, missing views).
    #[error("{what}: {reason}")]
    Invalid { what: String, reason: String },
}

/// The errors of loading and running an exported network, as this crate has always reported them: the same
/// variants, and the command line's flag named where a load option does not apply.
impl From<runtime::NetworkError> for EvalError {
    fn from(e: runtime::NetworkError) -> Self {
        use runtime::NetworkError as N;
        match e {
            N::Config { path, weights, source } => EvalError::NetworkConfig { path, weights, source },
            N::Weights(e) => EvalError::Weights(e),
            N::Model(e) => EvalError::Model(e),
            N::Dfm(e) => EvalError::Dfm(e),
            N::Data(e) => EvalError::Data(e),
            N::NoMdr => {
                EvalError::invalid("--iters", "the checkpoint has no MDR (ablation rows A–D): K does not apply")
            }
            N::NoDfm => EvalError::invalid("--dfm-weights", "the network is configured without a DFM"),
            e @ N::NoDfmForPrior => EvalError::invalid("--mono-prior dfm", e.to_string()),
            N::Readback { what, error } => EvalError::Readback { what, error },
            N::Input { field, reason } => EvalError::invalid(field, reason),
        }
    }
}

impl EvalError {
    /// Wraps an I/O error with the path it happened on.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        EvalError::Io { path: path.into(), source }
    }

    /// An inconsistency between inputs, described by what is wrong and why.
    pub fn invalid(what: impl Into<String>, reason: impl Into<String>) -> Self {
        EvalError::Invalid { what: what.into(), reason: reason.into() }
    }
}
