//! The trainer's error types: [`TrainerError`], whose messages name the file and the field, the typed problems
//! it carries ([`CheckpointError`], [`DataMismatch`], [`BadSampleError`], [`BatchError`]), and the [`FieldError`]
//! of a config value (without its file, which the loader adds).

use std::path::{Path, PathBuf};

/// Everything that can stop a training run or a trainer command.
#[derive(Debug, thiserror::Error)]
pub enum TrainerError {
    /// A config value is out of range or inconsistent.
    #[error("{file}: `{field}` {message}")]
    InvalidField {
        /// The recipe file (or where the value came from).
        file: String,
        /// Dotted path of the field, e.g. `optim.lr`.
        field: String,
        /// What is wrong, phrased to follow the field name.
        message: String,
    },
    /// A config file is not valid TOML or has unknown/mistyped keys.
    #[error("{file}: {source}")]
    ConfigSyntax {
        /// The recipe file.
        file: String,
        /// The TOML parser's error (line, column, the key).
        source: toml::de::Error,
    },
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A checkpoint is missing, damaged or does not fit the model.
    #[error("checkpoint {}: {problem}", path.display())]
    Checkpoint {
        /// The checkpoint folder or file.
        path: PathBuf,
        /// What is wrong with it.
        problem: CheckpointError,
    },
    /// A checkpoint could not be saved; the checkpoints already there are untouched.
    #[error("{source}{}", intact.as_ref().map(|p| format!("; the previous checkpoint {} is intact", p.display())).unwrap_or_default())]
    NotSaved {
        /// Why the save failed.
        source: Box<TrainerError>,
        /// The newest checkpoint that is still there, if any.
        intact: Option<PathBuf>,
    },
    /// Exported weights could not be written.
    #[error("{}: weights not written: {source}", path.display())]
    Export {
        /// The `.safetensors` file asked for.
        path: PathBuf,
        /// burn's reason.
        source: burn::store::SafetensorsStoreError,
    },
    /// `--config NAME` names no file.
    #[error("config {}: no such file (also looked for {} and {})", arg.display(), in_configs.display(), with_ext.display())]
    ConfigNotFound {
        /// The `--config` value as given.
        arg: PathBuf,
        /// The same name under `configs/`.
        in_configs: PathBuf,
        /// That path with `.toml` added.
        with_ext: PathBuf,
    },
    /// The data crate could not provide a sample or a batch.
    #[error("data: {0}")]
    Data(#[from] data::DataError),
    /// A batch the network cannot train or validate on.
    #[error("data: {0}")]
    Batch(#[from] BatchError),
    /// The data of a run do not fit its recipe.
    #[error("data: {0}")]
    DataMismatch(#[from] DataMismatch),
    /// The network could not be built from the recipe.
    #[error(transparent)]
    Model(#[from] model::ModelError),
    /// The frozen DFM's weights could not be loaded.
    #[error(transparent)]
    Dfm(#[from] model::dfm::DfmError),
    /// Exported weights (`run.init_from`) that do not fit the network.
    #[error(transparent)]
    Weights(#[from] runtime::WeightsError),
    /// The backend of `--backend` or `run.backend` cannot be used.
    #[error("{0}")]
    Backend(#[from] runtime::BackendError),
    /// burn-train's multi-device step failed.
    #[error("multi-device step: {0}")]
    MultiDevice(#[from] burn::train::train::MultiDeviceStepError),
    /// The TensorBoard log could not be written (or read back).
    #[error(transparent)]
    Tensorboard(#[from] crate::run_dir::tensorboard::TensorboardError),
    /// A JSON file of the trainer could not be written or read.
    #[error("{}: {source}", path.display())]
    Json {
        /// The JSON file.
        path: PathBuf,
        /// serde_json's error.
        source: serde_json::Error,
    },
    /// Too many batches in a row gave a NaN/inf loss or gradient.
    #[error(
        "training aborted at step {step}: {count} non-finite losses or gradients (limit `checkpoint.max_nonfinite` = {limit})"
    )]
    NonFinite {
        /// The optimizer step at which the run stopped.
        step: u64,
        /// Non-finite batches in a row.
        count: usize,
        /// `checkpoint.max_nonfinite`.
        limit: usize,
    },
    /// Another trainer holds the run directory's lock.
    #[error(
        "{}: the run directory is in use by another trainer (PID {pid} on {host}); one trainer per run directory: \
         wait for it or stop it (if no such trainer runs, delete the lock file)",
        path.display()
    )]
    Locked {
        /// The lock file.
        path: PathBuf,
        /// The process id of the trainer that holds it.
        pid: u32,
        /// The host it runs on.
        host: String,
    },
    /// A run-directory lock file that is not one.
    #[error("{}: not a trainer lock ({source}); delete it if no trainer runs in this directory", path.display())]
    NotALock {
        /// The lock file.
        path: PathBuf,
        /// Why its content is not a lock record.
        source: serde_json::Error,
    },
    /// The lock was taken by another trainer each time a stale one was removed.
    #[error("{}: another trainer keeps taking this lock", path.display())]
    LockContended {
        /// The lock file.
        path: PathBuf,
    },
    /// A training sample failed to load (`data.on_bad_sample = "stop"`), or too many did (`"skip"`), or a
    /// held-out one did.
    #[error(transparent)]
    BadSample(Box<BadSampleError>),
    /// The background loader stopped before its last batch, or one of its threads panicked.
    #[error("the sample loader {0}")]
    Loader(LoaderFault),
}

impl TrainerError {
    /// An I/O error on `path`.
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io { path: path.to_path_buf(), source }
    }

    /// A checkpoint error on `path`.
    pub fn checkpoint(path: &Path, problem: CheckpointError) -> Self {
        Self::Checkpoint { path: path.to_path_buf(), problem }
    }

    /// The checkpoint problem, when this is one.
    pub fn checkpoint_problem(&self) -> Option<&CheckpointError> {
        match self {
            Self::Checkpoint { problem, .. } => Some(problem),
            Self::NotSaved { source, .. } => source.checkpoint_problem(),
            _ => None,
        }
    }
}

impl From<BadSampleError> for TrainerError {
    fn from(e: BadSampleError) -> Self {
        Self::BadSample(Box::new(e))
    }
}

/// What is wrong with a checkpoint (the file or folder is named by [`TrainerError::Checkpoint`]).
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// A `--checkpoint`/`--run`/`run.init_from` path that names no checkpoint.
    #[error("is neither a checkpoint folder nor a run directory with checkpoints")]
    NotACheckpoint,
    /// A `checkpoints/` folder without step checkpoints.
    #[error("holds no checkpoint")]
    Empty,
    /// `--resume` of a run directory that has no checkpoint yet.
    #[error("has no checkpoint to resume from")]
    NothingToResume,
    /// Every step checkpoint failed its checks; each fault names its file.
    #[error("no checkpoint passes its checks: {}", join(faults))]
    NoneGood {
        /// Each checkpoint's fault, newest first.
        faults: Vec<TrainerError>,
    },
    /// An exported SafeTensors file where a training run or checkpoint folder is expected (`trainer export`).
    #[error(
        "is an exported weights file (what `m2depth infer --checkpoint` reads); `trainer export --run` takes a run \
         directory or a checkpoint folder"
    )]
    ExportedWeights,
    /// A checkpoint folder that is not inside a run directory (whose config describes the network).
    #[error("is not inside a run directory with a {config}")]
    NotInRun {
        /// The run configuration file it looked for (`config.toml`).
        config: &'static str,
    },
    /// `state.json` has no size and SHA-256 for one of the checkpoint's files.
    #[error("state.json records no checksum of {name}")]
    NoChecksum {
        /// The file's name in the checkpoint folder.
        name: String,
    },
    /// A file of the checkpoint could not be read to check it.
    #[error("cannot be read: {0}")]
    Unreadable(std::io::Error),
    /// A file shorter or longer than `state.json` records.
    #[error("has {found} bytes, state.json records {recorded} (truncated or half-copied)")]
    Size {
        /// The file's size, bytes.
        found: u64,
        /// The size `state.json` records, bytes.
        recorded: u64,
    },
    /// A file whose content does not match the SHA-256 `state.json` records.
    #[error("fails its SHA-256 check (recorded {recorded}, found {found}): the file is corrupt")]
    Sha256 {
        /// The SHA-256 `state.json` records (hex).
        recorded: String,
        /// The file's SHA-256 (hex).
        found: String,
    },
    /// The recorded RNG position does not parse.
    #[error(transparent)]
    Rng(#[from] RngStateError),
    /// No model weights file at the path.
    #[error("no model weights here")]
    NoWeights,
    /// `state.json` is not valid JSON of a training state.
    #[error("{0}")]
    State(serde_json::Error),
    /// burn could not read a record (weights, optimizer or schedule) or apply it to the model; burn lists every
    /// missing tensor, so the message is cut after 400 characters.
    #[error("{}", shortened(.0))]
    Record(burn::store::RecordError),
    /// A file of the checkpoint could not be written (under its final name).
    #[error("not written: {0}")]
    NotWritten(WriteFailure),
}

/// Why a checkpoint file was not written.
#[derive(Debug, thiserror::Error)]
pub enum WriteFailure {
    /// burn's record writer failed.
    #[error("{0}")]
    Record(burn::store::RecordError),
    /// The file system refused (full disk, permissions).
    #[error("{0}")]
    Io(#[from] std::io::Error),
    /// The training state could not be serialized.
    #[error("{0}")]
    Json(#[from] serde_json::Error),
}

/// A recorded RNG position that does not parse.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum RngStateError {
    /// `rng.seed` is not 64 characters long (the count given).
    #[error("rng.seed must be 64 hex digits, got {0} characters")]
    SeedLength(usize),
    /// `rng.seed` holds a character that is not a hex digit.
    #[error("rng.seed: {0}")]
    Seed(std::num::ParseIntError),
    /// `rng.word_pos` is not a whole number.
    #[error("rng.word_pos: {0}")]
    WordPos(std::num::ParseIntError),
}

fn join(faults: &[TrainerError]) -> String {
    faults.iter().map(ToString::to_string).collect::<Vec<_>>().join("; ")
}

fn shortened(e: &impl std::fmt::Display) -> String {
    let message = e.to_string();
    if message.chars().count() > 400 { message.chars().take(400).collect::<String>() + " …" } else { message }
}

/// The data of a run that do not fit its recipe.
#[derive(Debug, thiserror::Error)]
pub enum DataMismatch {
    /// A synthetic split's folder without scenes, and `data.synthetic.generate_if_missing = false`.
    #[error("{} holds no synthetic scenes", root.display())]
    NoScenes {
        /// The split's folder.
        root: PathBuf,
    },
    /// Synthetic scenes generated with other settings than the recipe's (a stale folder of another recipe).
    #[error(
        "{} holds synthetic scenes generated with other settings than `[data]`/`[data.synthetic]` ask for \
         ({}, expected {}): delete the folder to regenerate it, or point `data.root` elsewhere",
        root.display(),
        describe_scenes(found),
        describe_scenes(expected)
    )]
    OtherScenes {
        /// The split's folder.
        root: PathBuf,
        /// The settings its `synth.json` records.
        found: Box<data::synth::SynthConfig>,
        /// The settings the recipe asks for.
        expected: Box<data::synth::SynthConfig>,
    },
    /// No held-out sample of a validation pass has valid ground truth.
    #[error("no validation sample among the first {checked} has valid ground truth")]
    NoValidGroundTruth {
        /// Held-out samples checked.
        checked: usize,
    },
}

fn describe_scenes(c: &data::synth::SynthConfig) -> String {
    let variety = match &c.variety {
        Some(v) => format!(", varied (fx/W {} … {})", v.f_over_w[0], v.f_over_w[1]),
        None => ", one fixed rig".to_string(),
    };
    format!("{} scenes of {}×{} with seed {}{variety}", c.scenes, c.size[0], c.size[1], c.seed)
}

/// When a bad training sample was found.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LoadStage {
    /// The start-up check of every sample's files.
    Preflight,
    /// Loading a batch for a step.
    Loading,
}

