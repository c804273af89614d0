//! The network a recipe asks for: `[model]` mapped onto `model::M2DepthConfig` (the model's defaults for everything
//! a recipe does not set), with its frozen DAv2-Small loaded from `model.dfm_weights` when given.

use burn::tensor::Device;
use model::cost_crafter::CostCrafterConfig;
use model::dfm::{FrozenDepthAnything, load_weights};
use model::mdr::MdrConfig;
use model::{M2Depth, M2DepthConfig};

use crate::config::TrainConfig;
use crate::config::{CostCrafterMode, PriorSource};
use crate::error::TrainerError;
use crate::train_step::TrainingModel;

fn model_error(e: model::ModelError) -> TrainerError {
    TrainerError::InvalidField {
        file: "config".into(),
        field: "model".into(),
        message: format!("gives an invalid network: {e}"),
    }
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
    let mdr =
        m.mdr.then(|| MdrConfig::new().with_iterations(m.mdr_iterations).with_test_iterations(m.mdr_test_iterations));
    let mut net = M2DepthConfig::new().with_cost_crafter(cost_crafter).with_mdr(mdr);
    if !m.side_view_attention {
        net.side_view_attention = None;
    }
    if !needs_dfm(config) {
        net.dfm = None;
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

/// Everything a training worker runs, on `device`: the network (drawn from the device RNG seeded by
/// `run.seed`; a DFM without `model.dfm_weights` stays randomly initialised — for tests and the quickstart,
/// its tokens are then a fixed random feature extractor) and the loss settings.
pub fn build_training_model(config: &TrainConfig, device: &Device) -> Result<TrainingModel, TrainerError> {
    device.seed(config.run.seed);
    let mut net = build_network(config, device)?;
    if let Some(path) = &config.model.dfm_weights
        && let Some(frozen) = net.dfm.take()
    {
        let field = |e: model::dfm::DfmError| TrainerError::InvalidField {
            file: "config".into(),
            field: "model.dfm_weights".into(),
            message: format!("{}: {e}", path.display()),
        };
        let (dav2, report) = load_weights(frozen.model, path).map_err(field)?;
        report.require_complete(path).map_err(field)?;
        net.dfm = Some(FrozenDepthAnything::new(dav2));
    }
    Ok(TrainingModel { net, loss: config.loss.clone(), mdr_recompute: config.run.mdr_recompute })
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
        assert!(full.side_view_attention.is_some() && full.dfm.is_some() && needs_dfm(&c));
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
        assert!(!needs_dfm(&c) && a.dfm.is_none(), "precomputed prior and no side-view attention: no DFM");
    }

    #[test]
    fn unreadable_dfm_weights_name_the_field() {
        let path = std::env::temp_dir().join(format!("m2depth-not-weights-{}.safetensors", std::process::id()));
        std::fs::write(&path, b"not a weights file").unwrap();
        let mut c = TrainConfig::quickstart();
        c.model.dfm_weights = Some(path.clone());
        let err = build_training_model(&c, &Device::flex()).expect_err("garbage weights are refused");
        std::fs::remove_file(&path).unwrap();
        match err {
            TrainerError::InvalidField { field, message, .. } => {
                assert_eq!(field, "model.dfm_weights");
                assert!(message.contains("m2depth-not-weights"), "{message}");
            }
            other => panic!("{other}"),
        }
    }
}
