//! The model crate's one error type: everything a caller can get wrong about the tensors it hands in.

/// Errors of the `model` crate. Each message names the offending input field.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ModelError {
    /// H or W is not a positive multiple of 64 (DESIGN.md "Conventions").
    #[error(
        "CascadeInput.images: input size {height}×{width} is not allowed: H and W must be positive multiples of 64 \
         (the stage-1 regulariser halves the 1/8 map three times), e.g. 512×640 or 128×192"
    )]
    InputSize {
        /// H of the images, in pixels.
        height: usize,
        /// W of the images, in pixels.
        width: usize,
    },
    /// A tensor has the wrong shape.
    #[error("{field}: shape {got:?}, expected {expected}")]
    Shape {
        /// The `CascadeInput` field (or inner tensor) at fault.
        field: &'static str,
        /// Its dimensions.
        got: Vec<usize>,
        /// The shape it must have, e.g. `[B, V, 3, 3]`.
        expected: String,
    },
    /// Fewer than two views (V counts the reference).
    #[error("CascadeInput.images: {0} view(s); at least 2 (a reference and one source) are needed")]
    TooFewViews(usize),
    /// A camera matrix cannot be used (non-finite, singular, or a point behind the camera).
    #[error("{field}[batch {batch}, view {view}]: {reason}")]
    Camera {
        /// `CascadeInput.intrinsics` or `CascadeInput.extrinsics`.
        field: &'static str,
        /// Index of the sample in the batch.
        batch: usize,
        /// Index of the view (0 = reference).
        view: usize,
        /// What is wrong with the matrix.
        reason: &'static str,
    },
    /// The depth range is not 0 < depth_min < depth_max, finite.
    #[error("CascadeInput.depth_min/depth_max[batch {batch}]: range ({min}, {max}) must satisfy 0 < min < max")]
    DepthRange {
        /// Index of the sample in the batch.
        batch: usize,
        /// Its depth_min, in depth units.
        min: f32,
        /// Its depth_max, in depth units.
        max: f32,
    },
    /// An input the configured network needs was not given.
    #[error("{field}: {reason}")]
    Missing {
        /// The input field, e.g. `CascadeInput.mono_prior`.
        field: &'static str,
        /// Which part of the network needs it.
        reason: &'static str,
    },
    /// The depth foundation model refused its input (size, prior, depth range).
    #[error(transparent)]
    Dfm(#[from] crate::dfm::DfmError),
    /// A configuration value is inconsistent.
    #[error("M2DepthConfig.{field}: {reason}")]
    Config {
        /// The dotted field of `M2DepthConfig`, e.g. `cascade.groups`.
        field: &'static str,
        /// Why its value cannot be used.
        reason: String,
    },
}