impl std::fmt::Display for LoadStage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Preflight => "pre-flight",
            Self::Loading => "loading",
        })
    }
}

/// Samples that failed to load and end the run.
#[derive(Debug, thiserror::Error)]
pub enum BadSampleError {
    /// `data.on_bad_sample = "stop"`: the first bad training sample ends the run (after a checkpoint, when the
    /// loop had started).
    #[error(
        "training sample {index} failed to load ({when}): {source}{}; {}fix or remove the file and resume \
         (`--resume {}`), or set `data.on_bad_sample = \"skip\"`",
        if *count > 1 { format!(" ({count} bad samples in all)") } else { String::new() },
        saved.as_ref().map(|p| format!("checkpoint {} saved; ", p.display())).unwrap_or_default(),
        run_dir.display()
    )]
    Stop {
        /// The sample's index in the training split.
        index: usize,
        /// Why it failed to load.
        source: data::DataError,
        /// When it was found.
        when: LoadStage,
        /// Bad samples found together with this one (itself included).
        count: usize,
        /// The checkpoint saved before stopping, when the loop had started.
        saved: Option<PathBuf>,
        /// The run directory (for the `--resume` hint).
        run_dir: PathBuf,
    },
    /// `data.on_bad_sample = "skip"` past `data.max_bad_fraction`. The first bad sample is as the run recorded
    /// it (`state.json` keeps the loader's message, possibly from before a resume).
    #[error(
        "{count} of {total} training samples failed to load ({:.2} %), more than `data.max_bad_fraction` = \
         {max_fraction}; the first: {first_error}; checkpoint {} saved",
        100.0 * *count as f64 / *total as f64,
        saved.display()
    )]
    TooMany {
        /// Bad training samples so far.
        count: usize,
        /// Training samples in all.
        total: usize,
        /// `data.max_bad_fraction`.
        max_fraction: f64,
        /// The index of the first bad sample.
        first_index: usize,
        /// The first bad sample's message.
        first_error: String,
        /// The checkpoint saved before stopping.
        saved: PathBuf,
    },
    /// The pre-flight found an unreadable held-out sample (validation cannot skip one).
    #[error(
        "pre-flight: held-out sample {index} is unreadable: {source}{} (`--no-preflight` skips this check)",
        if *count > 1 { format!(" ({count} bad held-out samples in all)") } else { String::new() }
    )]
    HeldOutPreflight {
        /// The first bad sample's index in the held-out split.
        index: usize,
        /// Why it is unreadable.
        source: data::DataError,
        /// Bad held-out samples found (itself included).
        count: usize,
    },
    /// A held-out sample failed to load during a validation pass.
    #[error("held-out sample {index} failed to load: {source}")]
    HeldOut {
        /// The sample's index in the held-out split.
        index: usize,
        /// Why it failed to load.
        source: data::DataError,
    },
}

