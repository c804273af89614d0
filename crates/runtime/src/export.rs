//! The format of an exported network, as `trainer export` writes it and `m2depth infer` (and a recipe's
//! `run.init_from`) reads it: the M2Depth weights as SafeTensors (`model.safetensors`, the frozen DFM included)
//! and burn's config JSON of `model::M2DepthConfig` beside it, same stem, `.json` (`model.json`).

use std::path::{Path, PathBuf};

use burn::config::Config;
use burn::store::{ModuleSnapshot, SafetensorsStore};
use model::{M2Depth, M2DepthConfig};

/// The network configuration file beside the exported weights file `weights`.
pub fn config_path(weights: &Path) -> PathBuf {
    weights.with_extension("json")
}

/// Cost-Crafter's attention settings that exports written before they were nested under
/// `cost_crafter.attention` hold flat in `cost_crafter`.
const FLAT_ATTENTION_KEYS: [&str; 4] = ["ordinal_bias", "broadcast", "mu_init", "shared_projections"];

/// Reads the network configuration at `path` (the JSON of `M2DepthConfig`). Exports of earlier versions load as
/// they were meant: fields added since take their defaults (which are the behaviour before they existed), enum
/// values in CamelCase and `null` for a part switched off are read as such, the attention settings once flat in
/// `cost_crafter` are nested, and the two switches whose default differs from what an old file meant are set:
/// Cost-Crafter on CV_raw had no stage-1 regulariser (`stage1_regularizer = false`), and an FPE without a depth key
/// encoded the hypotheses on the cost volume (`fpe.depth = "hypotheses"`) and D_mono on the features (`"mono"`, the
/// default before `"frustum"`).
pub fn load_config(path: &Path) -> Result<M2DepthConfig, ConfigReadError> {
    let text = std::fs::read_to_string(path)?;
    let mut value: serde_json::Value = serde_json::from_str(&text)?;
    let is = |v: Option<&serde_json::Value>, names: [&str; 2]| {
        v.and_then(|v| v.as_str()).is_some_and(|v| names.contains(&v))
    };
    if let Some(cost_crafter) = value.get_mut("cost_crafter").and_then(serde_json::Value::as_object_mut)
        && !cost_crafter.contains_key("stage1_regularizer")
        && is(cost_crafter.get("multi_view_volume"), ["Raw", "raw"])
    {
        cost_crafter.insert("stage1_regularizer".into(), false.into());
    }
    if let Some(fpe) = value.get_mut("fpe").and_then(serde_json::Value::as_object_mut)
        && !fpe.contains_key("depth")
    {
        let on_the_volume = is(fpe.get("placement"), ["CostVolume", "cost_volume"]);
        fpe.insert("depth".into(), if on_the_volume { "hypotheses" } else { "mono" }.into());
    }
    if let Some(cost_crafter) = value.get_mut("cost_crafter").and_then(serde_json::Value::as_object_mut)
        && !cost_crafter.contains_key("attention")
    {
        let attention: serde_json::Map<String, serde_json::Value> =
            FLAT_ATTENTION_KEYS.iter().filter_map(|k| cost_crafter.remove(*k).map(|v| (k.to_string(), v))).collect();
        if !attention.is_empty() {
            let defaults = serde_json::to_value(model::cost_crafter::BinAttentionConfig::new())?;
            let mut nested = defaults.as_object().cloned().unwrap_or_default();
            nested.extend(attention);
            cost_crafter.insert("attention".into(), serde_json::Value::Object(nested));
        }
    }
    let bytes = serde_json::to_vec(&value)?;
    M2DepthConfig::load_binary(&bytes).map_err(ConfigReadError::Config)
}

