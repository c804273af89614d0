//! The network a recipe asks for: its `[model]`, `model::M2DepthConfig` itself, with the frozen DAv2-Small loaded
//! from `[model.dfm] weights` when given.

use burn::tensor::Device;
use model::dfm::{FrozenDepthAnything, load_weights};
use model::{M2Depth, M2DepthConfig};

use crate::config::TrainConfig;
use crate::config::model::dfm_weights;
pub use crate::config::model::needs_dfm;
use crate::error::TrainerError;
use crate::step::train_step::TrainingModel;

fn model_error(e: model::ModelError) -> TrainerError {
    TrainerError::InvalidField {
        file: "config".into(),
        field: "model".into(),
        message: format!("gives an invalid network: {e}"),
    }
}

/// The network configuration of a recipe: its `[model]` section, checked.
pub fn network_config(config: &TrainConfig) -> Result<M2DepthConfig, TrainerError> {
    config.model.validate().map_err(model_error)?;
    Ok(config.model.clone())
}

/// Builds the network on `device` (its weights drawn from the device's seeded RNG).
pub fn build_network(config: &TrainConfig, device: &Device) -> Result<M2Depth, TrainerError> {
    network_config(config)?.init(device).map_err(model_error)
}

/// Everything a training worker runs, on `device`: the network (drawn from the device RNG seeded by
/// `run.seed`; a DFM without `[model.dfm] weights` stays randomly initialised — for tests and the quickstart,
/// its tokens are then a fixed random feature extractor) and the loss settings.
pub fn build_training_model(config: &TrainConfig, device: &Device) -> Result<TrainingModel, TrainerError> {
    device.seed(config.run.seed);
    let mut net = build_network(config, device)?;
    if let Some(path) = dfm_weights(&config.model)
        && let Some(frozen) = net.dfm.take()
    {
        let field = |e: model::dfm::DfmError| TrainerError::InvalidField {
            file: "config".into(),
            field: "model.dfm.weights".into(),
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
    fn the_network_is_the_recipes_model_section() {
        let c = TrainConfig::quickstart();
        assert_eq!(network_config(&c).unwrap(), c.model);
        assert!(needs_dfm(&c.model) && c.model.dfm.is_some(), "side-view attention needs the DFM's tokens");
    }

    #[test]
    fn unreadable_dfm_weights_name_the_field() {
        let path = std::env::temp_dir().join(format!("m2depth-not-weights-{}.safetensors", std::process::id()));
        std::fs::write(&path, b"not a weights file").unwrap();
        let mut c = TrainConfig::quickstart();
        c.model.dfm.as_mut().unwrap().weights = Some(path.clone());
        let err = build_training_model(&c, &Device::flex()).expect_err("garbage weights are refused");
        std::fs::remove_file(&path).unwrap();
        match err {
            TrainerError::InvalidField { field, message, .. } => {
                assert_eq!(field, "model.dfm.weights");
                assert!(message.contains("m2depth-not-weights"), "{message}");
            }
            other => panic!("{other}"),
        }
    }
}
