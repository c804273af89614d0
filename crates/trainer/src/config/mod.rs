//! The training config: one TOML file per recipe (`configs/*.toml`), unknown keys rejected, every number checked
//! with a message naming the field. Every key is documented in this folder: this file holds the recipe, loading
//! and `[run]`, `[checkpoint]`, `[validation]`, `[logging]`; `data.rs`, `model.rs`, `optim.rs` and `loss.rs` hold
//! their sections.
//!
//! Relative paths in a config resolve against the working directory (the repository root for the commands in
//! the README). `--config NAME` that is not a file resolves to `configs/NAME` (and `configs/NAME.toml`).

use std::path::{Path, PathBuf};

use runtime::Backend;
use serde::{Deserialize, Serialize};

use crate::error::{FieldError, TrainerError};

pub mod data;
pub mod loss;
pub mod model;
pub mod optim;

pub use ::model::M2DepthConfig;
pub use ::model::dfm::PriorSource;
pub use data::{BadSamplePolicy, DataConfig, DatasetKind};
pub use loss::{LossConfig, MutualForm};
pub use optim::{OptimConfig, OptimizerKind, ScheduleConfig, ScheduleKind};

/// The embedded default recipe (`configs/quickstart.toml`).
pub const QUICKSTART_TOML: &str = include_str!("../../../../configs/quickstart.toml");

common::settings! {
/// A whole training recipe.
pub struct TrainConfig {
    /// Run identity, backend and devices.
    pub run: RunConfig => with_run,
    /// Which dataset, at which size.
    pub data: DataConfig => with_data,
    /// The network's configuration, `model::M2DepthConfig` itself (every field: `configs/reference.toml`).
    pub model: M2DepthConfig = Default::default() => with_model,
    /// Loss weights and forms (paper §III-C).
    pub loss: LossConfig = Default::default() => with_loss,
    /// Optimizer, schedule, epochs, batch size.
    pub optim: OptimConfig => with_optim,
    /// Checkpoint cadence and retention.
    pub checkpoint: CheckpointConfig = Default::default() => with_checkpoint,
    /// Held-out evaluation.
    pub validation: ValidationConfig = Default::default() => with_validation,
    /// TensorBoard and console output.
    pub logging: LoggingConfig = Default::default() => with_logging,
}
}

common::settings! {
/// `[run]`.
pub struct RunConfig {
    /// Run name; the run directory is `<out_dir>/<name>`.
    pub name: String => with_name,
    /// Folder that holds run directories.
    pub out_dir: PathBuf = default_out_dir() => with_out_dir,
    /// Seed of every random choice (initial weights, shuffling, augmentation, L_ord pairs).
    pub seed: u64 = Default::default() => with_seed,
    /// Compute backend: `flex`, `ndarray`, `wgpu` or `cuda` (overridden by `--backend`).
    pub backend: Backend = Default::default() => with_backend,
    /// Device indices of the backend; more than one trains data-parallel (see `parallel`).
    pub devices: Vec<usize> = default_devices() => with_devices,
    /// Multi-device strategy: `multi` (burn-train's multi-device step: one worker per device, gradients summed
    /// on the first device; any backend, several CUDA GPUs included). `ddp` is refused, see [`ParallelMode::Ddp`].
    pub parallel: ParallelMode = Default::default() => with_parallel,
    /// Recompute the memory-bound activations in the backward pass instead of keeping them (burn's balanced
    /// gradient checkpointing): less peak memory, more time per step, the same gradients.
    pub gradient_checkpointing: bool = Default::default() => with_gradient_checkpointing,
    /// Run MDR without autodiff in the forward pass and rebuild one iteration's graph at a time in the backward
    /// pass (`model::recompute`): the same gradients, far less peak memory (MDR's K iterations per stage hold
    /// most of a step's graph), MDR's forward run twice. Not together with `gradient_checkpointing`.
    pub mdr_recompute: bool = Default::default() => with_mdr_recompute,
    /// Start from this checkpoint's weights (a run directory, a step directory or a `.bpk`/`.safetensors`
    /// model file); the optimizer and schedule start fresh. The BlendedMVS recipe fine-tunes from DTU this way.
    pub init_from: Option<PathBuf> = Default::default() => with_init_from,
}
}

