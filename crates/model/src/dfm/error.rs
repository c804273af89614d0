//! Errors of the depth foundation model: weight files, input sizes, priors.

use std::path::PathBuf;

/// What can go wrong loading Depth Anything V2 weights or feeding it. Messages name the file and the tensor or
/// the input field.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DfmError {
    /// The weight file does not exist.
    #[error("DFM weights {path}: no such file")]
    WeightsNotFound { path: PathBuf },
    /// The file exists but cannot be read as a PyTorch checkpoint or a safetensors file.
    #[error("DFM weights {path}: cannot read it as {format}: {reason}")]
    WeightsRead { path: PathBuf, format: &'static str, reason: String },
    /// The extension says neither `.pth`/`.pt` nor `.safetensors`.
    #[error("DFM weights {path}: unknown extension (expected .pth, .pt or .safetensors)")]
    WeightsFormat { path: PathBuf },
    /// No tensor name of either known layout (official `pretrained.*`/`depth_head.*`, HF `backbone.*`/`neck.*`/`head.*`).
    #[error("DFM weights {path}: no Depth Anything V2 tensor names (first keys: {sample:?})")]
    WeightsLayout { path: PathBuf, sample: Vec<String> },
    /// A tensor has another shape than the model's parameter (both in the file's PyTorch layout).
    #[error("DFM weights {path}: tensor `{key}` has shape {found:?} in the file, the model expects {expected:?}")]
    ShapeMismatch { path: PathBuf, key: String, found: Vec<usize>, expected: Vec<usize> },
    /// A tensor could not be converted to f32.
    #[error("DFM weights {path}: tensor `{key}`: {reason}")]
    TensorData { path: PathBuf, key: String, reason: String },
    /// Some parameters of the model were not in the file.
    #[error("DFM weights {path}: {}", crate::names::mismatch_message(missing, unused))]
    Incomplete { path: PathBuf, missing: Vec<String>, unused: Vec<String> },
    /// An input image size the DFM cannot take.
    #[error("{field}: {height}×{width}: {reason}")]
    InputSize { field: &'static str, height: usize, width: usize, reason: &'static str },
    /// A prior or depth range that cannot be used.
    #[error("{field}[batch {batch}]: {reason}")]
    Prior { field: &'static str, batch: usize, reason: String },
}
