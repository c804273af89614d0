//! What the trainer and the `m2depth` command share to run the network, below both so that neither depends on
//! the other for it: the run-time backend choice ([`backend`]), a data batch as the network's input
//! ([`cascade_input`]) and the format of an exported network ([`export`]).

pub mod backend;
pub mod export;

use data::MvsBatch;
use model::CascadeInput;

pub use backend::{Backend, BackendError, ndarray_device};
pub use export::WeightsError;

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
