//! The model crate's one error type: everything a caller can get wrong about the tensors it hands in.

/// Errors of the `model` crate. Each message names the offending input field.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ModelError {
    /// H or W is not a positive multiple of 64 (DESIGN.md "Conventions").
    #[error(
        "CascadeInput.images: input size {height}×{width} is not allowed: H and W must be positive multiples of 64 \
         (the stage-1 regulariser halves the 1/8 map three times), e.g. 512×640 or 128×192"
    )]
    InputSize { height: usize, width: usize },
    /// A tensor has the wrong shape.
    #[error("{field}: shape {got:?}, expected {expected}")]
    Shape { field: &'static str, got: Vec<usize>, expected: String },
    /// Fewer than two views (V counts the reference).
    #[error("CascadeInput.images: {0} view(s); at least 2 (a reference and one source) are needed")]
    TooFewViews(usize),
    /// A camera matrix cannot be used (non-finite, singular, or a point behind the camera).
    #[error("{field}[batch {batch}, view {view}]: {reason}")]
    Camera { field: &'static str, batch: usize, view: usize, reason: &'static str },
    /// The depth range is not 0 < depth_min < depth_max, finite.
    #[error("CascadeInput.depth_min/depth_max[batch {batch}]: range ({min}, {max}) must satisfy 0 < min < max")]
    DepthRange { batch: usize, min: f32, max: f32 },
    /// An input the configured network needs was not given.
    #[error("{field}: {reason}")]
    Missing { field: &'static str, reason: &'static str },
    /// The depth foundation model refused its input (size, prior, depth range).
    #[error(transparent)]
    Dfm(#[from] crate::dfm::DfmError),
    /// A configuration value is inconsistent.
    #[error("M2DepthConfig.{field}: {reason}")]
    Config { field: &'static str, reason: String },
}
