//! Data for M2Depth: the MVS file formats, the DTU / scene-layout / BlendedMVS loaders, paper §IV-A augmentation,
//! synthetic scenes with exact ground truth, and burn batching. Knows nothing of the model.
//!
//! - [`formats`]: PFM, `cam.txt`, `pair.txt`, scan lists, images — each with reader and writer; COLMAP sparse
//!   models (reader, and the import into the scene layout behind `m2depth import-colmap`).
//! - [`datasets::MvsDataset`]: a burn `Dataset` of [`sample::MvsSample`] on any layout.
//! - [`batch::MvsBatcher`]: samples → [`batch::MvsBatch`] tensors.
//! - [`synth`]: the generator behind `trainer synth`.

#![warn(missing_docs)]

pub mod augment;
pub mod batch;
pub mod datasets;
pub mod error;
pub mod formats;
pub mod raster;
pub mod sample;
pub mod synth;

#[cfg(test)]
pub(crate) mod test_support;

pub use batch::{MvsBatch, MvsBatcher};
pub use datasets::{DatasetConfig, DatasetKind, MonoPriorSource, MvsDataset, SampleDescription, SourceChoice};
pub use error::{DataError, OptionsError};
pub use raster::{DepthMap, ImageF32, MaskMap};
pub use sample::{MvsSample, SampleMeta};
