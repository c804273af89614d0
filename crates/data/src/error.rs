//! The data crate's one error type: every variant names the file it is about.

use std::path::{Path, PathBuf};

/// Errors of the data crate. Messages name the file and say what is wrong with it.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// A file or folder could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },

    /// A file's content does not follow its format (PFM, cam.txt, pair.txt, a list).
    #[error("{path}: {what}")]
    Malformed {
        /// The file.
        path: PathBuf,
        /// What in it breaks the format.
        what: String,
    },

    /// An image file that the `image` crate cannot decode.
    #[error("{path}: cannot decode image: {source}")]
    Image {
        /// The image file.
        path: PathBuf,
        /// The decoder's error.
        source: image::ImageError,
    },

    /// A raster (image, depth map, prior) whose size does not fit the rest of the sample.
    #[error("{path}: size {found_w}×{found_h} (W×H), expected {expected}")]
    WrongSize {
        /// The raster's file.
        path: PathBuf,
        /// Its width, in pixels.
        found_w: usize,
        /// Its height, in pixels.
        found_h: usize,
        /// The size (or rule) it must have.
        expected: String,
    },

    /// A pair file names a view that has no file of its own.
    #[error("{pair}: view {view} is listed but {missing} does not exist")]
    MissingView {
        /// The pair file.
        pair: PathBuf,
        /// The view id it lists.
        view: usize,
        /// The view's file that does not exist (image or cam).
        missing: PathBuf,
    },

    /// A scan list without a scan.
    #[error("{path}: the list is empty")]
    EmptyList {
        /// The list file.
        path: PathBuf,
    },

    /// A required file or folder is absent; `why` says what it is needed for.
    #[error("{path} not found: {why}")]
    Missing {
        /// The file or folder.
        path: PathBuf,
        /// What it is needed for.
        why: String,
    },

    /// A camera that `geometry` refuses (singular or non-finite matrices).
    #[error("{path}: {source}")]
    Camera {
        /// The cam file (or COLMAP model file).
        path: PathBuf,
        /// Why `geometry::Camera::new` refused it.
        source: geometry::GeometryError,
    },

    /// A COLMAP camera whose model has lens distortion: the scene layout holds pinhole cameras only.
    #[error(
        "{path}: camera {camera_id} uses COLMAP's {model} model, which has lens distortion; only PINHOLE and \
         SIMPLE_PINHOLE cameras can be imported. Undistort the model first: `colmap image_undistorter --image_path \
         IMAGES --input_path SPARSE --output_path DENSE --output_type COLMAP`, then import DENSE/sparse with \
         --images DENSE/images"
    )]
    UnsupportedCamera {
        /// The COLMAP `cameras.bin` / `cameras.txt`.
        path: PathBuf,
        /// COLMAP's camera id.
        camera_id: u32,
        /// COLMAP's model name, e.g. `SIMPLE_RADIAL`.
        model: String,
    },

    /// Options that cannot produce a sample, a batch or a scene (e.g. more views than any reference has sources).
    #[error(transparent)]
    Options(#[from] OptionsError),
}

