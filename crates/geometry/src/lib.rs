//! Camera geometry shared by the loaders, the synthetic generator, the fusion and the tests.
//! The model's tensor warping implements the same conventions on tensors (and is tested against this crate).

#![warn(missing_docs)]

pub mod camera;
pub mod view_selection;

pub use camera::{Camera, look_at, reproject};

/// Errors of this crate.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GeometryError {
    /// K or E holds a NaN or an infinity.
    #[error("camera matrix holds a non-finite value")]
    NonFinite,
    /// |det K| < 1e-12: pixels cannot be back-projected.
    #[error("intrinsic matrix K is singular")]
    SingularIntrinsics,
    /// |det R| < 1e-12 for the rotation part R of E.
    #[error("rotation part of the extrinsic matrix is singular")]
    SingularExtrinsics,
}
