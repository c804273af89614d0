//! Camera geometry shared by the loaders, the synthetic generator, the fusion and the tests.
//! The model's tensor warping implements the same conventions on tensors (and is tested against this crate).

pub mod camera;
pub mod view_selection;

pub use camera::{Camera, look_at, reproject};

/// Errors of this crate.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GeometryError {
    #[error("camera matrix holds a non-finite value")]
    NonFinite,
    #[error("intrinsic matrix K is singular")]
    SingularIntrinsics,
    #[error("rotation part of the extrinsic matrix is singular")]
    SingularExtrinsics,
}
