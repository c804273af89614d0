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

    /// Options that cannot produce a sample, a batch or a scene (e.g. more views than any reference has sources).
    #[error(transparent)]
    Options(#[from] OptionsError),
}

/// Options (of a dataset, a batch, a synthetic or imported scene, a command-line value) that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum OptionsError {
    #[error("unknown dataset `{name}`: use one of {}", names.join(", "))]
    UnknownDataset { name: String, names: &'static [&'static str] },
    #[error("views = {views} (counting the reference) must be 2 … 11")]
    Views { views: usize },
    #[error("size {h}×{w} must be positive multiples of 8 (stage 1 is H/8 × W/8)")]
    Size { h: usize, w: usize },
    #[error("DTU lights {lights:?} must be a non-empty subset of 0 … 6")]
    Lights { lights: Vec<usize> },
    #[error("{}: no reference view has the {} sources that views = {views} needs", root.display(), views - 1)]
    TooFewSources { root: PathBuf, views: usize },
    #[error("sample {index} out of range (dataset has {len})")]
    SampleIndex { index: usize, len: usize },
    /// A sample entry without its reference view (an internal inconsistency of the index).
    #[error("a sample without a reference view")]
    NoReference,
    #[error("scan `{scan}` is not in the dataset at {}", root.display())]
    UnknownScan { scan: String, root: PathBuf },
    #[error("{scan} view {reference}: {sources} source views; V = 2 … 11 counting the reference")]
    SourceCount { scan: String, reference: usize, sources: usize },
    #[error("{scan} view {reference}: source {source_view} is {}", if source_view == reference { "the reference itself" } else { "given twice" })]
    RepeatedSource { scan: String, reference: usize, source_view: usize },
    #[error("{}: view {reference} is not a reference with a source view", pair.display())]
    NotAReference { pair: PathBuf, reference: usize },
    #[error("{}: lists no view {view} (asked for as a source of {reference})", pair.display())]
    NoSuchView { pair: PathBuf, view: usize, reference: usize },
    #[error("cannot batch zero samples")]
    EmptyBatch,
    #[error(
        "cannot batch {scan} (view {reference}: {views} views at {}×{}) with {first_scan} ({first_views} views at \
         {}×{}): set the dataset's size",
        size.0, size.1, first_size.0, first_size.1
    )]
    BatchMismatch {
        scan: String,
        reference: usize,
        views: usize,
        size: (usize, usize),
        first_scan: String,
        first_views: usize,
        first_size: (usize, usize),
    },
    #[error("cannot batch samples with and without a monocular prior")]
    MixedPriors,
    #[error("size {text:?}: is not HxW (e.g. 128x160)")]
    NotHxW { text: String },
    #[error("size {text:?}: {part:?} is not a positive whole number")]
    NotPositive { text: String, part: String },
    #[error("synth needs at least 1 scene and 2 views (got {scenes} and {views})")]
    SynthCounts { scenes: usize, views: usize },
    #[error("synth size {h}×{w} must be multiples of 8, at least 16")]
    SynthSize { h: usize, w: usize },
    #[error("supersampling must be 1 … 4 and lights 1 … 7 (got {supersampling} and {lights})")]
    SynthSampling { supersampling: usize, lights: usize },
    #[error("synthetic {what}: no view sees the scene (the rig misses the table)")]
    NoView { what: String },
    #[error("depth range {text:?}: use `auto` or MIN,MAX with 0 < MIN < MAX")]
    DepthRange { text: String },
    #[error("--out {}: needs a scene folder name (ROOT/SCENE)", out.display())]
    NoSceneName { out: PathBuf },
    #[error(
        "--out {}: the scene name must not start with '.' or contain spaces (it is a scan name in lists)",
        out.display()
    )]
    BadSceneName { out: PathBuf },
    #[error("--out {} exists and is not an earlier import (it has no {marker}): choose a new scene folder", out.display())]
    NotAnImport { out: PathBuf, marker: &'static str },
    #[error("--num-depths {0}: needs at least 2")]
    NumDepths(usize),
    #[error("--interval-scale {0}: needs a positive number")]
    IntervalScale(f64),
    #[error("--max-views: MVS needs at least 2 views")]
    MaxViews,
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
