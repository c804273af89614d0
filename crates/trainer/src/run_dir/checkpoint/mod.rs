//! Run-directory checkpoints: model, optimizer, schedule, step counters and RNG state, written atomically.
//!
//! Layout: `RUN_DIR/checkpoints/step-000001234/{model.bpk, optimizer.bpk, scheduler.bpk, state.json}` (the latest
//! `keep_last` are kept) and `RUN_DIR/checkpoints/best/` (the best by validation). A checkpoint is written into a
//! temporary folder, flushed to disk, and renamed into place, so a crash never leaves a half-written checkpoint
//! under a final name; a write that fails (full disk, refused write) removes the temporary folder and leaves the
//! previous checkpoints as they were.
//!
//! Integrity: `state.json` records the size and SHA-256 of each of the other files (`files`), and every load
//! verifies them ([`verify`]). A truncated, bit-flipped or half-copied checkpoint is refused naming the file and
//! the mismatch; `--resume` then falls back to the newest good one ([`CheckpointDir::newest_good`]).

use std::collections::BTreeMap;
use std::fs::{self, File};
use std::io::Read;
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::optim::lr_scheduler::LrSchedulerRecord;
use burn::optim::lr_scheduler::module_lr_scheduler::ModuleLrScheduler;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

pub use crate::error::RngStateError;
use crate::error::{CheckpointError, TrainerError, WriteFailure};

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
    pub fn restore(&self) -> Result<ChaCha8Rng, RngStateError> {
        use rand_chacha::rand_core::SeedableRng;
        if self.seed.len() != 64 || !self.seed.is_ascii() {
            return Err(RngStateError::SeedLength(self.seed.len()));
        }
        let mut seed = [0u8; 32];
        for (i, b) in seed.iter_mut().enumerate() {
            *b = u8::from_str_radix(&self.seed[2 * i..2 * i + 2], 16).map_err(RngStateError::Seed)?;
        }
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(self.word_pos.parse::<u128>().map_err(RngStateError::WordPos)?);
        Ok(rng)
    }
}

/// Size and SHA-256 of one file of a checkpoint, as recorded in its `state.json`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileSum {
    /// Length in bytes.
    pub bytes: u64,
    /// SHA-256 of the content, lower-case hex.
    pub sha256: String,
}

/// Size and SHA-256 of a file (what `sha256sum` prints).
pub fn file_sum(path: &Path) -> std::io::Result<FileSum> {
    let mut file = File::open(path)?;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut bytes = 0u64;
    loop {
        let n = file.read(&mut buf)?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
        bytes += n as u64;
    }
    let sha256 = hasher.finalize().iter().map(|b| format!("{b:02x}")).collect();
    Ok(FileSum { bytes, sha256 })
}

/// A training sample that failed to load (`data.on_bad_sample = "skip"`), counted once per run.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct BadSample {
    /// Its index in the training split.
    pub index: usize,
    /// The file at fault, when the error names one.
    pub file: Option<PathBuf>,
    /// The loader's message.
    pub error: String,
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
    /// Training samples that failed to load and are skipped (`data.on_bad_sample = "skip"`).
    #[serde(default)]
    pub bad_samples: Vec<BadSample>,
    /// Size and SHA-256 of the checkpoint's other files, by file name (checked on load; absent in checkpoints
    /// written before checksums were recorded, which load unverified).
    #[serde(default)]
    pub files: BTreeMap<String, FileSum>,
}

impl TrainState {
    /// The state of a run before its first step, with the trainer's RNG `rng`.
    pub fn fresh(rng: &ChaCha8Rng) -> Self {
        Self {
            step: 0,
            epoch: 0,
            batches_in_epoch: 0,
            samples_seen: 0,
            rng: RngState::capture(rng),
            consecutive_nonfinite: 0,
            skipped_total: 0,
            best: None,
            initial_val: None,
            last_val: None,
            bad_samples: Vec::new(),
            files: BTreeMap::new(),
        }
    }
}

fn rec_err(path: &Path, e: burn::store::RecordError) -> TrainerError {
    TrainerError::checkpoint(path, CheckpointError::Record(e))
}

