//! The network a recipe asks for: `[model]` mapped onto `model::M2DepthConfig` (spec defaults for everything
//! a recipe does not set).

use burn::tensor::Device;
use model::cost_crafter::CostCrafterConfig;
use model::mdr::MdrConfig;
use model::{M2Depth, M2DepthConfig};

use crate::config::TrainConfig;
use crate::error::TrainerError;
use crate::model_config::CostCrafterMode;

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
        c.model.cost_crafter = CostCrafterMode::MonoVolume;
        let b = network_config(&c).unwrap();
        assert!(b.cost_crafter.as_ref().is_some_and(|cc| cc.mono_volume && !cc.bin_attention));
        c.model.cost_crafter = CostCrafterMode::BinAttention;
        let cc = network_config(&c).unwrap().cost_crafter.unwrap();
        assert!(!cc.mono_volume && cc.bin_attention);
        c.model.cost_crafter = CostCrafterMode::Off;
        c.model.mdr = false;
        let a = network_config(&c).unwrap();
        assert!(a.cost_crafter.is_none() && a.mdr.is_none());
    }
}
