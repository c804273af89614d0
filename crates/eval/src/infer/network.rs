//! The network as `infer` runs it: an exported checkpoint (`trainer export` writes `model.safetensors` — the
//! M2Depth weights, its frozen DFM included — and the `model::M2DepthConfig` JSON beside it as `model.json`),
//! the test-time K, and optionally other DAv2-Small weights for the DFM (`--dfm-weights`). The forward pass is
//! [`M2Depth::forward`]: the DFM on the reference view gives the side-view tokens and, without a precomputed
//! prior, D_mono (paper §III, App. A-1).

use std::path::Path;

use burn::tensor::Device;

use model::dfm::{DepthAnythingConfig, FrozenDepthAnything, load_weights};
use model::outputs::{CascadeInput, CascadeOutput};
use model::{M2Depth, M2DepthConfig};

use crate::error::EvalError;

/// Tensor-name prefix of M2Depth's frozen DFM (the `dfm` field).
const DFM_PREFIX: &str = "dfm.";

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
    pub fn load(
        checkpoint: &Path,
        iters: Option<[usize; 4]>,
        dfm_weights: Option<&Path>,
        device: &Device,
    ) -> Result<Self, EvalError> {
        let cfg_path = runtime::export::config_path(checkpoint);
        let mut config = runtime::export::load_config(&cfg_path).map_err(|source| EvalError::NetworkConfig {
            path: cfg_path.clone(),
            weights: checkpoint.to_path_buf(),
            source,
        })?;
        if let Some(k) = iters {
            match config.mdr.take() {
                Some(mdr) => config.mdr = Some(mdr.with_test_iterations(Some(k))),
                None => {
                    return Err(EvalError::invalid(
                        "--iters",
                        "the checkpoint has no MDR (ablation rows A–D): K does not apply",
                    ));
                }
            }
        }
        if dfm_weights.is_some() && config.dfm.is_none() {
            config.dfm = Some(DepthAnythingConfig::vits());
        }
        let net = config.init(device)?;
        // The DFM's tensors may be absent when other weights replace them.
        let net = runtime::export::load_weights(net, checkpoint, |name| {
            dfm_weights.is_some() && name.starts_with(DFM_PREFIX)
        })?;
        let mut network = Self { net, config };
        if let Some(path) = dfm_weights {
            network.load_dfm_weights(path)?;
        }
        Ok(network)
    }

    /// A network already in memory (benchmarks: timing and memory do not depend on the weights' values).
    pub fn from_parts(net: M2Depth, config: M2DepthConfig) -> Self {
        Self { net, config }
    }

    /// Replaces the weights of the network's DFM by the Depth Anything V2 file `path` (every tensor required).
    pub fn load_dfm_weights(&mut self, path: &Path) -> Result<(), EvalError> {
        let frozen = self
            .net
            .dfm
            .take()
            .ok_or_else(|| EvalError::invalid("--dfm-weights", "the network is configured without a DFM"))?;
        let (dav2, report) = load_weights(frozen.model, path)?;
        report.require_complete(path)?;
        self.net.dfm = Some(FrozenDepthAnything::new(dav2));
        Ok(())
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
