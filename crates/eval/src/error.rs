//! The one error type of the `eval` library. Messages name the file and the field at fault.

use std::path::PathBuf;

/// Errors of inference, fusion, metrics and the file formats this crate reads (PLY, MATLAB v5).
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// A file or folder could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },

    /// A PLY file whose header this crate cannot read (format, elements, properties).
    #[error("{path}: PLY header: {reason}")]
    PlyHeader {
        /// The PLY file.
        path: PathBuf,
        /// What in the header is wrong or unsupported.
        reason: String,
    },

    /// A PLY file whose vertex data does not match its header.
    #[error("{path}: PLY data: {reason}")]
    PlyData {
        /// The PLY file.
        path: PathBuf,
        /// What is wrong with the data.
        reason: String,
    },

    /// A file that is not a MATLAB v5 `.mat` file this crate reads.
    #[error("{path}: MATLAB file header: {reason}")]
    MatHeader {
        /// The `.mat` file.
        path: PathBuf,
        /// What is wrong with the header.
        reason: String,
    },

    /// A variable of a `.mat` file that is missing or not of the expected class or shape.
    #[error("{path}: MATLAB variable `{name}`: {reason}")]
    MatVariable {
        /// The `.mat` file.
        path: PathBuf,
        /// The variable's name.
        name: String,
        /// What is wrong with it.
        reason: String,
    },

    /// A JSON file of this crate could not be parsed or serialized.
    #[error("{path}: {source}")]
    Json {
        /// The JSON file.
        path: PathBuf,
        /// serde_json's error.
        source: serde_json::Error,
    },

    /// A JSON file that parses but does not hold what it should (a Tanks and Temples crop file's fields).
    #[error("{path}: {reason}")]
    JsonContent {
        /// The JSON file.
        path: PathBuf,
        /// Which field is missing or wrong.
        reason: String,
    },

    /// The network configuration beside exported weights is missing or is not an `M2DepthConfig`.
    #[error("{path}: not the network configuration `trainer export` writes beside {weights}: {source}")]
    NetworkConfig {
        /// The `.json` file.
        path: PathBuf,
        /// The weights file it belongs to.
        weights: PathBuf,
        /// What is wrong with it.
        source: runtime::export::ConfigReadError,
    },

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
    Readback {
        /// Which tensor, by shape.
        what: String,
        /// burn's reason.
        error: burn::tensor::DataError,
    },

    /// Inputs that disagree with each other (sizes, counts, missing views).
    #[error("{what}: {reason}")]
    Invalid {
        /// The input at fault (a flag, a file, a field).
        what: String,
        /// Why it cannot be used.
        reason: String,
    },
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