/// How the background sample loader failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum LoaderFault {
    /// Its channel closed before the epoch's last batch arrived.
    #[error("ended before the epoch's last batch")]
    EndedEarly,
    /// One of its threads panicked.
    #[error("thread panicked")]
    Panicked,
}

/// A config value that failed validation: the dotted field name and what is wrong with it.
#[derive(Clone, Debug, PartialEq)]
pub struct FieldError {
    /// Dotted path of the field, e.g. `optim.lr`.
    pub field: String,
    /// What is wrong, phrased to follow the field name.
    pub message: String,
}

impl FieldError {
    /// A new error for `field`.
    pub fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self { field: field.into(), message: message.into() }
    }

    /// Attaches the config file's name.
    pub fn in_file(self, file: &str) -> TrainerError {
        TrainerError::InvalidField { file: file.into(), field: self.field, message: self.message }
    }
}

/// Why a batch cannot be used at all: it stops the run.
#[derive(Debug, thiserror::Error)]
pub enum BatchError {
    /// The batch violates the network's input contract (shapes, depth range, prior).
    #[error("the network refused batch {batch}: {source}")]
    Refused {
        /// The batch's samples (scan and reference of each).
        batch: String,
        /// What the network refused.
        source: model::ModelError,
    },
    /// A training or validation batch without ground-truth depth and masks for the four stages.
    #[error("batch {batch} has no ground-truth depth")]
    NoGroundTruth {
        /// The batch's samples (scan and reference of each).
        batch: String,
    },
}