fn default_out_dir() -> PathBuf {
    PathBuf::from("runs")
}

fn default_devices() -> Vec<usize> {
    vec![0]
}

/// How several devices share a step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ParallelMode {
    /// burn-train's `MultiDevicesTrainStep`: one worker thread per device, gradients summed on device 0.
    #[default]
    Multi,
    /// burn's distributed data parallel (`ExecutionStrategy::ddp`: parameters marked distributed, gradients
    /// all-reduced inside backward). Not available in this trainer: burn 0.22 implements the all-reduce only on
    /// CubeCL/CUDA (NCCL; left unimplemented on flex and ndarray) and drives it from its own `Learner`, whose
    /// checkpoints are per epoch; no multi-GPU machine was at hand to build and verify a step-level DDP loop, so
    /// the recipe is refused with that reason rather than run untested.
    Ddp,
}

common::settings! {
/// `[checkpoint]`.
pub struct CheckpointConfig {
    /// Save every this many optimizer steps (0 = only at epoch ends and at the end of the run).
    pub every_steps: u64 = 1000 => with_every_steps,
    /// Step checkpoints kept (the oldest are deleted); the best-by-validation one is kept besides.
    pub keep_last: usize = 3 => with_keep_last,
    /// Consecutive batches with a NaN/inf loss or gradient that are skipped before the run aborts.
    pub max_nonfinite: usize = 20 => with_max_nonfinite,
}
}

common::settings! {
/// `[validation]`.
pub struct ValidationConfig {
    /// Validate every this many optimizer steps (0 = only at epoch ends).
    pub every_steps: u64 = 0 => with_every_steps,
    /// Held-out samples evaluated (0 = the whole validation split).
    pub samples: usize = 0 => with_samples,
    /// Evaluate once before the first step (the `initial_val` of `summary.json`).
    pub at_start: bool = true => with_at_start,
    /// Metric that picks the best checkpoint: `absrel` (lower is better), `mae` (lower) or `inlier_1.03` (higher).
    pub best_metric: BestMetric = BestMetric::Absrel => with_best_metric,
    /// Before each validation, recompute every BatchNorm's running statistics at the current weights as the mean
    /// over this many training samples ("precise BN", `trainer::validation::batch_norm`; 0 = keep training's running
    /// averages). The checkpoints saved after a validation carry the recomputed statistics.
    pub batch_norm_samples: usize = 0 => with_batch_norm_samples,
}
}

/// The validation metric that ranks checkpoints.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum BestMetric {
    /// Final-stage abs-rel (lower is better).
    #[default]
    #[serde(rename = "absrel")]
    Absrel,
    /// Final-stage MAE (lower is better).
    #[serde(rename = "mae")]
    Mae,
    /// Final-stage inlier ratio at 1.03 (higher is better).
    #[serde(rename = "inlier_1.03")]
    Inlier,
}

common::settings! {
/// `[logging]`.
pub struct LoggingConfig {
    /// Write TensorBoard event files to `<run dir>/tensorboard`.
    pub tensorboard: bool = true => with_tensorboard,
    /// Log scalars every this many optimizer steps.
    pub scalar_every: u64 = 10 => with_scalar_every,
    /// Log images (reference, GT, prediction, confidence, D_mono before/after MDR) every this many steps
    /// (0 = only at validations).
    pub image_every: u64 = 500 => with_image_every,
    /// Console output: `auto` (progress bars on a terminal, log lines otherwise), `bar` or `plain`.
    pub progress: ProgressMode = ProgressMode::Auto => with_progress,
}
}

/// Console output style.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ProgressMode {
    /// Bars when stdout is a terminal, plain lines otherwise.
    #[default]
    Auto,
    /// Always bars.
    Bar,
    /// Always plain lines.
    Plain,
}