/// Why a network configuration file cannot be read (the caller names the file).
#[derive(Debug, thiserror::Error)]
pub enum ConfigReadError {
    /// The file cannot be read.
    #[error("{0}")]
    Io(#[from] std::io::Error),
    /// Not JSON.
    #[error("{0}")]
    Json(#[from] serde_json::Error),
    /// JSON, but not an `M2DepthConfig` (a missing or mistyped field).
    #[error("{0}")]
    Config(burn::config::ConfigError),
}

/// An exported weights file that cannot be applied to the network.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    /// No file at the path.
    #[error("{}: no such weights file", path.display())]
    NotFound {
        /// The weights file.
        path: PathBuf,
    },
    /// Not a readable SafeTensors file.
    #[error("{}: cannot load the weights: {source}", path.display())]
    Unreadable {
        /// The weights file.
        path: PathBuf,
        /// burn's reason.
        source: burn::store::SafetensorsStoreError,
    },
    /// A tensor of the file does not fit the network's (shape, dtype).
    #[error("{}: cannot load the weights: {source}", path.display())]
    Mismatch {
        /// The weights file.
        path: PathBuf,
        /// The first tensor that did not fit, and how.
        source: Box<burn::store::ApplyError>,
    },
    /// The file lacks tensors of the network: the message names them, and the file's other tensors.
    #[error("{}: {}", path.display(), model::names::mismatch_message(missing, unused))]
    Missing {
        /// The weights file.
        path: PathBuf,
        /// Tensor names of the network the file lacks.
        missing: Vec<String>,
        /// Tensor names of the file the network has no place for.
        unused: Vec<String>,
    },
}

/// Applies the SafeTensors file `path` to `net`. Every tensor of the network must be in the file, except those
/// whose name `may_lack` accepts (e.g. the DFM's, when other weights replace them).
pub fn load_weights(mut net: M2Depth, path: &Path, may_lack: impl Fn(&str) -> bool) -> Result<M2Depth, WeightsError> {
    if !path.is_file() {
        return Err(WeightsError::NotFound { path: path.to_path_buf() });
    }
    let mut store = SafetensorsStore::from_file(path);
    let applied =
        net.load_from(&mut store).map_err(|source| WeightsError::Unreadable { path: path.to_path_buf(), source })?;
    if let Some(e) = applied.errors.first() {
        return Err(WeightsError::Mismatch { path: path.to_path_buf(), source: Box::new(e.clone()) });
    }
    let missing: Vec<String> =
        applied.missing.iter().map(|(name, _)| name.clone()).filter(|name| !may_lack(name)).collect();
    if !missing.is_empty() {
        return Err(WeightsError::Missing { path: path.to_path_buf(), missing, unused: applied.unused });
    }
    Ok(net)
}

/// Writes `net` and its configuration `config` in this format: the weights (every tensor, the frozen DFM included)
/// as SafeTensors at `weights` and the configuration JSON beside it ([`config_path`]), each complete or absent
/// (written under a temporary name and renamed, `common::atomic`). `trainer export` writes the same files from a
/// training checkpoint; this writes a network already in memory (a freshly initialised one in examples and tests).
pub fn save(net: &M2Depth, config: &M2DepthConfig, weights: &Path) -> Result<(), SaveError> {
    if let Some(dir) = weights.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| SaveError::Io { path: dir.to_path_buf(), source })?;
    }
    let tmp = common::atomic::temp_path(weights);
    let mut store =
        SafetensorsStore::from_file(&tmp).overwrite(true).metadata("producer", "m2depth runtime::export::save");
    let written = net
        .save_into(&mut store)
        .map_err(|source| SaveError::Weights { path: weights.to_path_buf(), source })
        .and_then(|()| {
            std::fs::rename(&tmp, weights).map_err(|source| SaveError::Io { path: weights.to_path_buf(), source })
        });
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    let json = config_path(weights);
    common::atomic::write_file(&json, burn::config::config_to_json(config).as_bytes())
        .map_err(|source| SaveError::Io { path: json, source })
}

