//! The network as `infer` runs it: an exported checkpoint (`trainer export` writes `model.safetensors` and the
//! `model::M2DepthConfig` JSON beside it as `model.json`), the test-time K, and — when the checkpoint needs the
//! depth foundation model at run time — Depth Anything V2-Small for the monocular prior D_mono (spec §1–§2) and
//! the reference DINOv2 tokens of side-view attention (spec §3).

use std::path::{Path, PathBuf};

use burn::config::Config;
use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::Device;

use model::dfm::preprocess::resize_for_dfm;
use model::dfm::{DepthAnythingConfig, FrozenDepthAnything, MonoPriorConfig, load_weights};
use model::outputs::{CascadeInput, CascadeOutput};
use model::{M2Depth, M2DepthConfig};

use crate::error::EvalError;

/// The network configuration file of an exported checkpoint.
pub fn config_path(checkpoint: &Path) -> PathBuf {
    checkpoint.with_extension("json")
}

/// An exported M2Depth with what its forward pass needs at test time.
pub struct Network {
    pub net: M2Depth,
    pub config: M2DepthConfig,
    /// The frozen DFM, when loaded (`--dfm-weights`).
    pub dfm: Option<FrozenDepthAnything>,
    /// How the DFM's relative inverse depth becomes D_mono.
    pub prior: MonoPriorConfig,
}

impl Network {
    /// Loads `checkpoint` (+ its `.json`), with test-time MDR iterations `iters` when given and the official
    /// DAv2-Small weights `dfm_weights` when given.
    pub fn load(checkpoint: &Path, iters: Option<[usize; 4]>, dfm_weights: Option<&Path>, device: &Device) -> Result<Self, EvalError> {
        let cfg_path = config_path(checkpoint);
        let mut config = M2DepthConfig::load(&cfg_path).map_err(|e| EvalError::Json {
            path: cfg_path.clone(),
            reason: format!("not the network configuration `trainer export` writes beside {}: {e}", checkpoint.display()),
        })?;
        if let Some(k) = iters {
            match config.mdr.take() {
                Some(mdr) => config.mdr = Some(mdr.with_test_iterations(Some(k))),
                None => return Err(EvalError::invalid("--iters", "the checkpoint has no MDR (ablation rows A–D): K does not apply")),
            }
        }
        let mut net = config.init(device)?;
        if !checkpoint.is_file() {
            return Err(EvalError::io(checkpoint, std::io::Error::new(std::io::ErrorKind::NotFound, "no such checkpoint")));
        }
        let mut store = SafetensorsStore::from_file(checkpoint);
        let applied = net
            .load_from(&mut store)
            .map_err(|e| EvalError::invalid(checkpoint.display().to_string(), format!("cannot load the weights: {e}")))?;
        if !applied.missing.is_empty() {
            return Err(EvalError::invalid(
                checkpoint.display().to_string(),
                format!("lacks {} tensors of the configured network, e.g. `{}`", applied.missing.len(), applied.missing[0].0),
            ));
        }
        let dfm = match dfm_weights {
            Some(path) => {
                let (dav2, report) = load_weights(DepthAnythingConfig::vits().init(device), path)?;
                report.require_complete(path)?;
                Some(FrozenDepthAnything::new(dav2))
            }
            None => None,
        };
        Ok(Self { net, config, dfm, prior: MonoPriorConfig::new() })
    }

    /// A network already in memory (benchmarks: timing and memory do not depend on the weights' values).
    pub fn from_parts(net: M2Depth, config: M2DepthConfig, dfm: Option<FrozenDepthAnything>) -> Self {
        Self { net, config, dfm, prior: MonoPriorConfig::new() }
    }

    /// Whether a batch without a precomputed prior can run (the DFM is loaded), and whether side-view attention
    /// needs the DFM even with one.
    pub fn needs_dfm(&self, has_prior: bool) -> bool {
        !has_prior || self.net.side_view_attention.is_some()
    }

    /// The full forward pass: DFM on the reference image when needed, then the cascade.
    /// `[B, V, 3, H, W]` images etc. → [`CascadeOutput`].
    pub fn forward(&self, mut input: CascadeInput) -> Result<CascadeOutput, EvalError> {
        let tokens = if self.needs_dfm(input.mono_prior.is_some()) {
            let dfm = self.dfm.as_ref().ok_or_else(|| {
                EvalError::invalid(
                    "network",
                    if input.mono_prior.is_none() {
                        "needs D_mono: give --dfm-weights (official Depth Anything V2-Small) or --mono-prior precomputed"
                    } else {
                        "has side-view attention, which needs the DINOv2 tokens: give --dfm-weights"
                    },
                )
            })?;
            let [b, _, c, h, w] = input.images.dims();
            let reference = input.images.clone().narrow(1, 0, 1).reshape([b, c, h, w]);
            let (tokens, inverse_depth) = dfm.forward(resize_for_dfm(reference)?);
            if input.mono_prior.is_none() {
                let depth_min = input.depth_min.clone();
                let depth_max = input.depth_max.clone();
                input.mono_prior = Some(self.prior.from_dfm(inverse_depth, (h, w), depth_min, depth_max)?);
            }
            Some(tokens)
        } else {
            None
        };
        Ok(self.net.forward_with_tokens(input, tokens.as_ref())?)
    }
}