/// Checkpoint folders that failed their checks, each with the reason.
pub type Skipped = Vec<(PathBuf, TrainerError)>;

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

    /// Writes a checkpoint named `name` atomically (replacing one of that name) and returns its folder. On a
    /// failed write the error names the file (under its final name) and the reason, the temporary folder is
    /// removed, and the checkpoints already there are untouched.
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
        let dest = self.root.join(name);
        let _ = fs::remove_dir_all(&tmp);
        if let Err(e) = write_checkpoint(&tmp, &dest, model, optimizer, scheduler, state) {
            let _ = fs::remove_dir_all(&tmp);
            return Err(e);
        }
        // A checkpoint of that name is set aside as `.NAME.old-PID` while the new one moves in (what
        // `clean_leftovers` puts back after a kill in between), and put back at once if the move fails.
        common::atomic::replace_dir(&tmp, &dest).map_err(|e| TrainerError::io(&e.path, e.source))?;
        Ok(dest)
    }

    /// Removes what a killed writer left in `checkpoints/` (`.NAME.tmp-PID` folders) and puts back a
    /// `.NAME.old-PID` checkpoint whose replacement never arrived. Only the holder of the run's lock calls it.
    pub fn clean_leftovers(&self) -> Vec<String> {
        let mut done = Vec::new();
        for entry in fs::read_dir(&self.root).into_iter().flatten().flatten() {
            let file = entry.file_name().to_string_lossy().into_owned();
            let Some(rest) = file.strip_prefix('.') else { continue };
            if rest.contains(".tmp-") {
                if fs::remove_dir_all(entry.path()).is_ok() {
                    done.push(format!("removed the unfinished checkpoint {}", entry.path().display()));
                }
            } else if let Some((name, _)) = rest.split_once(".old-") {
                let dest = self.root.join(name);
                let action = if dest.exists() {
                    fs::remove_dir_all(entry.path()).map(|_| "removed the replaced checkpoint")
                } else {
                    fs::rename(entry.path(), &dest).map(|_| "restored the checkpoint")
                };
                if let Ok(what) = action {
                    done.push(format!("{what} {}", entry.path().display()));
                }
            }
        }
        done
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
                e.path().is_dir().then(|| (step, e.path()))
            })
            .collect();
        found.sort();
        found
    }

    /// The newest step checkpoint.
    pub fn latest(&self) -> Option<PathBuf> {
        self.steps().pop().map(|(_, p)| p)
    }

    /// The newest step checkpoint that passes [`verify`], with its state, and the newer ones that failed (each
    /// with the reason); `Err` naming every checkpoint and its fault when none is good.
    pub fn newest_good(&self) -> Result<(PathBuf, TrainState, Skipped), TrainerError> {
        let mut skipped = Vec::new();
        for (_, dir) in self.steps().into_iter().rev() {
            match verify(&dir) {
                Ok(state) => return Ok((dir, state, skipped)),
                Err(e) => skipped.push((dir, e)),
            }
        }
        if skipped.is_empty() {
            return Err(TrainerError::checkpoint(&self.root, CheckpointError::Empty));
        }
        let faults = skipped.into_iter().map(|(_, why)| why).collect();
        Err(TrainerError::checkpoint(&self.root, CheckpointError::NoneGood { faults }))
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
    serde_json::from_str(&text).map_err(|e| TrainerError::checkpoint(&path, CheckpointError::State(e)))
}

/// Checks `names` of a checkpoint folder against the sizes and SHA-256 sums its `state.json` records.
pub fn verify_files(dir: &Path, state: &TrainState, names: &[&str]) -> Result<(), TrainerError> {
    if state.files.is_empty() {
        // Written before checksums were recorded: nothing to compare with.
        return Ok(());
    }
    for &name in names {
        let path = dir.join(name);
        let Some(expected) = state.files.get(name) else {
            return Err(TrainerError::checkpoint(dir, CheckpointError::NoChecksum { name: name.into() }));
        };
        let found = file_sum(&path).map_err(|e| TrainerError::checkpoint(&path, CheckpointError::Unreadable(e)))?;
        if found.bytes != expected.bytes {
            let problem = CheckpointError::Size { found: found.bytes, recorded: expected.bytes };
            return Err(TrainerError::checkpoint(&path, problem));
        }
        if found.sha256 != expected.sha256 {
            let problem = CheckpointError::Sha256 { recorded: expected.sha256.clone(), found: found.sha256 };
            return Err(TrainerError::checkpoint(&path, problem));
        }
    }
    Ok(())
}

/// Reads `state.json` and checks every file of the checkpoint against it (see [`verify_files`]).
pub fn verify(dir: &Path) -> Result<TrainState, TrainerError> {
    let state = read_state(dir)?;
    verify_files(dir, &state, &[MODEL_FILE, OPTIMIZER_FILE, SCHEDULER_FILE])?;
    state.rng.restore().map_err(|e| TrainerError::checkpoint(&dir.join(STATE_FILE), e.into()))?;
    Ok(state)
}

/// Loads a checkpoint folder into freshly built training objects (the model keeps its structure; weights,
/// parameter ids, optimizer moments and the schedule position come from the files).
pub fn load<M: Module>(
    dir: &Path,
    model: M,
    optimizer: ModuleOptimizer,
    scheduler: ModuleLrScheduler,
) -> Result<(M, ModuleOptimizer, ModuleLrScheduler, TrainState), TrainerError> {
    let state = verify(dir)?;
    let model = load_model_unverified(&dir.join(MODEL_FILE), model)?;
    let optim_path = dir.join(OPTIMIZER_FILE);
    let optimizer = optimizer.load(&optim_path).map_err(|e| rec_err(&optim_path, e))?;
    let sched_path = dir.join(SCHEDULER_FILE);
    let record = LrSchedulerRecord::load(&sched_path).map_err(|e| rec_err(&sched_path, e))?;
    Ok((model, optimizer, scheduler.load_record(record), state))
}