impl TrainConfig {
    /// Parses TOML; `file` names the source in messages. An `extends = "base.toml"` key (resolved against
    /// `base_dir`) merges this text over the base recipe: tables merge key by key, other values replace.
    pub fn from_toml_in(text: &str, file: &str, base_dir: &Path) -> Result<Self, TrainerError> {
        let table = load_table(text, file, base_dir, 0)?;
        let config = Self::from_table(table, file)?;
        config.validate().map_err(|e| e.in_file(file))?;
        Ok(config)
    }

    /// A resolved recipe (no `extends`, e.g. a run directory's `config.toml`) parsed without the value checks:
    /// old `[model]` keys upgraded, unknown keys refused.
    pub fn from_toml_unchecked(text: &str, file: &str) -> Result<Self, TrainerError> {
        let mut table: toml::Table =
            toml::from_str(text).map_err(|source| TrainerError::ConfigSyntax { file: file.into(), source })?;
        model::upgrade_legacy_keys(&mut table);
        Self::from_table(table, file)
    }

    fn from_table(table: toml::Table, file: &str) -> Result<Self, TrainerError> {
        let mut config: Self = toml::Value::Table(table)
            .try_into()
            .map_err(|source: toml::de::Error| TrainerError::ConfigSyntax { file: file.into(), source })?;
        // The frozen DFM only where something reads it (side-view attention, or D_mono from the DFM): the network
        // a recipe builds is its `[model]` as loaded, and that is what config.toml and an export record.
        if !model::needs_dfm(&config.model) {
            config.model.dfm = None;
        }
        Ok(config)
    }

    /// Warnings about the recipe that do not stop a run (see [`model::warnings`]).
    pub fn warnings(&self) -> Vec<String> {
        model::warnings(&self.model)
    }

    /// [`from_toml_in`](Self::from_toml_in) with `extends` resolved against the working directory.
    pub fn from_toml(text: &str, file: &str) -> Result<Self, TrainerError> {
        Self::from_toml_in(text, file, Path::new("."))
    }

    /// Reads and validates a config file (`extends` resolves against the file's folder).
    pub fn load(path: &Path) -> Result<Self, TrainerError> {
        let text = std::fs::read_to_string(path).map_err(|e| TrainerError::io(path, e))?;
        let dir = path.parent().unwrap_or(Path::new("."));
        Self::from_toml_in(&text, &path.display().to_string(), dir)
    }

    /// The recipe at `path` resolved (`extends` applied, old keys upgraded, every default filled in) but not
    /// checked against the disk: what `trainer --print-config` prints, so it never touches a dataset.
    pub fn resolve(path: &Path) -> Result<Self, TrainerError> {
        let text = std::fs::read_to_string(path).map_err(|e| TrainerError::io(path, e))?;
        let file = path.display().to_string();
        Self::from_table(load_table(&text, &file, path.parent().unwrap_or(Path::new(".")), 0)?, &file)
    }