/// Options (of a dataset, a batch, a synthetic or imported scene, a command-line value) that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum OptionsError {
    /// A dataset kind by a name that is not one of [`crate::DatasetKind::NAMES`].
    #[error("unknown dataset `{name}`: use one of {}", names.join(", "))]
    UnknownDataset {
        /// The name given.
        name: String,
        /// The names there are.
        names: &'static [&'static str],
    },
    /// V outside 2 … 11.
    #[error("views = {views} (counting the reference) must be 2 … 11")]
    Views {
        /// V given, counting the reference.
        views: usize,
    },
    /// An output size that is not positive multiples of 8.
    #[error("size {h}×{w} must be positive multiples of 8 (stage 1 is H/8 × W/8)")]
    Size {
        /// H given, in pixels.
        h: usize,
        /// W given, in pixels.
        w: usize,
    },
    /// DTU lighting indices outside 0 … 6, or none.
    #[error("DTU lights {lights:?} must be a non-empty subset of 0 … 6")]
    Lights {
        /// The indices given.
        lights: Vec<usize>,
    },
    /// No reference of the dataset has V − 1 sources in its pair file.
    #[error("{}: no reference view has the {} sources that views = {views} needs", root.display(), views - 1)]
    TooFewSources {
        /// The dataset root.
        root: PathBuf,
        /// V asked for, counting the reference.
        views: usize,
    },
    /// A sample index at or past the dataset's length.
    #[error("sample {index} out of range (dataset has {len})")]
    SampleIndex {
        /// The index asked for.
        index: usize,
        /// The dataset's number of samples.
        len: usize,
    },
    /// A sample entry without its reference view (an internal inconsistency of the index).
    #[error("a sample without a reference view")]
    NoReference,
    /// A scan name the dataset does not hold.
    #[error("scan `{scan}` is not in the dataset at {}", root.display())]
    UnknownScan {
        /// The scan asked for.
        scan: String,
        /// The dataset root.
        root: PathBuf,
    },
    /// An explicit view set (`load_views`) whose V is outside 2 … 11.
    #[error("{scan} view {reference}: {sources} source views; V = 2 … 11 counting the reference")]
    SourceCount {
        /// The scan.
        scan: String,
        /// The reference view id.
        reference: usize,
        /// The number of sources given.
        sources: usize,
    },
    /// An explicit source that is the reference or is given twice.
    #[error("{scan} view {reference}: source {source_view} is {}", if source_view == reference { "the reference itself" } else { "given twice" })]
    RepeatedSource {
        /// The scan.
        scan: String,
        /// The reference view id.
        reference: usize,
        /// The repeated source view id.
        source_view: usize,
    },
    /// An explicit reference that the pair file does not list with sources.
    #[error("{}: view {reference} is not a reference with a source view", pair.display())]
    NotAReference {
        /// The pair file.
        pair: PathBuf,
        /// The view id asked for as reference.
        reference: usize,
    },
    /// An explicit source view that the pair file does not list.
    #[error("{}: lists no view {view} (asked for as a source of {reference})", pair.display())]
    NoSuchView {
        /// The pair file.
        pair: PathBuf,
        /// The source view id asked for.
        view: usize,
        /// The reference it was asked for.
        reference: usize,
    },
    /// A batch of no samples.
    #[error("cannot batch zero samples")]
    EmptyBatch,
    /// Samples of one batch that differ in V or H × W.
    #[error(
        "cannot batch {scan} (view {reference}: {views} views at {}×{}) with {first_scan} ({first_views} views at \
         {}×{}): set the dataset's size",
        size.0, size.1, first_size.0, first_size.1
    )]
    BatchMismatch {
        /// The scan of the sample that differs.
        scan: String,
        /// Its reference view id.
        reference: usize,
        /// Its V.
        views: usize,
        /// Its (H, W).
        size: (usize, usize),
        /// The scan of the batch's first sample.
        first_scan: String,
        /// The first sample's V.
        first_views: usize,
        /// The first sample's (H, W).
        first_size: (usize, usize),
    },
    /// A batch in which only some samples carry a monocular prior.
    #[error("cannot batch samples with and without a monocular prior")]
    MixedPriors,
    /// A size text without the `x` of `HxW`.
    #[error("size {text:?}: is not HxW (e.g. 128x160)")]
    NotHxW {
        /// The text given.
        text: String,
    },
    /// A size text whose H or W is not a positive whole number.
    #[error("size {text:?}: {part:?} is not a positive whole number")]
    NotPositive {
        /// The text given.
        text: String,
        /// The part that is not a number.
        part: String,
    },
    /// A synthetic run of no scene or fewer than two views.
    #[error("synth needs at least 1 scene and 2 views (got {scenes} and {views})")]
    SynthCounts {
        /// Scenes asked for.
        scenes: usize,
        /// Views per scene asked for.
        views: usize,
    },
    /// A synthetic image size that is not multiples of 8 of at least 16.
    #[error("synth size {h}×{w} must be multiples of 8, at least 16")]
    SynthSize {
        /// H asked for, in pixels.
        h: usize,
        /// W asked for, in pixels.
        w: usize,
    },
    /// Supersampling outside 1 … 4 or lights outside 1 … 7.
    #[error("supersampling must be 1 … 4 and lights 1 … 7 (got {supersampling} and {lights})")]
    SynthSampling {
        /// Samples per pixel along each axis asked for.
        supersampling: usize,
        /// Lighting conditions asked for.
        lights: usize,
    },
    /// A synthetic camera rig none of whose views sees the scene.
    #[error("synthetic {what}: no view sees the scene (the rig misses the table)")]
    NoView {
        /// The layout or the scan (`DTU`, `dtu-test`, a scan name).
        what: String,
    },
    /// A depth-range text that is neither `auto` nor `MIN,MAX` with 0 < MIN < MAX.
    #[error("depth range {text:?}: use `auto` or MIN,MAX with 0 < MIN < MAX")]
    DepthRange {
        /// The text given.
        text: String,
    },
    /// A COLMAP import target without a scene folder name.
    #[error("--out {}: needs a scene folder name (ROOT/SCENE)", out.display())]
    NoSceneName {
        /// The `--out` path given.
        out: PathBuf,
    },
    /// A COLMAP import scene name that starts with '.' or holds spaces.
    #[error(
        "--out {}: the scene name must not start with '.' or contain spaces (it is a scan name in lists)",
        out.display()
    )]
    BadSceneName {
        /// The `--out` path given.
        out: PathBuf,
    },
    /// A COLMAP import target that exists and is not an earlier import.
    #[error("--out {} exists and is not an earlier import (it has no {marker}): choose a new scene folder", out.display())]
    NotAnImport {
        /// The `--out` path given.
        out: PathBuf,
        /// The file an earlier import leaves (`names.txt`).
        marker: &'static str,
    },
    /// Fewer than 2 depth hypotheses for the cams' depth line.
    #[error("--num-depths {0}: needs at least 2")]
    NumDepths(usize),
    /// A non-positive interval scale for the cams' depth line.
    #[error("--interval-scale {0}: needs a positive number")]
    IntervalScale(f64),
    /// Fewer than 2 views kept by `--max-views`.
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

/// This crate's results: [`DataError`] unless said otherwise.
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
