//! Sets a training run up: the run directory and its lock, the devices, the data, the model, and for a resumed
//! run its newest good checkpoint; `Run::execute` (`training_loop.rs`) then runs it.

use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::optim::ModuleOptimizer;
use burn::optim::lr_scheduler::module_lr_scheduler::ModuleLrScheduler;
use burn::tensor::Device;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use runtime::BackendError;

use crate::config::TrainConfig;
use crate::data_pipeline::{BadLoad, Splits, open_splits, preflight};
use crate::error::{CheckpointError, LoadStage, TrainerError};
use crate::run::model_build::build_training_model;
use crate::run::progress::Progress;
use crate::run::training_loop::{RUN_CONFIG, Run, RunOptions, Summary, unique_run_dir};
use crate::run_dir::checkpoint::{self, CheckpointDir, TrainState};
use crate::run_dir::lock::{RunLock, check_free};
use crate::run_dir::tensorboard::EventWriter;
use crate::step::executor::Executor;
use crate::step::optimizer::build_optimizer;
use crate::step::schedule::{build_schedule, total_steps};
use crate::step::train_step::TrainingModel;
use crate::validation::families::{open_stress, open_transfer};

/// What a run starts from.
#[derive(Clone, Debug)]
pub enum RunStart {
    /// A new run of this recipe, in a fresh `<out_dir>/<name>` directory.
    New(Box<TrainConfig>),
    /// Continue the run in this directory from its newest checkpoint; the recipe is its `config.toml`.
    Resume(PathBuf),
}

/// Trains a new run or resumes one, returning what `summary.json` holds.
pub fn train(start: RunStart, options: &RunOptions) -> Result<Summary, TrainerError> {
    let started = Instant::now();
    let (config, run_dir, resuming) = resolve_start(start, options)?;
    let _lock = open_run_dir(&config, &run_dir, resuming)?;
    let devices = training_devices(&config)?;
    let (splits, found_bad, steps_per_epoch) = open_data(&config, options, devices.len())?;
    let total = total_steps(&config.optim, steps_per_epoch);
    let model = initial_model(&config, &devices[0], resuming)?;
    let optimizer = build_optimizer(&config.optim);
    let scheduler = build_schedule(&config.optim, steps_per_epoch).map_err(|e| e.in_file(RUN_CONFIG))?;
    let ckpt = CheckpointDir::new(&run_dir);
    let Continued { model, optimizer, scheduler, state, rng } = if resuming {
        resume(&run_dir, &ckpt, model, optimizer, scheduler)?
    } else {
        let rng = ChaCha8Rng::seed_from_u64(config.run.seed);
        Continued { model, optimizer, scheduler, state: TrainState::fresh(&rng), rng }
    };
    let tb = if config.logging.tensorboard { Some(EventWriter::create(&run_dir.join("tensorboard"))?) } else { None };
    let progress = Progress::new(config.logging.progress, total, config.optim.epochs, state.step);
    let mut run = Run {
        executor: Executor::new(devices),
        config,
        run_dir,
        ckpt,
        splits,
        model,
        optimizer,
        scheduler,
        state,
        rng,
        tb,
        progress,
        steps_per_epoch,
        total_steps: total,
        last_lr: 0.0,
        last_loss: f32::NAN,
    };
    if !found_bad.is_empty() {
        run.bad_samples(found_bad, LoadStage::Preflight)?;
    }
    run.execute(options, started)
}

/// The recipe and the run directory a start names (a resumed run's own `config.toml`; a new run's fresh
/// `<out_dir>/<name>`), with `--backend` applied, and whether the run resumes.
fn resolve_start(start: RunStart, options: &RunOptions) -> Result<(TrainConfig, PathBuf, bool), TrainerError> {
    let (mut config, run_dir, resuming) = match start {
        RunStart::Resume(dir) => {
            let path = dir.join(RUN_CONFIG);
            (TrainConfig::load(&path)?, dir, true)
        }
        RunStart::New(config) => {
            let config = *config;
            // A trainer still running under this `run.name` is named rather than joined by a `-1` directory.
            check_free(&config.run_dir())?;
            let dir = unique_run_dir(&config.run_dir());
            (config, dir, false)
        }
    };
    if let Some(b) = options.backend {
        if !b.is_compiled() {
            return Err(BackendError::NotCompiled(b).into());
        }
        config.run.backend = b;
    }
    Ok((config, run_dir, resuming))
}