/// Why [`save`] could not write an export.
#[derive(Debug, thiserror::Error)]
pub enum SaveError {
    /// A file or folder could not be written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// burn could not write the SafeTensors file.
    #[error("{}: cannot write the weights: {source}", path.display())]
    Weights {
        /// The weights file.
        path: PathBuf,
        /// burn's reason.
        source: burn::store::SafetensorsStoreError,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An export's JSON as the versions before the network's configuration became serde structs wrote it (burn's
    /// config JSON): CamelCase enums, `null` for a part switched off, none of the fields added since.
    const OLD_EXPORT: &str = r#"{
      "fpn": {"channels": [8, 16, 32, 64], "leaky_slope": 0.1},
      "fpe": {"frequencies": 4, "placement": "CostVolume"},
      "side_view_attention": null,
      "cascade": {"hypotheses": [8, 8, 4, 4], "groups": [8, 8, 4, 4], "interval_ratio": [0.5, 0.5, 0.5],
        "range_schedule": "Spacing", "aggregation_temperature": 2.0, "regularizer_channels": 8,
        "readout": "Expectation", "readout_temperature": [5.0, 5.0, 5.0, 1.0], "final_confidence": "StageMean"},
      "dfm": null,
      "mono_prior": {"mad_k": 3.0, "downsample": 8, "align_corners": true},
      "cost_crafter": {"channels": 8, "multi_view_volume": "Raw", "num_bins": 10, "bin_spacing": "InverseDepth",
        "mono_volume": true, "bin_attention": true, "sigma_scale": 0.5,
        "attention": {"ordinal_bias": "Product", "broadcast": "Literal", "mu_init": 0.1, "shared_projections": true,
          "epsilon": 1e-6},
        "kernel_size": 3},
      "mdr": {"iterations": [12, 8, 5, 3], "test_iterations": null, "hidden": [64, 48, 32, 16],
        "mono_init": "ScaleShift", "fit_fraction": 0.8, "alpha_init": 0.2, "anchor_threshold": 0.5,
        "anchor_factor": 0.1, "refine_with_updated_mono": false, "normalise_depth": true, "detach_iterates": true}
    }"#;

    #[test]
    fn an_export_of_an_earlier_version_loads_as_meant() {
        use model::cost_crafter::{BinAttentionConfig, BinSpacing, Broadcast, MultiViewVolume, OrdinalBias};
        use model::cost_volume::{DepthReadout, RangeSchedule};
        use model::features::{FpeConfig, FpeDepth, FpePlacement};
        let path = std::env::temp_dir().join(format!("m2depth-runtime-old-{}.json", std::process::id()));
        std::fs::write(&path, OLD_EXPORT).unwrap();
        let got = load_config(&path);
        let _ = std::fs::remove_file(&path);
        let d = M2DepthConfig::new();
        let expect = M2DepthConfig {
            fpe: Some(FpeConfig::new().with_placement(FpePlacement::CostVolume).with_depth(FpeDepth::Hypotheses)),
            side_view_attention: None,
            cascade: d
                .cascade
                .clone()
                .with_range_schedule(RangeSchedule::Spacing)
                .with_readout(DepthReadout::Expectation),
            dfm: None,
            cost_crafter: Some(
                model::cost_crafter::CostCrafterConfig::new()
                    .with_multi_view_volume(MultiViewVolume::Raw)
                    .with_stage1_regularizer(false)
                    .with_bin_spacing(BinSpacing::InverseDepth)
                    .with_attention(
                        BinAttentionConfig::new()
                            .with_ordinal_bias(OrdinalBias::Product)
                            .with_broadcast(Broadcast::Literal),
                    ),
            ),
            mdr: Some(model::mdr::MdrConfig::new().with_refine_with_updated_mono(false)),
            ..d
        };
        assert_eq!(got.unwrap(), expect);
    }

    #[test]
    fn an_export_from_before_the_frustum_depth_keeps_d_mono_in_its_fpe() {
        use model::features::FpeDepth;
        let mut value = serde_json::to_value(M2DepthConfig::new()).unwrap();
        value["fpe"].as_object_mut().unwrap().remove("depth");
        value["fpe"].as_object_mut().unwrap().remove("frustum_depths");
        let path = std::env::temp_dir().join(format!("m2depth-runtime-fpe-{}.json", std::process::id()));
        std::fs::write(&path, serde_json::to_string(&value).unwrap()).unwrap();
        let got = load_config(&path);
        let _ = std::fs::remove_file(&path);
        assert_eq!(got.unwrap().fpe.unwrap().depth, FpeDepth::Mono);
        // A file that names its depth keeps it.
        assert_eq!(M2DepthConfig::new().fpe.unwrap().depth, FpeDepth::Frustum);
    }

    #[test]
    fn an_export_with_flat_attention_settings_loads_as_meant() {
        let mut config = M2DepthConfig::new();
        let cc = config.cost_crafter.take().unwrap();
        let attention = cc.attention.clone().with_mu_init(0.3).with_shared_projections(false);
        config.cost_crafter = Some(cc.with_attention(attention));
        let mut value = serde_json::to_value(&config).unwrap();
        // The layout before the nesting: the four fields flat in `cost_crafter`, no `attention`.
        let cc = value["cost_crafter"].as_object_mut().unwrap();
        let nested = cc.remove("attention").unwrap();
        for key in FLAT_ATTENTION_KEYS {
            cc.insert(key.into(), nested[key].clone());
        }
        let dir = std::env::temp_dir().join(format!("m2depth-runtime-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (old, new) = (dir.join("old.json"), dir.join("new.json"));
        std::fs::write(&old, serde_json::to_string(&value).unwrap()).unwrap();
        config.save(&new).unwrap();
        let (a, b) = (load_config(&old).unwrap(), load_config(&new).unwrap());
        let _ = std::fs::remove_dir_all(&dir);
        let attention = &a.cost_crafter.as_ref().unwrap().attention;
        assert_eq!((attention.mu_init, attention.shared_projections), (0.3, false));
        assert_eq!(serde_json::to_value(&a).unwrap(), serde_json::to_value(&b).unwrap());
        assert_eq!(serde_json::to_value(&b).unwrap(), serde_json::to_value(&config).unwrap());
    }
}
