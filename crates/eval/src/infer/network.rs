//! The network as `infer` runs it: an exported checkpoint (`trainer export` writes `model.safetensors` — the
//! M2Depth weights, its frozen DFM included — and the `model::M2DepthConfig` JSON beside it as `model.json`),
//! the test-time K, and optionally other DAv2-Small weights for the DFM (`--dfm-weights`). The forward pass is
//! [`M2Depth::forward`]: the DFM on the reference view gives the side-view tokens and, without a precomputed
//! prior, D_mono (paper §III, App. A-1).
//!
//! The loading lives in [`runtime::network`] (the library's way in: [`runtime::Network`]); this type keeps the
//! signatures this crate has always had, with [`EvalError`] and the command line's messages.

use std::path::Path;

use burn::tensor::Device;

use model::outputs::{CascadeInput, CascadeOutput};
use model::{M2Depth, M2DepthConfig};
use runtime::network::LoadOptions;

use crate::error::EvalError;

/// An exported M2Depth at test time.
pub struct Network {
    /// The network, its frozen DFM (when it has one) inside.
    pub net: M2Depth,
    /// Its configuration (with the test-time K applied).
    pub config: M2DepthConfig,
}

impl Network {
    /// Loads `checkpoint` (+ its `.json`), with test-time MDR iterations `iters` when given. `dfm_weights`
    /// (official Depth Anything V2 `.pth` or Hugging Face safetensors) replace the DFM weights of the export; a
    /// checkpoint without a DFM (a precomputed-prior recipe without side-view attention) gains a DAv2-Small one.
    /// [`runtime::Network::load_with`].
    pub fn load(
        checkpoint: &Path,
        iters: Option<[usize; 4]>,
        dfm_weights: Option<&Path>,
        device: &Device,
    ) -> Result<Self, EvalError> {
        let options = LoadOptions { test_iterations: iters, dfm_weights: dfm_weights.map(Path::to_path_buf) };
        Ok(runtime::Network::load_with(checkpoint, &options, device)?.into())
    }

    /// A network already in memory (benchmarks: timing and memory do not depend on the weights' values).
    pub fn from_parts(net: M2Depth, config: M2DepthConfig) -> Self {
        Self { net, config }
    }

    /// Replaces the weights of the network's DFM by the Depth Anything V2 file `path` (every tensor required).
    pub fn load_dfm_weights(&mut self, path: &Path) -> Result<(), EvalError> {
        Ok(runtime::network::replace_dfm_weights(&mut self.net, path)?)
    }

    /// Whether batches without a precomputed prior can run: the network holds its DFM.
    pub fn has_dfm(&self) -> bool {
        self.net.dfm.is_some()
    }

    /// The whole network, [`M2Depth::forward`]: `[B, V, 3, H, W]` images etc. → [`CascadeOutput`].
    pub fn forward(&self, input: CascadeInput) -> Result<CascadeOutput, EvalError> {
        Ok(self.net.forward(input)?)
    }
}

impl From<runtime::Network> for Network {
    fn from(network: runtime::Network) -> Self {
        Self { net: network.net, config: network.config }
    }
}

impl From<Network> for runtime::Network {
    fn from(network: Network) -> Self {
        runtime::Network::from_parts(network.net, network.config)
    }
}
