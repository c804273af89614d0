//! Errors of the depth foundation model: weight files, input sizes, priors.

use std::path::PathBuf;

/// What can go wrong loading Depth Anything V2 weights or feeding it. Messages name the file and the tensor or
/// the input field.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DfmError {
    /// The weight file does not exist.
    #[error("DFM weights {path}: no such file")]
    WeightsNotFound {
        /// The weights file.
        path: PathBuf,
    },
    /// The file exists but cannot be read as a PyTorch checkpoint or a safetensors file.
    #[error("DFM weights {path}: cannot read it as {format}: {reason}")]
    WeightsRead {
        /// The weights file.
        path: PathBuf,
        /// The format its extension names (`PyTorch checkpoint`, `safetensors`).
        format: &'static str,
        /// The reader's message.
        reason: String,
    },
    /// The extension says neither `.pth`/`.pt` nor `.safetensors`.
    #[error("DFM weights {path}: unknown extension (expected .pth, .pt or .safetensors)")]
    WeightsFormat {
        /// The weights file.
        path: PathBuf,
    },
    /// No tensor name of either known layout (official `pretrained.*`/`depth_head.*`, HF `backbone.*`/`neck.*`/`head.*`).
    #[error("DFM weights {path}: no Depth Anything V2 tensor names (first keys: {sample:?})")]
    WeightsLayout {
        /// The weights file.
        path: PathBuf,
        /// The first tensor names of the file.
        sample: Vec<String>,
    },
    /// A tensor has another shape than the model's parameter (both in the file's PyTorch layout).
    #[error("DFM weights {path}: tensor `{key}` has shape {found:?} in the file, the model expects {expected:?}")]
    ShapeMismatch {
        /// The weights file.
        path: PathBuf,
        /// The tensor's name in the file.
        key: String,
        /// Its shape in the file.
        found: Vec<usize>,
        /// The model parameter's shape, in the file's PyTorch layout.
        expected: Vec<usize>,
    },
    /// A tensor could not be converted to f32.
    #[error("DFM weights {path}: tensor `{key}`: {reason}")]
    TensorData {
        /// The weights file.
        path: PathBuf,
        /// The tensor's name in the file.
        key: String,
        /// Why it cannot become f32.
        reason: String,
    },
    /// Some parameters of the model were not in the file.
    #[error("DFM weights {path}: {}", crate::names::mismatch_message(missing, unused))]
    Incomplete {
        /// The weights file.
        path: PathBuf,
        /// Parameter names of the model the file lacks.
        missing: Vec<String>,
        /// Tensor names of the file the model has no place for.
        unused: Vec<String>,
    },
    /// An input image size the DFM cannot take.
    #[error("{field}: {height}×{width}: {reason}")]
    InputSize {
        /// The input field, e.g. `images`.
        field: &'static str,
        /// Its height, in pixels.
        height: usize,
        /// Its width, in pixels.
        width: usize,
        /// Why the DFM cannot take it.
        reason: &'static str,
    },
    /// A prior or depth range that cannot be used.
    #[error("{field}[batch {batch}]: {reason}")]
    Prior {
        /// The input field, e.g. `mono_prior` or `depth_min`.
        field: &'static str,
        /// Index of the sample in the batch.
        batch: usize,
        /// What is wrong with it.
        reason: String,
    },
}
