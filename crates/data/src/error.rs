//! The data crate's one error type: every variant names the file it is about.

use std::path::{Path, PathBuf};

/// Errors of the data crate. Messages name the file and say what is wrong with it.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },

    /// A file's content does not follow its format (PFM, cam.txt, pair.txt, a list).
    #[error("{path}: {what}")]
    Malformed { path: PathBuf, what: String },

    #[error("{path}: cannot decode image: {source}")]
    Image { path: PathBuf, source: image::ImageError },

    /// A raster (image, depth map, prior) whose size does not fit the rest of the sample.
    #[error("{path}: size {found_w}×{found_h} (W×H), expected {expected}")]
    WrongSize { path: PathBuf, found_w: usize, found_h: usize, expected: String },

    /// A pair file names a view that has no file of its own.
    #[error("{pair}: view {view} is listed but {missing} does not exist")]
    MissingView { pair: PathBuf, view: usize, missing: PathBuf },

    #[error("{path}: the list is empty")]
    EmptyList { path: PathBuf },

    /// A required file or folder is absent; `why` says what it is needed for.
    #[error("{path} not found: {why}")]
    Missing { path: PathBuf, why: String },

    /// A camera that `geometry` refuses (singular or non-finite matrices).
    #[error("{path}: {source}")]
    Camera { path: PathBuf, source: geometry::GeometryError },

    /// A COLMAP camera whose model has lens distortion: the scene layout holds pinhole cameras only.
    #[error(
        "{path}: camera {camera_id} uses COLMAP's {model} model, which has lens distortion; only PINHOLE and \
         SIMPLE_PINHOLE cameras can be imported. Undistort the model first: `colmap image_undistorter --image_path \
         IMAGES --input_path SPARSE --output_path DENSE --output_type COLMAP`, then import DENSE/sparse with \
         --images DENSE/images"
    )]
    UnsupportedCamera { path: PathBuf, camera_id: u32, model: String },

    /// Options that cannot produce a sample (e.g. more views than any reference has sources).
    #[error("{0}")]
    Options(String),
}

impl DataError {
    /// The file the error is about, when it names one.
    pub fn path(&self) -> Option<&Path> {
        match self {
            Self::Io { path, .. }
            | Self::Malformed { path, .. }
            | Self::Image { path, .. }
            | Self::WrongSize { path, .. }
            | Self::EmptyList { path }
            | Self::Missing { path, .. }
            | Self::Camera { path, .. }
            | Self::UnsupportedCamera { path, .. } => Some(path),
            Self::MissingView { missing, .. } => Some(missing),
            Self::Options(_) => None,
        }
    }

    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io { path: path.to_path_buf(), source }
    }

    pub(crate) fn malformed(path: &Path, what: impl Into<String>) -> Self {
        Self::Malformed { path: path.to_path_buf(), what: what.into() }
    }
}

pub type Result<T, E = DataError> = std::result::Result<T, E>;

/// Reads a whole file, naming it on failure.
pub(crate) fn read_bytes(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| DataError::io(path, e))
}

/// Reads a whole text file; invalid UTF-8 is a `Malformed` error, not a panic.
pub(crate) fn read_text(path: &Path) -> Result<String> {
    let bytes = read_bytes(path)?;
    String::from_utf8(bytes).map_err(|e| DataError::malformed(path, format!("not UTF-8 text ({e})")))
}

/// Writes a file, creating its parent folders.
pub(crate) fn write_bytes(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(|e| DataError::io(parent, e))?;
    }
    std::fs::write(path, bytes).map_err(|e| DataError::io(path, e))
}