/// Creates and locks the run directory (the lock is held while the returned guard lives), removes what a killed
/// trainer left, writes a new run's `config.toml`, and prints the directory and the recipe's warnings.
fn open_run_dir(config: &TrainConfig, run_dir: &Path, resuming: bool) -> Result<RunLock, TrainerError> {
    std::fs::create_dir_all(run_dir).map_err(|e| TrainerError::io(run_dir, e))?;
    let lock = RunLock::acquire(run_dir, &|line| eprintln!("{line}"))?;
    for line in CheckpointDir::new(run_dir).clean_leftovers() {
        eprintln!("{line} (left by a trainer that was killed)");
    }
    if !resuming {
        let path = run_dir.join(RUN_CONFIG);
        common::atomic::write_file(&path, config.to_toml().as_bytes()).map_err(|e| TrainerError::io(&path, e))?;
    }
    eprintln!("run directory: {}", run_dir.display());
    for warning in config.warnings() {
        eprintln!("warning: {warning}");
    }
    if config.run.mdr_recompute {
        eprintln!("MDR is recomputed in the backward pass (run.mdr_recompute)");
    }
    Ok(lock)
}

/// One autodiff device per `run.devices` entry of `run.backend` (with gradient checkpointing when asked).
fn training_devices(config: &TrainConfig) -> Result<Vec<Device>, TrainerError> {
    config
        .run
        .devices
        .iter()
        .map(|&i| {
            let device = config.run.backend.device(i)?.autodiff();
            Ok(if config.run.gradient_checkpointing { device.gradient_checkpointing() } else { device })
        })
        .collect::<Result<_, BackendError>>()
        .map_err(|e| TrainerError::InvalidField {
            file: RUN_CONFIG.into(),
            field: "run.backend".into(),
            message: e.to_string(),
        })
}

/// The splits (with the transfer and stress families), the bad samples the preflight found, and the optimizer
/// steps per epoch, refused when the training split cannot fill one step on `devices` devices.
fn open_data(
    config: &TrainConfig,
    options: &RunOptions,
    devices: usize,
) -> Result<(Splits, Vec<BadLoad>, u64), TrainerError> {
    let mut splits = open_splits(config, &|line| eprintln!("{line}"))?;
    splits.transfer = open_transfer(config, &|line| eprintln!("{line}"))?;
    splits.stress = open_stress(config, &|line| eprintln!("{line}"))?;
    let found_bad =
        if options.no_preflight { Vec::new() } else { preflight(config, &splits, &|line| eprintln!("{line}"))? };
    let per_step = config.optim.batch_size * devices * config.optim.grad_accumulation;
    let steps_per_epoch = (splits.train.len() / per_step) as u64;
    if steps_per_epoch == 0 {
        return Err(TrainerError::InvalidField {
            file: RUN_CONFIG.into(),
            field: "optim.batch_size".into(),
            message: format!(
                "× devices × grad_accumulation = {per_step} samples per step, but the training split has only {}",
                splits.train.len()
            ),
        });
    }
    Ok((splits, found_bad, steps_per_epoch))
}

/// The network to train on `device`: drawn from the recipe's seed, with `run.init_from`'s weights in a new run.
fn initial_model(config: &TrainConfig, device: &Device, resuming: bool) -> Result<TrainingModel, TrainerError> {
    let mut model = build_training_model(config, device)?;
    if let Some(init) = &config.run.init_from
        && !resuming
    {
        let source = if init.is_dir() { checkpoint::resolve(init)? } else { init.clone() };
        model.net = crate::run_dir::export::load_weights(&source, model.net)?;
        eprintln!("initial weights from {}", source.display());
    }
    Ok(model)
}

/// What the loop starts from: the model, optimizer and schedule with their state, and the run's RNG.
struct Continued {
    model: TrainingModel,
    optimizer: ModuleOptimizer,
    scheduler: ModuleLrScheduler,
    state: TrainState,
    rng: ChaCha8Rng,
}

/// A resumed run's newest checkpoint that passes its checksums loaded into the model, optimizer and schedule;
/// newer ones that fail are set aside, named.
fn resume(
    run_dir: &Path,
    ckpt: &CheckpointDir,
    model: TrainingModel,
    optimizer: ModuleOptimizer,
    scheduler: ModuleLrScheduler,
) -> Result<Continued, TrainerError> {
    if ckpt.steps().is_empty() {
        return Err(TrainerError::checkpoint(run_dir, CheckpointError::NothingToResume));
    }
    let (latest, _, skipped) = ckpt.newest_good()?;
    for (dir, why) in &skipped {
        let aside = checkpoint::set_aside(dir);
        eprintln!(
            "warning: skipping checkpoint {}: {why}{}",
            dir.display(),
            aside.map(|p| format!(" (moved to {})", p.display())).unwrap_or_default()
        );
    }
    let (net, optimizer, scheduler, state) = checkpoint::load(&latest, model.net, optimizer, scheduler)?;
    let model = TrainingModel { net, ..model };
    let rng = state.rng.restore().map_err(|e| TrainerError::checkpoint(&latest, e.into()))?;
    eprintln!("resuming from {} (step {}, epoch {})", latest.display(), state.step, state.epoch + 1);
    Ok(Continued { model, optimizer, scheduler, state, rng })
}
