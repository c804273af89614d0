//! The format of an exported network, as `trainer export` writes it and `m2depth infer` (and a recipe's
//! `run.init_from`) reads it: the M2Depth weights as SafeTensors (`model.safetensors`, the frozen DFM included)
//! and burn's config JSON of `model::M2DepthConfig` beside it, same stem, `.json` (`model.json`).

use std::path::{Path, PathBuf};

use burn::store::{ModuleSnapshot, SafetensorsStore};
use model::M2Depth;

/// The network configuration file beside the exported weights file `weights`.
pub fn config_path(weights: &Path) -> PathBuf {
    weights.with_extension("json")
}

/// An exported weights file that cannot be applied to the network.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    /// No file at the path.
    #[error("{}: no such weights file", path.display())]
    NotFound { path: PathBuf },
    /// Not a readable SafeTensors file, or a tensor of it does not fit (shape, dtype).
    #[error("{}: cannot load the weights: {reason}", path.display())]
    Unreadable { path: PathBuf, reason: String },
    /// The file lacks tensors of the network (the message names them, and the file's other tensors).
    #[error("{}: {message}", path.display())]
    Missing { path: PathBuf, message: String },
}

/// Applies the SafeTensors file `path` to `net`. Every tensor of the network must be in the file, except those
/// whose name `may_lack` accepts (e.g. the DFM's, when other weights replace them).
pub fn load_weights(mut net: M2Depth, path: &Path, may_lack: impl Fn(&str) -> bool) -> Result<M2Depth, WeightsError> {
    if !path.is_file() {
        return Err(WeightsError::NotFound { path: path.to_path_buf() });
    }
    let unreadable = |reason: String| WeightsError::Unreadable { path: path.to_path_buf(), reason };
    let mut store = SafetensorsStore::from_file(path);
    let applied = net.load_from(&mut store).map_err(|e| unreadable(e.to_string()))?;
    if let Some(e) = applied.errors.first() {
        return Err(unreadable(e.to_string()));
    }
    let missing: Vec<String> =
        applied.missing.iter().map(|(name, _)| name.clone()).filter(|name| !may_lack(name)).collect();
    if !missing.is_empty() {
        let message = model::names::mismatch_message(&missing, &applied.unused);
        return Err(WeightsError::Missing { path: path.to_path_buf(), message });
    }
    Ok(net)
}