    /// The recipe as TOML (what a run directory's `config.toml` holds).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a TrainConfig always serialises")
    }

    /// The embedded quickstart recipe.
    pub fn quickstart() -> Self {
        Self::from_toml(QUICKSTART_TOML, "configs/quickstart.toml (embedded)")
            .expect("the embedded quickstart config is valid")
    }

    /// `<out_dir>/<name>`.
    pub fn run_dir(&self) -> PathBuf {
        self.run.out_dir.join(&self.run.name)
    }

    /// Checks every field (and that dataset paths exist); the first problem found is returned.
    pub fn validate(&self) -> Result<(), FieldError> {
        let r = &self.run;
        if r.name.trim().is_empty() || r.name.contains(['/', '\\']) {
            return Err(FieldError::new("run.name", format!("must be a non-empty folder name, got {:?}", r.name)));
        }
        if r.devices.is_empty() {
            return Err(FieldError::new("run.devices", "must list at least one device index"));
        }
        if !r.backend.is_compiled() {
            return Err(FieldError::new(
                "run.backend",
                format!("`{}` is not compiled into this build (rebuild with `--features cuda`)", r.backend),
            ));
        }
        if r.parallel == ParallelMode::Ddp {
            return Err(FieldError::new(
                "run.parallel",
                "`ddp` is not available in this trainer (burn's all-reduce exists only on CUDA/NCCL, inside its own Learner); \
                 use `multi`, burn-train's multi-device step, which also trains on several CUDA GPUs",
            ));
        }
        if r.mdr_recompute && r.gradient_checkpointing {
            return Err(FieldError::new(
                "run.mdr_recompute",
                "cannot be combined with run.gradient_checkpointing (both recompute in the backward pass; \
                 mdr_recompute saves more): switch one off",
            ));
        }
        if r.mdr_recompute && self.model.mdr.is_some() && self.loss.lambda_mut == 0.0 {
            return Err(FieldError::new(
                "run.mdr_recompute",
                "needs loss.lambda_mut > 0: without L_mut no gradient reaches MDR's iterates, there is nothing to \
                 recompute, and burn would keep the unconsumed graph (see model::recompute); switch it off",
            ));
        }
        if let Some(p) = &r.init_from
            && !p.exists()
        {
            return Err(FieldError::new("run.init_from", format!("{} does not exist", p.display())));
        }
        self.data.validate()?;
        model::validate(&self.model)?;
        self.loss.validate()?;
        self.optim.validate()?;
        let c = &self.checkpoint;
        if c.keep_last == 0 {
            return Err(FieldError::new(
                "checkpoint.keep_last",
                "must be ≥ 1 (the latest checkpoint is what --resume continues from)",
            ));
        }
        if c.max_nonfinite == 0 {
            return Err(FieldError::new("checkpoint.max_nonfinite", "must be ≥ 1"));
        }
        if self.logging.scalar_every == 0 {
            return Err(FieldError::new("logging.scalar_every", "must be ≥ 1"));
        }
        Ok(())
    }
}

/// Parses `text` into a table, merging it over the recipe its `extends` key names.
fn load_table(text: &str, file: &str, base_dir: &Path, depth: usize) -> Result<toml::Table, TrainerError> {
    let mut table: toml::Table =
        toml::from_str(text).map_err(|source| TrainerError::ConfigSyntax { file: file.into(), source })?;
    model::upgrade_legacy_keys(&mut table);
    let Some(parent) = table.remove("extends") else {
        return Ok(table);
    };
    let Some(parent) = parent.as_str() else {
        return Err(TrainerError::InvalidField {
            file: file.into(),
            field: "extends".into(),
            message: "must be a file name".into(),
        });
    };
    if depth >= 8 {
        return Err(TrainerError::InvalidField {
            file: file.into(),
            field: "extends".into(),
            message: "chains more than 8 recipes (a cycle?)".into(),
        });
    }
    let path = base_dir.join(parent);
    let parent_text = std::fs::read_to_string(&path).map_err(|e| TrainerError::io(&path, e))?;
    let mut base =
        load_table(&parent_text, &path.display().to_string(), path.parent().unwrap_or(Path::new(".")), depth + 1)?;
    merge(&mut base, table);
    Ok(base)
}

/// Recursive table merge: `over`'s tables merge into `base`'s, everything else replaces, except that `true` over a
/// table keeps the table (an optional part switched on keeps the base recipe's settings of it).
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (Some(toml::Value::Table(_)), toml::Value::Boolean(true)) => {}
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

/// Resolves `--config` against the working directory: an existing file, else `configs/<name>`, else
/// `configs/<name>.toml`.
pub fn resolve_config_path(arg: &Path) -> Result<PathBuf, TrainerError> {
    resolve_config_in(Path::new("."), arg)
}

/// [`resolve_config_path`] against `base` instead of the working directory; the result is relative to `base`
/// when `arg` is.
pub fn resolve_config_in(base: &Path, arg: &Path) -> Result<PathBuf, TrainerError> {
    let in_configs = Path::new("configs").join(arg);
    let with_ext = in_configs.with_extension("toml");
    for candidate in [arg.to_path_buf(), in_configs.clone(), with_ext.clone()] {
        if base.join(&candidate).is_file() {
            return Ok(candidate);
        }
    }
    Err(TrainerError::ConfigNotFound { arg: arg.to_path_buf(), in_configs, with_ext })
}

#[cfg(test)]
pub(crate) mod tests;