/// Loads only the weights of a checkpoint folder (or of a `.bpk` file); inside a checkpoint folder with a
/// `state.json`, the weights are first checked against its checksum.
pub fn load_model<M: Module>(path: &Path, model: M) -> Result<M, TrainerError> {
    let file = if path.is_dir() { path.join(MODEL_FILE) } else { path.to_path_buf() };
    if let Some(dir) = file.parent()
        && file.file_name().is_some_and(|n| n == MODEL_FILE)
        && dir.join(STATE_FILE).is_file()
    {
        verify_files(dir, &read_state(dir)?, &[MODEL_FILE])?;
    }
    load_model_unverified(&file, model)
}

fn load_model_unverified<M: Module>(file: &Path, model: M) -> Result<M, TrainerError> {
    if !file.is_file() {
        return Err(TrainerError::checkpoint(file, CheckpointError::NoWeights));
    }
    model.try_load_file(file).map_err(|e| rec_err(file, e))
}

/// Writes the files of a checkpoint into `tmp` (`dest` is its final folder, named in errors), the state last with
/// the checksums of the others, each file flushed to disk.
fn write_checkpoint<M: Module>(
    tmp: &Path,
    dest: &Path,
    model: &M,
    optimizer: &ModuleOptimizer,
    scheduler: &ModuleLrScheduler,
    state: &TrainState,
) -> Result<(), TrainerError> {
    fs::create_dir_all(tmp).map_err(|e| TrainerError::io(tmp, e))?;
    // A failure names the file under its final name (what the user looks for) with the reason.
    let fail = |name: &str, e: WriteFailure| TrainerError::checkpoint(&dest.join(name), CheckpointError::NotWritten(e));
    let check = |name: &str| -> Result<(), TrainerError> {
        if let Some(e) = common::atomic::injected_failure(&dest.join(name)) {
            // As a disk that fills up mid-file: half of the file is there.
            let path = tmp.join(name);
            let len = fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
            let _ = fs::OpenOptions::new().write(true).open(&path).and_then(|f| f.set_len(len / 2));
            return Err(fail(name, e.into()));
        }
        Ok(())
    };
    let record = |name: &'static str| move |e| fail(name, WriteFailure::Record(e));
    model.clone().save_file(tmp.join(MODEL_FILE)).map_err(record(MODEL_FILE))?;
    check(MODEL_FILE)?;
    optimizer.save(tmp.join(OPTIMIZER_FILE)).map_err(record(OPTIMIZER_FILE))?;
    check(OPTIMIZER_FILE)?;
    scheduler.to_record().save(tmp.join(SCHEDULER_FILE)).map_err(record(SCHEDULER_FILE))?;
    check(SCHEDULER_FILE)?;
    let mut state = state.clone();
    state.files.clear();
    for name in [MODEL_FILE, OPTIMIZER_FILE, SCHEDULER_FILE] {
        let path = tmp.join(name);
        File::open(&path).and_then(|f| f.sync_all()).map_err(|e| fail(name, e.into()))?;
        state.files.insert(name.into(), file_sum(&path).map_err(|e| fail(name, e.into()))?);
    }
    let state_path = tmp.join(STATE_FILE);
    let json = serde_json::to_string_pretty(&state).map_err(|e| fail(STATE_FILE, e.into()))?;
    fs::write(&state_path, json).map_err(|e| fail(STATE_FILE, e.into()))?;
    check(STATE_FILE)?;
    File::open(&state_path).and_then(|f| f.sync_all()).map_err(|e| fail(STATE_FILE, e.into()))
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
    CheckpointDir::new(path).latest().ok_or_else(|| TrainerError::checkpoint(path, CheckpointError::NotACheckpoint))
}

/// Renames a checkpoint folder that failed its checks to `NAME.corrupt-SECONDS` beside it (kept for a look,
/// out of the way of the step list and of pruning); the new path, or `None` when the rename failed.
pub fn set_aside(dir: &Path) -> Option<PathBuf> {
    let name = dir.file_name()?.to_string_lossy().into_owned();
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
    let aside = dir.with_file_name(format!("{name}.corrupt-{secs}"));
    fs::rename(dir, &aside).ok().map(|_| aside)
}

/// [`resolve`], verified: a named checkpoint must pass [`verify`]; a run directory gives its newest good
/// checkpoint and the newer ones skipped, each with the reason.
pub fn resolve_verified(path: &Path) -> Result<(PathBuf, Skipped), TrainerError> {
    let named = path.join(STATE_FILE).is_file()
        || path.parent().is_some_and(|run| {
            let dir = CheckpointDir::new(run);
            let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            dir.root.join(&name).is_dir()
                || name.parse::<u64>().is_ok_and(|s| dir.root.join(CheckpointDir::step_name(s)).is_dir())
        });
    if named {
        let dir = resolve(path)?;
        verify(&dir)?;
        return Ok((dir, Vec::new()));
    }
    let dir = CheckpointDir::new(path);
    if dir.steps().is_empty() {
        return Err(TrainerError::checkpoint(path, CheckpointError::NotACheckpoint));
    }
    let (good, _, skipped) = dir.newest_good()?;
    Ok((good, skipped))
}

#[cfg(test)]
mod tests;
