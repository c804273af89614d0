//! The network a recipe asks for: `[model]` mapped onto `model::M2DepthConfig`.

use burn::tensor::Device;
use model::{M2Depth, M2DepthConfig};

use crate::config::TrainConfig;
use crate::error::TrainerError;

/// The network configuration of a recipe.
pub fn network_config(_config: &TrainConfig) -> Result<M2DepthConfig, TrainerError> {
    let net = M2DepthConfig::new();
    net.validate().map_err(|e| TrainerError::InvalidField { file: "config".into(), field: "model".into(), message: e.to_string() })?;
    Ok(net)
}

/// Builds the network on `device` (its weights drawn from the device's seeded RNG).
pub fn build_network(config: &TrainConfig, device: &Device) -> Result<M2Depth, TrainerError> {
    network_config(config)?
        .init(device)
        .map_err(|e| TrainerError::InvalidField { file: "config".into(), field: "model".into(), message: e.to_string() })
}
