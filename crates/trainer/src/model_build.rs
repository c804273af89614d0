//! The networks a recipe asks for: `[model]` mapped onto `model::M2DepthConfig` (spec defaults for everything
//! a recipe does not set), and the frozen DAv2-Small beside it.

use std::path::Path;

use burn::module::Module;
use burn::tensor::Device;
use model::cost_crafter::CostCrafterConfig;
use model::dfm::{DepthAnythingConfig, FrozenDepthAnything, MonoPriorConfig, load_weights};
use model::mdr::MdrConfig;
use model::{M2Depth, M2DepthConfig};

use crate::config::TrainConfig;
use crate::error::TrainerError;
use crate::model_config::{CostCrafterMode, PriorSource};
use crate::train_step::TrainingModel;

/// Where a run keeps a randomly initialised DFM (`RUN_DIR/dfm.bpk`): it never changes during the run, so it is
/// written once, read back on resume and shipped by `export`.
pub const DFM_FILE: &str = "dfm.bpk";

/// Offset of the DFM's initialisation seed from `run.seed` (the network uses `run.seed` itself).
const DFM_SEED_OFFSET: u64 = 0x0DF3;

fn model_error(e: model::ModelError) -> TrainerError {
    TrainerError::InvalidField { file: "config".into(), field: "model".into(), message: format!("gives an invalid network: {e}") }
}

/// The network configuration of a recipe: Cost-Crafter per Table V's MV/BM switches, MDR with the recipe's K.
pub fn network_config(config: &TrainConfig) -> Result<M2DepthConfig, TrainerError> {
    let m = &config.model;
    let cost_crafter = match m.cost_crafter {
        CostCrafterMode::Full => Some(CostCrafterConfig::new()),
        CostCrafterMode::MonoVolume => Some(CostCrafterConfig::new().with_bin_attention(false)),
        CostCrafterMode::BinAttention => Some(CostCrafterConfig::new().with_mono_volume(false)),
        CostCrafterMode::Off => None,
    };
    let mdr = m.mdr.then(|| MdrConfig::new().with_iterations(m.mdr_iterations).with_test_iterations(m.mdr_test_iterations));
    let mut net = M2DepthConfig::new().with_cost_crafter(cost_crafter).with_mdr(mdr);
    if !m.side_view_attention {
        net.side_view_attention = None;
    }
    net.validate().map_err(model_error)?;
    Ok(net)
}

/// Builds the network on `device` (its weights drawn from the device's seeded RNG).
pub fn build_network(config: &TrainConfig, device: &Device) -> Result<M2Depth, TrainerError> {
    network_config(config)?.init(device).map_err(model_error)
}

/// Whether the recipe needs the DFM: for side-view attention's tokens or for D_mono.
pub fn needs_dfm(config: &TrainConfig) -> bool {
    config.model.side_view_attention || config.model.mono_prior == PriorSource::Dfm
}

/// The frozen DAv2-Small: the official weights of `model.dfm_weights`, or — without them — a random
/// initialisation (spec §2: tests and the quickstart; its tokens are then a fixed random feature extractor).
pub fn build_dfm(config: &TrainConfig, device: &Device) -> Result<Option<FrozenDepthAnything>, TrainerError> {
    if !needs_dfm(config) {
        return Ok(None);
    }
    let dav2 = DepthAnythingConfig::vits().init(device);
    let dav2 = match &config.model.dfm_weights {
        Some(path) => {
            let field = |e: model::dfm::DfmError| TrainerError::InvalidField {
                file: "config".into(),
                field: "model.dfm_weights".into(),
                message: format!("{}: {e}", path.display()),
            };
            let (dav2, report) = load_weights(dav2, path).map_err(field)?;
            report.require_complete(path).map_err(field)?;
            dav2
        }
        None => dav2,
    };
    Ok(Some(FrozenDepthAnything::new(dav2)))
}

/// Everything a training worker runs, on `device`: the network (seeded by `run.seed`), the frozen DFM (seeded
/// apart, or loaded), the loss settings. A random DFM is stored in `run_dir` on the first start and read back
/// on resume.
pub fn build_training_model(config: &TrainConfig, device: &Device, run_dir: &Path, resuming: bool) -> Result<TrainingModel, TrainerError> {
    device.seed(config.run.seed);
    let net = build_network(config, device)?;
    device.seed(config.run.seed.wrapping_add(DFM_SEED_OFFSET));
    let dfm = match build_dfm(config, device)? {
        Some(d) if config.model.dfm_weights.is_none() => Some(keep_random_dfm(d, run_dir, resuming)?),
        other => other,
    };
    Ok(TrainingModel { net, dfm, loss: config.loss.clone(), prior: MonoPriorConfig::new() })
}

/// Reads the run's random DFM back on resume, or stores it (atomically) on the first start.
fn keep_random_dfm(dfm: FrozenDepthAnything, run_dir: &Path, resuming: bool) -> Result<FrozenDepthAnything, TrainerError> {
    let file = run_dir.join(DFM_FILE);
    if resuming && file.is_file() {
        return dfm.try_load_file(&file).map_err(|e| TrainerError::checkpoint(&file, e.to_string()));
    }
    let tmp = run_dir.join(format!(".{DFM_FILE}.tmp"));
    dfm.clone().save_file(&tmp).map_err(|e| TrainerError::checkpoint(&tmp, e.to_string()))?;
    std::fs::rename(&tmp, &file).map_err(|e| TrainerError::io(&file, e))?;
    Ok(dfm)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::TrainConfig;

    #[test]
    fn table_five_switches_reach_the_network() {
        let mut c = TrainConfig::quickstart();
        let full = network_config(&c).unwrap();
        let cc = full.cost_crafter.as_ref().unwrap();
        assert!(cc.mono_volume && cc.bin_attention);
        assert_eq!(full.mdr.as_ref().unwrap().iterations, c.model.mdr_iterations);
        assert!(full.side_view_attention.is_some() && needs_dfm(&c));
        c.model.cost_crafter = CostCrafterMode::MonoVolume;
        let b = network_config(&c).unwrap();
        assert!(b.cost_crafter.as_ref().is_some_and(|cc| cc.mono_volume && !cc.bin_attention));
        c.model.cost_crafter = CostCrafterMode::BinAttention;
        let cc = network_config(&c).unwrap().cost_crafter.unwrap();
        assert!(!cc.mono_volume && cc.bin_attention);
        c.model.cost_crafter = CostCrafterMode::Off;
        c.model.mdr = false;
        c.model.side_view_attention = false;
        let a = network_config(&c).unwrap();
        assert!(a.cost_crafter.is_none() && a.mdr.is_none() && a.side_view_attention.is_none());
        assert!(!needs_dfm(&c), "precomputed prior and no side-view attention: no DFM");
    }
}
