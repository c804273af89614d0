//! `trainer export`: a checkpoint's network weights as SafeTensors, with the network configuration beside it
//! (`<out>.json`, burn's config JSON of `model::M2DepthConfig`), for inference and sharing. The weights include
//! M2Depth's frozen DFM, so a network trained with a randomly initialised DAv2-Small (the quickstart, tests)
//! runs at inference with the same side-view tokens.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::Device;
use model::M2Depth;

use crate::config::TrainConfig;
use crate::error::{CheckpointError, TrainerError};
use crate::run::model_build::{build_network, network_config};
use crate::run::training_loop::RUN_CONFIG;
use crate::run_dir::checkpoint;

/// What an export wrote.
#[derive(Debug)]
pub struct Exported {
    /// The checkpoint folder read.
    pub checkpoint: PathBuf,
    /// The SafeTensors file.
    pub weights: PathBuf,
    /// The network configuration (JSON).
    pub config: PathBuf,
    /// Scalar parameters written.
    pub parameters: usize,
    /// Newer checkpoints of the run directory that failed their checks, with the reason (the export took the
    /// newest good one).
    pub skipped: checkpoint::Skipped,
}

/// The run directory a checkpoint folder belongs to (`RUN_DIR/checkpoints/<name>`).
fn run_dir_of(checkpoint: &Path) -> Option<PathBuf> {
    let run = checkpoint.parent()?.parent()?;
    run.join(RUN_CONFIG).is_file().then(|| run.to_path_buf())
}

/// Exports the checkpoint `source` (a run directory, `RUN_DIR/<step>`, `RUN_DIR/best` or a checkpoint folder)
/// to `out`.
pub fn export(source: &Path, out: &Path) -> Result<Exported, TrainerError> {
    if source.is_file() && source.extension().is_some_and(|e| e == "safetensors") {
        return Err(TrainerError::checkpoint(source, CheckpointError::ExportedWeights));
    }
    let (ckpt, skipped) = checkpoint::resolve_verified(source)?;
    let run = run_dir_of(&ckpt)
        .ok_or_else(|| TrainerError::checkpoint(&ckpt, CheckpointError::NotInRun { config: RUN_CONFIG }))?;
    let config = TrainConfig::load(&run.join(RUN_CONFIG)).or_else(|_| {
        // A run directory moved to another machine may name dataset paths that do not exist there: the network
        // settings are all an export needs, so parse without the dataset checks.
        let text =
            std::fs::read_to_string(run.join(RUN_CONFIG)).map_err(|e| TrainerError::io(&run.join(RUN_CONFIG), e))?;
        TrainConfig::from_toml_unchecked(&text, RUN_CONFIG)
    })?;
    let device = Device::flex();
    let net = checkpoint::load_model(&ckpt.join(checkpoint::MODEL_FILE), build_network(&config, &device)?)?;
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| TrainerError::io(dir, e))?;
    }
    // Written under a temporary name and renamed (common::atomic): a failed export leaves no half file at `out`.
    let tmp = common::atomic::temp_path(out);
    let mut store = SafetensorsStore::from_file(&tmp)
        .overwrite(true)
        .metadata("producer", "m2depth trainer export")
        .metadata("checkpoint", ckpt.display().to_string());
    let written = net
        .save_into(&mut store)
        .map_err(|source| TrainerError::Export { path: out.to_path_buf(), source })
        .and_then(|_| match common::atomic::injected_failure(out) {
            Some(e) => Err(TrainerError::io(out, e)),
            None => std::fs::rename(&tmp, out).map_err(|e| TrainerError::io(out, e)),
        });
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    let config_path = runtime::export::config_path(out);
    let json = burn::config::config_to_json(&network_config(&config)?);
    common::atomic::write_file(&config_path, json.as_bytes()).map_err(|e| TrainerError::io(&config_path, e))?;
    let parameters = net.num_params();
    Ok(Exported { checkpoint: ckpt, weights: out.to_path_buf(), config: config_path, parameters, skipped })
}

/// Loads network weights from a checkpoint folder, a `.bpk` file or an exported `.safetensors` file.
pub fn load_weights(path: &Path, net: M2Depth) -> Result<M2Depth, TrainerError> {
    if path.extension().is_some_and(|e| e == "safetensors") {
        return Ok(runtime::export::load_weights(net, path, |_| false)?);
    }
    checkpoint::load_model(path, net)
}

#[cfg(test)]
mod tests {

    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::run_dir::checkpoint::{CheckpointDir, TrainState};
    use crate::step::optimizer::build_optimizer;
    use crate::step::schedule::build_schedule;

    /// A run directory as a run leaves it: the recipe's `config.toml` (written as `setup` writes it) and one
    /// checkpoint of the network the recipe builds; `trainer export` of it; the export's `.json` read back as
    /// `m2depth infer` reads it. Every switch comes back as it was set, in both files.
    #[test]
    fn every_switch_round_trips_through_a_runs_config_toml_and_the_exports_json() {
        let flipped = crate::config::tests::every_switch_flipped();
        let mut off = TrainConfig::quickstart();
        (off.model.fpe, off.model.cost_crafter, off.model.mdr) = (None, None, None);
        for (tag, config) in [("flipped", flipped), ("off", off)] {
            let run = std::env::temp_dir().join(format!("m2depth-export-rt-{tag}-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&run);
            std::fs::create_dir_all(&run).unwrap();
            std::fs::write(run.join(RUN_CONFIG), config.to_toml()).unwrap();
            let device = Device::flex();
            let net = build_network(&config, &device).unwrap();
            let state = TrainState {
                step: 1,
                batches_in_epoch: 1,
                samples_seen: 1,
                ..TrainState::fresh(&ChaCha8Rng::seed_from_u64(0))
            };
            let (optim, sched) = (build_optimizer(&config.optim), build_schedule(&config.optim, 100).unwrap());
            CheckpointDir::new(&run).save("step-000000001", &net, &optim, &sched, &state).unwrap();
            let out = run.join("export/model.safetensors");
            let exported = export(&run, &out).unwrap();
            let from_run = TrainConfig::load(&run.join(RUN_CONFIG)).unwrap();
            let from_json = runtime::export::load_config(&exported.config).unwrap();
            let _ = std::fs::remove_dir_all(&run);
            assert_eq!(from_run, config, "{tag}: config.toml");
            assert_eq!(from_json, config.model, "{tag}: the export's .json");
        }
    }
}
