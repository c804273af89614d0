//! Run-directory checkpoints: model, optimizer, schedule, step counters and RNG state, written atomically.
//!
//! Layout: `RUN_DIR/checkpoints/step-000001234/{model.bpk, optimizer.bpk, scheduler.bpk, state.json}` (the latest
//! `keep_last` are kept) and `RUN_DIR/checkpoints/best/` (the best by validation). A checkpoint is written into a
//! temporary folder, flushed to disk, and renamed into place, so a crash never leaves a half-written checkpoint
//! under a final name.

use std::fs::{self, File};
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::optim::lr_scheduler::LrSchedulerRecord;
use burn::optim::lr_scheduler::module_lr_scheduler::ModuleLrScheduler;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::TrainerError;

/// Model weights file inside a checkpoint folder (burnpack).
pub const MODEL_FILE: &str = "model.bpk";
/// Optimizer state file.
pub const OPTIMIZER_FILE: &str = "optimizer.bpk";
/// Learning-rate scheduler state file.
pub const SCHEDULER_FILE: &str = "scheduler.bpk";
/// Counters, RNG and validation history.
pub const STATE_FILE: &str = "state.json";
/// The best-by-validation checkpoint's folder name.
pub const BEST: &str = "best";

/// The position of a ChaCha8 stream, enough to continue it exactly.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RngState {
    /// The 32-byte key, hex.
    pub seed: String,
    /// The stream id.
    pub stream: u64,
    /// The word position (a u128, as a decimal string for JSON).
    pub word_pos: String,
}

impl RngState {
    /// Captures `rng`'s position.
    pub fn capture(rng: &ChaCha8Rng) -> Self {
        Self {
            seed: rng.get_seed().iter().map(|b| format!("{b:02x}")).collect(),
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos().to_string(),
        }
    }

    /// Rebuilds the stream at the captured position.
    pub fn restore(&self) -> Result<ChaCha8Rng, String> {
        use rand_chacha::rand_core::SeedableRng;
        if self.seed.len() != 64 {
            return Err(format!("rng.seed must be 64 hex digits, got {}", self.seed.len()));
        }
        let mut seed = [0u8; 32];
        for (i, b) in seed.iter_mut().enumerate() {
            *b = u8::from_str_radix(&self.seed[2 * i..2 * i + 2], 16).map_err(|e| format!("rng.seed: {e}"))?;
        }
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(self.word_pos.parse::<u128>().map_err(|e| format!("rng.word_pos: {e}"))?);
        Ok(rng)
    }
}

/// The best validation result so far.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BestRecord {
    /// The ranking metric's name (`absrel`, `mae`, `inlier_1.03`).
    pub metric: String,
    /// Its value.
    pub value: f64,
    /// The optimizer step it was measured at.
    pub step: u64,
}

/// Everything besides tensors that a resumed run needs. (The checkpoint's `model.bpk` holds the network,
/// `model::M2Depth`, so `trainer export` and inference load it directly.)
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    /// Optimizer steps taken.
    pub step: u64,
    /// The current epoch (0-based).
    pub epoch: usize,
    /// Batches of the current epoch already consumed (all devices and accumulation steps together).
    pub batches_in_epoch: usize,
    /// Training samples consumed so far.
    pub samples_seen: u64,
    /// The trainer's RNG (shuffling, augmentation, L_ord pairs) after the last consumed batch.
    pub rng: RngState,
    /// Non-finite batches skipped in a row (reset by a finite step).
    pub consecutive_nonfinite: usize,
    /// Non-finite batches skipped over the whole run.
    pub skipped_total: u64,
    /// The best validation so far.
    pub best: Option<BestRecord>,
    /// The first validation of the run (before any step), as written to `summary.json`.
    pub initial_val: Option<serde_json::Value>,
    /// The latest validation.
    pub last_val: Option<serde_json::Value>,
}

fn sync_file(path: &Path) -> Result<(), TrainerError> {
    File::open(path).and_then(|f| f.sync_all()).map_err(|e| TrainerError::io(path, e))
}

fn rec_err(path: &Path, e: impl std::fmt::Display) -> TrainerError {
    // burn lists every missing tensor: keep the message readable.
    let mut message = e.to_string();
    if message.chars().count() > 400 {
        message = message.chars().take(400).collect::<String>() + " …";
    }
    TrainerError::checkpoint(path, message)
}

/// The `checkpoints/` folder of a run.
#[derive(Clone, Debug)]
pub struct CheckpointDir {
    root: PathBuf,
}

impl CheckpointDir {
    /// `RUN_DIR/checkpoints`.
    pub fn new(run_dir: &Path) -> Self {
        Self { root: run_dir.join("checkpoints") }
    }

    /// The folder name of the checkpoint after `step` optimizer steps.
    pub fn step_name(step: u64) -> String {
        format!("step-{step:09}")
    }

