//! What the trainer and the `m2depth` command share to run the network, below both so that neither depends on
//! the other for it: the run-time backend choice ([`backend`]), a data batch as the network's input
//! ([`cascade_input`]), the format of an exported network ([`export`]) and an exported network at test time
//! ([`network`]), which is also the way in for a Rust program that wants depth maps.
//!
//! # Depth from an exported network
//!
//! `trainer export --run RUN_DIR --out model.safetensors` writes the weights and `model.json` beside them;
//! [`Network::load`] reads both, and [`Network::infer`] runs one reference view with its sources (V views with
//! cameras and a depth range) and returns the final depth and confidence as host arrays ([`network::ViewMaps`]).
//! The views come from a scene on disk (any dataset layout `data::MvsDataset` reads) or from plain arrays
//! ([`Views`]). Here a tiny network and a generated scene stand in for a trained export and real photos:
//!
//! ```
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! # let dir = std::env::temp_dir().join(format!("m2depth-runtime-doc-{}", std::process::id()));
//! # // A small untrained network without a DFM (it reads the scene's precomputed priors), exported, and a
//! # // generated 64×64 scene of 3 views in the scene layout.
//! # let tiny = model::M2DepthConfig::new().with_dfm(None).with_side_view_attention(None);
//! # runtime::export::save(&tiny.init(&burn::tensor::Device::flex())?, &tiny, &dir.join("model.safetensors"))?;
//! # let synth = data::synth::SynthConfig::new(data::synth::SynthLayout::DtuTest, 1, 3, [64, 64], 0);
//! # data::synth::generate(&synth, &dir.join("scene"))?;
//! use data::{DatasetConfig, DatasetKind, MvsDataset};
//! use runtime::{Network, Prior, Views};
//!
//! let device = burn::tensor::Device::flex();
//! let network = Network::load(&dir.join("model.safetensors"), &device)?;
//!
//! // A scene on disk (`scan1/{images,cams,pair.txt}`): reference view 0 and its two best sources.
//! let mut scene = DatasetConfig::new(DatasetKind::Scene, dir.join("scene"));
//! scene.views = 3;
//! scene.mono_prior = network.prior_source(Prior::Precomputed)?; // `Prior::Dfm`: the export's DAv2 computes it
//! let maps = network.infer(MvsDataset::open(scene)?.load(0)?, &device)?;
//! assert_eq!((maps.depth.width, maps.depth.height), (64, 64)); // maps.depth.data: H·W depths, row-major
//!
//! // Plain arrays: RGB in [0, 1] (H·W·3, interleaved), K and world→camera E per view, the depth range.
//! let k = [[60.0, 0.0, 32.0], [0.0, 60.0, 32.0], [0.0, 0.0, 1.0]];
//! let e = |x| [[1.0, 0.0, 0.0, x], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
//! let views = Views {
//!     height: 64,
//!     width: 64,
//!     images: vec![vec![0.5; 64 * 64 * 3]; 2],
//!     intrinsics: vec![k; 2],
//!     extrinsics: vec![e(0.0), e(-0.2)],
//!     depth_range: [1.0, 10.0],
//!     mono_prior: Some(vec![4.0; 64 * 64]), // this network has no DFM: it needs the prior
//! };
//! let maps = network.infer(views.into_sample()?, &device)?;
//! assert!(maps.confidence.data.iter().all(|c| (0.0..=1.0).contains(c)));
//! # std::fs::remove_dir_all(&dir)?;
//! # Ok(())
//! # }
//! ```
//!
//! `examples/depth_from_export.rs` does the same from command-line paths.
#![warn(missing_docs)]

pub mod backend;
pub mod export;
pub mod network;

use data::MvsBatch;
use model::CascadeInput;

pub use backend::{Backend, BackendError, ndarray_device};
pub use export::WeightsError;
pub use network::{LoadOptions, Network, NetworkError, Prior, ViewMaps, Views, sample_input};

/// The network's inputs from a batch (`[B, V, 3, H, W]` images, `[B, V, 3, 3]` intrinsics, `[B, V, 4, 4]`
/// extrinsics, `[B]` depth range, the optional `[B, 1, H, W]` prior): the batch's tensors, shared, not copied.
pub fn cascade_input(batch: &MvsBatch) -> CascadeInput {
    CascadeInput {
        images: batch.images.clone(),
        intrinsics: batch.intrinsics.clone(),
        extrinsics: batch.extrinsics.clone(),
        depth_min: batch.depth_min.clone(),
        depth_max: batch.depth_max.clone(),
        mono_prior: batch.mono_prior.clone(),
    }
}