    /// Writes a checkpoint named `name` atomically (replacing one of that name) and returns its folder.
    pub fn save<M: Module>(
        &self,
        name: &str,
        model: &M,
        optimizer: &ModuleOptimizer,
        scheduler: &ModuleLrScheduler,
        state: &TrainState,
    ) -> Result<PathBuf, TrainerError> {
        let pid = std::process::id();
        let tmp = self.root.join(format!(".{name}.tmp-{pid}"));
        let _ = fs::remove_dir_all(&tmp);
        fs::create_dir_all(&tmp).map_err(|e| TrainerError::io(&tmp, e))?;
        let model_path = tmp.join(MODEL_FILE);
        model.clone().save_file(&model_path).map_err(|e| rec_err(&model_path, e))?;
        let optim_path = tmp.join(OPTIMIZER_FILE);
        optimizer.save(&optim_path).map_err(|e| rec_err(&optim_path, e))?;
        let sched_path = tmp.join(SCHEDULER_FILE);
        scheduler.to_record().save(&sched_path).map_err(|e| rec_err(&sched_path, e))?;
        let state_path = tmp.join(STATE_FILE);
        let json = serde_json::to_string_pretty(state).map_err(|e| rec_err(&state_path, e))?;
        fs::write(&state_path, json).map_err(|e| TrainerError::io(&state_path, e))?;
        for p in [&model_path, &optim_path, &sched_path, &state_path] {
            sync_file(p)?;
        }
        let dest = self.root.join(name);
        let old = self.root.join(format!(".{name}.old-{pid}"));
        if dest.exists() {
            fs::rename(&dest, &old).map_err(|e| TrainerError::io(&dest, e))?;
        }
        fs::rename(&tmp, &dest).map_err(|e| TrainerError::io(&dest, e))?;
        if old.exists() {
            fs::remove_dir_all(&old).map_err(|e| TrainerError::io(&old, e))?;
        }
        if let Ok(dir) = File::open(&self.root) {
            let _ = dir.sync_all();
        }
        Ok(dest)
    }

    /// Step checkpoints, oldest first.
    pub fn steps(&self) -> Vec<(u64, PathBuf)> {
        let mut found: Vec<(u64, PathBuf)> = fs::read_dir(&self.root)
            .into_iter()
            .flatten()
            .flatten()
            .filter_map(|e| {
                let name = e.file_name().to_string_lossy().into_owned();
                let step = name.strip_prefix("step-")?.parse::<u64>().ok()?;
                e.path().join(STATE_FILE).is_file().then(|| (step, e.path()))
            })
            .collect();
        found.sort();
        found
    }

    /// The newest step checkpoint.
    pub fn latest(&self) -> Option<PathBuf> {
        self.steps().pop().map(|(_, p)| p)
    }

    /// Deletes all but the newest `keep` step checkpoints.
    pub fn prune(&self, keep: usize) -> Result<(), TrainerError> {
        let steps = self.steps();
        let excess = steps.len().saturating_sub(keep);
        for (_, path) in steps.into_iter().take(excess) {
            fs::remove_dir_all(&path).map_err(|e| TrainerError::io(&path, e))?;
        }
        Ok(())
    }
}

/// Reads `state.json` of a checkpoint folder.
pub fn read_state(dir: &Path) -> Result<TrainState, TrainerError> {
    let path = dir.join(STATE_FILE);
    let text = fs::read_to_string(&path).map_err(|e| TrainerError::io(&path, e))?;
    serde_json::from_str(&text).map_err(|e| rec_err(&path, e))
}

/// Loads a checkpoint folder into freshly built training objects (the model keeps its structure; weights,
/// parameter ids, optimizer moments and the schedule position come from the files).
pub fn load<M: Module>(
    dir: &Path,
    model: M,
    optimizer: ModuleOptimizer,
    scheduler: ModuleLrScheduler,
) -> Result<(M, ModuleOptimizer, ModuleLrScheduler, TrainState), TrainerError> {
    let state = read_state(dir)?;
    let model = load_model(dir, model)?;
    let optim_path = dir.join(OPTIMIZER_FILE);
    let optimizer = optimizer.load(&optim_path).map_err(|e| rec_err(&optim_path, e))?;
    let sched_path = dir.join(SCHEDULER_FILE);
    let record = LrSchedulerRecord::load(&sched_path).map_err(|e| rec_err(&sched_path, e))?;
    Ok((model, optimizer, scheduler.load_record(record), state))
}

/// Loads only the weights of a checkpoint folder (or of a `.bpk` file).
pub fn load_model<M: Module>(path: &Path, model: M) -> Result<M, TrainerError> {
    let file = if path.is_dir() { path.join(MODEL_FILE) } else { path.to_path_buf() };
    if !file.is_file() {
        return Err(TrainerError::checkpoint(&file, "no model weights here"));
    }
    model.try_load_file(&file).map_err(|e| rec_err(&file, e))
}

/// Resolves a checkpoint argument to a checkpoint folder: a checkpoint folder itself; `RUN_DIR` (its newest step
/// checkpoint); `RUN_DIR/best`, `RUN_DIR/step-000000100` or `RUN_DIR/100` (that checkpoint of the run).
pub fn resolve(path: &Path) -> Result<PathBuf, TrainerError> {
    if path.join(STATE_FILE).is_file() {
        return Ok(path.to_path_buf());
    }
    if let (Some(run), Some(name)) = (path.parent(), path.file_name()) {
        let name = name.to_string_lossy();
        let dir = CheckpointDir::new(run);
        let mut candidates = vec![dir.root.join(name.as_ref())];
        if let Ok(step) = name.parse::<u64>() {
            candidates.push(dir.root.join(CheckpointDir::step_name(step)));
        }
        if let Some(found) = candidates.into_iter().find(|c| c.join(STATE_FILE).is_file()) {
            return Ok(found);
        }
    }
    CheckpointDir::new(path).latest().ok_or_else(|| {
        TrainerError::checkpoint(path, "is neither a checkpoint folder nor a run directory with checkpoints")
    })
}

#[cfg(test)]
mod tests;
