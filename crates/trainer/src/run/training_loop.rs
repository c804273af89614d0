//! A training run once set up (`setup.rs` builds it): its state, the epoch/step loop, and what it does between
//! steps: the optimizer update, checkpoints, validation, logging, the summary.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use burn::optim::ModuleOptimizer;
use burn::optim::lr_scheduler::module_lr_scheduler::ModuleLrScheduler;
use burn::tensor::Device;
use common::depth_metrics::DepthMetrics;
use data::MvsDataset;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use runtime::Backend;
use serde::Serialize;

use crate::config::{BadSamplePolicy, BestMetric, TrainConfig};
use crate::data_pipeline::{BadLoad, LoadFailure, Loader, Splits, chunks, epoch_order};
use crate::error::{BadSampleError, LoadStage, LoaderFault, TrainerError};
use crate::run::progress::{Progress, ProgressUpdate};
use crate::run_dir::checkpoint::{BEST, BadSample, BestRecord, CheckpointDir, RngState, TrainState};
use crate::run_dir::tensorboard::EventWriter;
use crate::step::executor::Executor;
use crate::step::nonfinite::{NonFiniteGuard, Snapshot};
use crate::step::optimizer::{clip_global_norm, global_grad_norm};
use crate::step::train_step::TrainingModel;
use crate::validation::families::{PriorMetrics, prior_metrics, versus_prior};
use crate::validation::held_out::{ValMetrics, ValPictures, validate};

/// The resolved recipe of a run, kept in its directory for `--resume` and `export`.
pub const RUN_CONFIG: &str = "config.toml";
/// The run's result file.
pub const SUMMARY: &str = "summary.json";

/// Command-line choices that are not part of the recipe.
#[derive(Clone, Debug, Default)]
pub struct RunOptions {
    /// Overrides `run.backend`.
    pub backend: Option<Backend>,
    /// Set (by Ctrl-C) to stop after the current step with a checkpoint.
    pub interrupt: Option<Arc<AtomicBool>>,
    /// Stop as if interrupted once this many optimizer steps are done (tests of resume).
    pub interrupt_after: Option<u64>,
    /// Skip the start-up check of every file of the training and validation lists (`--no-preflight`).
    pub no_preflight: bool,
}

/// What `summary.json` holds.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    /// Validation before the first step.
    pub initial_val: Option<ValMetrics>,
    /// Validation after the last step.
    pub final_val: Option<ValMetrics>,
    /// The given monocular prior on `final_val`'s pixels.
    pub final_val_prior: Option<DepthMetrics>,
    /// The same after a per-image median scale (its structure alone; `final_val.final_median_aligned` is the
    /// network's).
    pub final_val_prior_median_aligned: Option<DepthMetrics>,
    /// The transfer family (`data.synthetic.transfer_scenes`) before the first step (when `validation.at_start`).
    pub initial_transfer_val: Option<ValMetrics>,
    /// The transfer family after the last step.
    pub transfer_val: Option<ValMetrics>,
    /// The given monocular prior on `transfer_val`'s pixels.
    pub transfer_val_prior: Option<DepthMetrics>,
    /// The same after a per-image median scale.
    pub transfer_val_prior_median_aligned: Option<DepthMetrics>,
    /// Every validated family by name — `held_out`, `transfer` and each of `data.synthetic.stress_families` — with
    /// its validations before and after training and the given prior on the same pixels.
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub families: BTreeMap<String, FamilyReport>,
    /// The last checkpoint folder.
    pub checkpoint: PathBuf,
    /// The best checkpoint folder, when validation ran.
    pub best_checkpoint: Option<PathBuf>,
    /// The run directory.
    pub run_dir: PathBuf,
    /// Optimizer steps done.
    pub steps: u64,
    /// Whether the run stopped early (Ctrl-C).
    pub interrupted: bool,
    /// Batches skipped for a NaN/inf loss or gradient.
    pub skipped_batches: u64,
    /// Training samples that failed to load and were skipped (`data.on_bad_sample = "skip"`), over the run.
    pub bad_samples: u64,
    /// Their files (each once).
    pub bad_files: Vec<PathBuf>,
    /// Wall time of this invocation's training steps (validation excluded), seconds.
    pub train_seconds: f64,
    /// Optimizer steps per second over this invocation.
    pub steps_per_sec: f64,
    /// Training samples per second over this invocation.
    pub samples_per_sec: f64,
    /// Wall time of the whole invocation, seconds.
    pub wall_seconds: f64,
}

impl Summary {
    /// The given prior on the held-out split, as given and median-aligned (`None` unless both are known).
    pub fn final_prior(&self) -> Option<PriorMetrics> {
        prior_of(self.final_val_prior, self.final_val_prior_median_aligned)
    }

    /// The given prior on the transfer family, as given and median-aligned.
    pub fn transfer_prior(&self) -> Option<PriorMetrics> {
        prior_of(self.transfer_val_prior, self.transfer_val_prior_median_aligned)
    }
}

/// One validation family of `summary.json`'s `families`.
#[derive(Clone, Debug, Serialize)]
pub struct FamilyReport {
    /// Before the first step (when `validation.at_start`).
    pub initial: Option<ValMetrics>,
    /// After the last step: every stage, D_mono before and after MDR, `worse_than_prior`.
    #[serde(rename = "final")]
    pub final_val: Option<ValMetrics>,
    /// The given prior on the same pixels.
    pub prior: Option<DepthMetrics>,
    /// The same after a per-image median scale.
    pub prior_median_aligned: Option<DepthMetrics>,
}

impl FamilyReport {
    fn new(initial: Option<ValMetrics>, final_val: Option<ValMetrics>, prior: Option<PriorMetrics>) -> Self {
        Self {
            initial,
            final_val,
            prior: prior.map(|p| p.given),
            prior_median_aligned: prior.map(|p| p.median_aligned),
        }
    }

    /// The given prior, as given and median-aligned.
    pub fn prior_metrics(&self) -> Option<PriorMetrics> {
        prior_of(self.prior, self.prior_median_aligned)
    }
}

fn prior_of(given: Option<DepthMetrics>, median_aligned: Option<DepthMetrics>) -> Option<PriorMetrics> {
    given.zip(median_aligned).map(|(given, median_aligned)| PriorMetrics { given, median_aligned })
}

pub(crate) fn unique_run_dir(base: &Path) -> PathBuf {
    if !base.exists() {
        return base.to_path_buf();
    }
    let name = base.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    (1..).map(|i| base.with_file_name(format!("{name}-{i}"))).find(|p| !p.exists()).expect("an unused name")
}

fn better(metric: BestMetric, new: &ValMetrics, old: Option<&BestRecord>) -> bool {
    let value = metric_value(metric, new);
    match old {
        None => value.is_finite(),
        Some(old) => match metric {
            BestMetric::Inlier => value > old.value,
            _ => value < old.value,
        },
    }
}

fn metric_value(metric: BestMetric, m: &ValMetrics) -> f64 {
    match metric {
        BestMetric::Absrel => m.final_stage.absrel,
        BestMetric::Mae => m.final_stage.mae,
        BestMetric::Inlier => m.final_stage.inlier_1_03,
    }
}

fn metric_name(metric: BestMetric) -> &'static str {
    match metric {
        BestMetric::Absrel => "absrel",
        BestMetric::Mae => "mae",
        BestMetric::Inlier => "inlier_1.03",
    }
}

/// What the epoch/step loop did in this invocation.
#[derive(Clone, Copy, Debug)]
struct LoopOutcome {
    /// Stopped early (Ctrl-C or `interrupt_after`), with a checkpoint.
    interrupted: bool,
    /// Wall time of the training steps, validation excluded.
    train_seconds: f64,
    /// Optimizer steps done.
    steps_done: u64,
    /// Training samples done.
    samples_done: u64,
}

impl LoopOutcome {
    fn new(interrupted: bool, train_seconds: f64, run: &Run, start_step: u64, start_samples: u64) -> Self {
        Self {
            interrupted,
            train_seconds,
            steps_done: run.state.step - start_step,
            samples_done: run.state.samples_seen - start_samples,
        }
    }
}

/// A run once set up: everything the loop mutates.
pub(crate) struct Run {
    pub(crate) config: TrainConfig,
    pub(crate) run_dir: PathBuf,
    pub(crate) ckpt: CheckpointDir,
    pub(crate) splits: Splits,
    pub(crate) executor: Executor,
    pub(crate) model: TrainingModel,
    pub(crate) optimizer: ModuleOptimizer,
    pub(crate) scheduler: ModuleLrScheduler,
    pub(crate) state: TrainState,
    pub(crate) rng: ChaCha8Rng,
    pub(crate) tb: Option<EventWriter>,
    pub(crate) progress: Progress,
    pub(crate) steps_per_epoch: u64,
    pub(crate) total_steps: u64,
    pub(crate) last_lr: f64,
    pub(crate) last_loss: f32,
}

impl Run {
    pub(crate) fn log(&self, line: &str) {
        self.progress.println(line);
    }

    pub(crate) fn main_device(&self) -> &Device {
        &self.executor.devices()[0]
    }

    pub(crate) fn save(&mut self, name: &str) -> Result<PathBuf, TrainerError> {
        // burn's BatchNorm running statistics (`RunningState`) keep their latest update pending per thread and
        // a record reads the value without it; `valid()` merges the pending updates into the shared value, so
        // the checkpoint holds the statistics the next step would use (otherwise a resumed run drifts).
        let _ = burn::module::Module::valid(&self.model);
        self.state.rng = RngState::capture(&self.rng);
        let path = self
            .ckpt
            .save(name, &self.model.net, &self.optimizer, &self.scheduler, &self.state)
            .map_err(|e| TrainerError::NotSaved { source: Box::new(e), intact: self.ckpt.latest() })?;
        if name != BEST {
            self.ckpt.prune(self.config.checkpoint.keep_last)?;
        }
        Ok(path)
    }

    pub(crate) fn save_step(&mut self) -> Result<PathBuf, TrainerError> {
        self.save(&CheckpointDir::step_name(self.state.step))
    }

    pub(crate) fn scalar(&mut self, tag: &str, value: f64) -> Result<(), TrainerError> {
        let step = self.state.step;
        match &mut self.tb {
            Some(tb) => Ok(tb.scalar(tag, value as f32, step)?),
            None => Ok(()),
        }
    }

    fn pictures(&mut self, prefix: &str, pictures: &ValPictures) -> Result<(), TrainerError> {
        let step = self.state.step;
        if let Some(tb) = &mut self.tb {
            for (name, p) in &pictures.pictures {
                tb.image_rgb(&format!("{prefix}/{name}"), p.width, p.height, &p.rgb, step)?;
            }
            tb.flush()?;
        }
        Ok(())
    }

    fn evaluate(&self, limit: usize) -> Result<Option<(ValMetrics, Option<ValPictures>)>, TrainerError> {
        let Some(val) = self.splits.val.clone() else { return Ok(None) };
        let batch = self.config.optim.batch_size;
        validate(&self.model, &val, self.main_device(), batch, limit, self.config.data.workers, &self.config.loss)
            .map(Some)
    }

    /// Logs the pictures of the first held-out sample under `preview/` (between validations).
    pub(crate) fn preview(&mut self) -> Result<(), TrainerError> {
        if let Some((_, Some(pictures))) = self.evaluate(1)? {
            self.pictures("preview", &pictures)?;
        }
        Ok(())
    }

    /// Validates, logs, and keeps the best checkpoint; `None` without a validation split.
    pub(crate) fn validate(&mut self) -> Result<Option<ValMetrics>, TrainerError> {
        if self.splits.val.is_none() {
            return Ok(None);
        }
        self.recompute_batch_norm()?;
        let started = Instant::now();
        let Some((metrics, pictures)) = self.evaluate(self.config.validation.samples)? else { return Ok(None) };
        self.log(&format!(
            "validation at step {}: absrel {:.3}%  inlier_1.03 {:.2}%  mae {:.4}  ({} images, {:.1} s)",
            self.state.step,
            metrics.final_stage.absrel,
            metrics.final_stage.inlier_1_03,
            metrics.final_stage.mae,
            metrics.samples,
            started.elapsed().as_secs_f64()
        ));
        let m = metrics.clone();
        for (name, value) in [
            ("absrel", m.final_stage.absrel),
            ("inlier_1.03", m.final_stage.inlier_1_03),
            ("mae", m.final_stage.mae),
            ("e2", m.final_stage.e2),
            ("e4", m.final_stage.e4),
            ("loss", m.loss),
        ] {
            self.scalar(&format!("val/{name}"), value)?;
        }
        for (l, s) in m.stages.iter().enumerate() {
            self.scalar(&format!("val/stage{}/absrel", l + 1), s.absrel)?;
            self.scalar(&format!("val/stage{}/inlier_1.03", l + 1), s.inlier_1_03)?;
        }
        for (name, mono) in [("mono_before_mdr", &m.mono_before_mdr), ("mono_after_mdr", &m.mono_after_mdr)] {
            if let Some(mono) = mono {
                self.scalar(&format!("val/{name}/absrel"), mono.absrel)?;
                self.scalar(&format!("val/{name}/inlier_1.03"), mono.inlier_1_03)?;
            }
        }
        if let Some(w) = m.worse_than_prior {
            self.scalar("val/worse_than_prior", w)?;
        }
        if let Some(p) = &pictures {
            self.pictures("val", p)?;
        }
        self.state.last_val = serde_json::to_value(&metrics).ok();
        let metric = self.config.validation.best_metric;
        if self.state.step > 0 && better(metric, &metrics, self.state.best.as_ref()) {
            self.state.best = Some(BestRecord {
                metric: metric_name(metric).into(),
                value: metric_value(metric, &metrics),
                step: self.state.step,
            });
            self.save(BEST)?;
        }
        Ok(Some(metrics))
    }

    /// One optimizer step from `batches`; returns whether the parameters changed.
    pub(crate) fn step(&mut self, batches: Vec<Vec<data::MvsSample>>) -> Result<bool, TrainerError> {
        let seeds: Vec<u64> = batches.iter().map(|_| self.rng.random::<u64>()).collect();
        let before = Snapshot::take(&self.model);
        let out = self.executor.run(&self.model, batches, &seeds)?;
        let samples = out.samples() as u64;
        self.state.samples_seen += samples;
        let losses = out.mean_losses();
        let Some(mut grads) = out.grads else {
            return self.skip("loss", losses.total as f64, before);
        };
        let norm = global_grad_norm(&self.model, &grads);
        if !norm.is_finite() {
            return self.skip("gradient norm", norm, before);
        }
        if let Some(max) = self.config.optim.grad_clip_norm {
            clip_global_norm(&self.model, &mut grads, max, norm);
        }
        let lr = self.scheduler.step();
        self.last_lr = lr.base();
        let model = self.model.clone();
        self.model = self.optimizer.step(lr, model, grads);
        self.state.step += 1;
        self.state.consecutive_nonfinite = 0;
        drop(before);
        if self.state.step.is_multiple_of(self.config.logging.scalar_every) || self.state.step == 1 {
            self.scalar("train/loss", losses.total as f64)?;
            for (l, s) in losses.stages.iter().enumerate() {
                for (k, name) in ["ce", "mutual", "ordinal", "mono"].iter().enumerate() {
                    self.scalar(&format!("train/stage{}/{name}", l + 1), s[k] as f64)?;
                }
            }
            self.scalar("train/lr", self.last_lr)?;
            self.scalar("train/grad_norm", norm)?;
            if let Some(tb) = &mut self.tb {
                tb.flush()?;
            }
        }
        self.last_loss = losses.total;
        Ok(true)
    }

    /// Drops the batch: the module goes back to its state before it (BatchNorm statistics included).
    fn skip(&mut self, what: &str, value: f64, before: Snapshot<TrainingModel>) -> Result<bool, TrainerError> {
        self.model = before.restore();
        let mut guard = NonFiniteGuard::new(
            self.config.checkpoint.max_nonfinite,
            self.state.consecutive_nonfinite,
            self.state.skipped_total,
        );
        let verdict = guard.skipped(self.state.step);
        (self.state.consecutive_nonfinite, self.state.skipped_total) = (guard.consecutive, guard.total);
        self.log(&guard.warning(self.state.step, what, value));
        verdict.map(|_| false)
    }
}

/// The distinct files of the bad samples, in the order found.
fn bad_files(bad: &[BadSample]) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = Vec::new();
    for f in bad.iter().filter_map(|b| b.file.clone()) {
        if !files.contains(&f) {
            files.push(f);
        }
    }
    files
}

impl Run {
    /// Runs the set-up run to its end (or an interrupt): the initial validation, the loop, the final validation
    /// and checkpoint, `summary.json`. `started`: when the invocation began (the summary's wall time).
    pub(crate) fn execute(mut self, options: &RunOptions, started: Instant) -> Result<Summary, TrainerError> {
        self.log(&format!(
            "{} training samples, {} steps per epoch, {} steps in all, on {} × {}",
            self.splits.train.len(),
            self.steps_per_epoch,
            self.total_steps,
            self.executor.devices().len(),
            self.config.run.backend
        ));
        let (samples, workers) = (self.config.validation.samples, self.config.data.workers);
        let transfer_prior = match &self.splits.transfer {
            Some(t) => prior_metrics(t, samples, workers)?,
            None => None,
        };
        let stress_priors: Vec<Option<PriorMetrics>> = (self.splits.stress.iter())
            .map(|(_, dataset)| prior_metrics(dataset, samples, workers))
            .collect::<Result<_, _>>()?;
        let mut initial_transfer_val = None;
        let mut initial_stress = vec![None; self.splits.stress.len()];
        if self.config.validation.at_start
            && self.state.step == 0
            && self.state.initial_val.is_none()
            && let Some(m) = self.validate()?
        {
            self.state.initial_val = serde_json::to_value(&m).ok();
            initial_transfer_val = self.validate_transfer(transfer_prior.as_ref())?;
            initial_stress = self.validate_stress(&stress_priors)?;
        }
        let LoopOutcome { interrupted, train_seconds, steps_done, samples_done } = self.train_steps(options)?;
        let (mut final_val, mut final_val_prior, mut transfer_val) = (None, None, None);
        let mut final_stress = vec![None; self.splits.stress.len()];
        if !interrupted && let Some(val) = self.splits.val.clone() {
            final_val = self.validate()?;
            final_val_prior = prior_metrics(&val, samples, workers)?;
            transfer_val = self.validate_transfer(transfer_prior.as_ref())?;
            final_stress = self.validate_stress(&stress_priors)?;
        }
        let initial_val: Option<ValMetrics> =
            self.state.initial_val.clone().and_then(|v| serde_json::from_value(v).ok());
        let mut families = BTreeMap::new();
        if final_val.is_some() || initial_val.is_some() {
            families
                .insert("held_out".into(), FamilyReport::new(initial_val.clone(), final_val.clone(), final_val_prior));
        }
        if self.splits.transfer.is_some() {
            let report = FamilyReport::new(initial_transfer_val.clone(), transfer_val.clone(), transfer_prior);
            families.insert("transfer".into(), report);
        }
        for (i, (family, _)) in self.splits.stress.iter().enumerate() {
            let report = FamilyReport::new(initial_stress[i].clone(), final_stress[i].clone(), stress_priors[i]);
            families.insert(family.name().into(), report);
        }
        let last = match (interrupted, self.ckpt.latest()) {
            (true, Some(latest)) => latest,
            _ => self.save_step()?,
        };
        self.progress.finish();
        if let Some(tb) = &mut self.tb {
            tb.flush()?;
        }
        let best = self.run_dir.join("checkpoints").join(BEST);
        let summary = Summary {
            initial_val,
            final_val,
            final_val_prior: final_val_prior.map(|p| p.given),
            final_val_prior_median_aligned: final_val_prior.map(|p| p.median_aligned),
            initial_transfer_val,
            transfer_val,
            transfer_val_prior: transfer_prior.map(|p| p.given),
            transfer_val_prior_median_aligned: transfer_prior.map(|p| p.median_aligned),
            families,
            checkpoint: last,
            best_checkpoint: best.is_dir().then_some(best),
            run_dir: self.run_dir.clone(),
            steps: self.state.step,
            interrupted,
            skipped_batches: self.state.skipped_total,
            bad_samples: self.state.bad_samples.len() as u64,
            bad_files: bad_files(&self.state.bad_samples),
            train_seconds,
            steps_per_sec: steps_done as f64 / train_seconds.max(1e-9),
            samples_per_sec: samples_done as f64 / train_seconds.max(1e-9),
            wall_seconds: started.elapsed().as_secs_f64(),
        };
        let path = self.run_dir.join(SUMMARY);
        let json = serde_json::to_string_pretty(&summary)
            .map_err(|source| TrainerError::Json { path: path.clone(), source })?;
        // Atomic: a kill while it is written leaves the previous summary, never half of one.
        common::atomic::write_file(&path, json.as_bytes()).map_err(|e| TrainerError::io(&path, e))?;
        Ok(summary)
    }

    /// Training samples that failed to load (found by the pre-flight or while `loading`): with
    /// `data.on_bad_sample = "stop"` a checkpoint is saved and the run ends naming the file; with `"skip"` each
    /// new file is logged once and counted, and the run ends (after a checkpoint) past `data.max_bad_fraction`.
    pub(crate) fn bad_samples(&mut self, bad: Vec<BadLoad>, when: LoadStage) -> Result<(), TrainerError> {
        if self.config.data.on_bad_sample == BadSamplePolicy::Stop {
            let saved = if when == LoadStage::Preflight { None } else { Some(self.save_step()?) };
            let count = bad.len();
            let Some(BadLoad { index, error }) = bad.into_iter().next() else { return Ok(()) };
            let run_dir = self.run_dir.clone();
            return Err(BadSampleError::Stop { index, source: error, when, count, saved, run_dir }.into());
        }
        for b in bad.iter().map(BadLoad::record) {
            if self.state.bad_samples.iter().any(|k| k.index == b.index) {
                continue;
            }
            if b.file.is_none() || !self.state.bad_samples.iter().any(|k| k.file == b.file) {
                self.log(&format!("warning: skipping training sample {} ({when}): {}", b.index, b.error));
            }
            self.state.bad_samples.push(b);
        }
        let count = self.state.bad_samples.len();
        self.scalar("data/bad_samples", count as f64)?;
        let total = self.splits.train.len();
        let max_fraction = self.config.data.max_bad_fraction;
        if count as f64 > max_fraction * total as f64 {
            let saved = self.save_step()?;
            let first = &self.state.bad_samples[0];
            let (first_index, first_error) = (first.index, first.error.clone());
            return Err(BadSampleError::TooMany { count, total, max_fraction, first_index, first_error, saved }.into());
        }
        Ok(())
    }

    /// The epoch/step loop, from the state's step to the end of the schedule or an interrupt.
    fn train_steps(&mut self, options: &RunOptions) -> Result<LoopOutcome, TrainerError> {
        let per_step = self.executor.devices().len() * self.config.optim.grad_accumulation;
        let batch = self.config.optim.batch_size;
        let (start_step, start_samples) = (self.state.step, self.state.samples_seen);
        let mut seconds = 0.0;
        let interrupted = |run: &Run| {
            options.interrupt.as_ref().is_some_and(|f| f.load(Ordering::SeqCst))
                || options.interrupt_after.is_some_and(|n| run.state.step >= n)
        };
        while self.state.step < self.total_steps && self.state.epoch < self.config.optim.epochs {
            let train = self.splits.train.clone();
            train.set_epoch(self.state.epoch as u64);
            let order = epoch_order(train.len(), self.config.run.seed, self.state.epoch);
            let used = self.steps_per_epoch as usize * per_step;
            let all = chunks(&order, batch, false);
            let todo = all[self.state.batches_in_epoch.min(used)..used].to_vec();
            let mut loader = Loader::start(train, todo, self.config.data.workers);
            while self.state.batches_in_epoch < used && self.state.step < self.total_steps {
                if interrupted(self) {
                    self.log(&format!("interrupted: saving a checkpoint at step {}", self.state.step));
                    self.save_step()?;
                    return Ok(LoopOutcome::new(true, seconds, self, start_step, start_samples));
                }
                let mut batches = Vec::with_capacity(per_step);
                let mut bad = Vec::new();
                for _ in 0..per_step {
                    match loader.next().ok_or(TrainerError::Loader(LoaderFault::EndedEarly))? {
                        Ok(next) => batches.push(next),
                        Err(LoadFailure::Bad(samples)) => bad.extend(samples),
                        Err(LoadFailure::Fatal(e)) => return Err(e),
                    }
                }
                if !bad.is_empty() {
                    // `stop` returns here with a checkpoint of the state before this step (a resume retries
                    // it); `skip` drops the step's batches.
                    self.bad_samples(bad, LoadStage::Loading)?;
                    self.state.batches_in_epoch += per_step;
                    continue;
                }
                let t = Instant::now();
                self.state.batches_in_epoch += per_step;
                let stepped = self.step(batches)?;
                seconds += t.elapsed().as_secs_f64();
                if !stepped {
                    continue;
                }
                let done = self.state.step - start_step;
                self.progress.step(&ProgressUpdate {
                    step: self.state.step,
                    epoch: self.state.epoch,
                    batch_in_epoch: self.state.batches_in_epoch,
                    batches_per_epoch: used,
                    loss: self.last_loss,
                    samples_per_sec: (self.state.samples_seen - start_samples) as f64 / seconds.max(1e-9),
                    lr: self.last_lr,
                });
                if self.state.step.is_multiple_of(self.config.logging.scalar_every) {
                    self.scalar(
                        "train/samples_per_sec",
                        (self.state.samples_seen - start_samples) as f64 / seconds.max(1e-9),
                    )?;
                    self.scalar("train/steps_per_sec", done as f64 / seconds.max(1e-9))?;
                }
                let every = self.config.validation.every_steps;
                if every > 0 && self.state.step.is_multiple_of(every) && self.state.step < self.total_steps {
                    self.validate()?;
                }
                let images = self.config.logging.image_every;
                if images > 0
                    && self.state.step.is_multiple_of(images)
                    && (every == 0 || !self.state.step.is_multiple_of(every))
                {
                    self.preview()?;
                }
                let ck = self.config.checkpoint.every_steps;
                if ck > 0 && self.state.step.is_multiple_of(ck) {
                    self.save_step()?;
                }
            }
            drop(loader);
            if self.state.batches_in_epoch >= used {
                self.state.epoch += 1;
                self.state.batches_in_epoch = 0;
                if self.state.step < self.total_steps {
                    self.validate()?;
                    self.save_step()?;
                }
            }
        }
        Ok(LoopOutcome::new(false, seconds, self, start_step, start_samples))
    }
}

impl Run {
    /// `validation.batch_norm_samples`: the BatchNorm statistics recomputed at the current weights.
    fn recompute_batch_norm(&mut self) -> Result<(), TrainerError> {
        let samples = self.config.validation.batch_norm_samples;
        if samples == 0 {
            return Ok(());
        }
        let started = Instant::now();
        let train = self.splits.train.clone();
        let indices = crate::validation::batch_norm::spread_indices(train.len(), samples);
        let device = self.main_device().clone();
        let (batch, workers) = (self.config.optim.batch_size, self.config.data.workers);
        let batches = crate::validation::batch_norm::recompute_statistics(
            &self.model,
            &train,
            &indices,
            batch,
            workers,
            &device,
        )?;
        self.log(&format!(
            "BatchNorm statistics recomputed over {} training samples ({batches} batches, {:.1} s)",
            indices.len(),
            started.elapsed().as_secs_f64()
        ));
        Ok(())
    }

    /// Validates on the transfer family (logged, and under `transfer/` in TensorBoard); `None` without one.
    pub(crate) fn validate_transfer(
        &mut self,
        prior: Option<&PriorMetrics>,
    ) -> Result<Option<ValMetrics>, TrainerError> {
        let Some(dataset) = self.splits.transfer.clone() else { return Ok(None) };
        let metrics = self.validate_family("transfer", "transfer-family validation", &dataset, prior)?;
        self.scalar("transfer/absrel", metrics.final_stage.absrel)?;
        self.scalar("transfer/inlier_1.03", metrics.final_stage.inlier_1_03)?;
        Ok(Some(metrics))
    }

    /// Validates on every stress family (logged next to its prior, and under `family/<name>/` in TensorBoard).
    pub(crate) fn validate_stress(
        &mut self,
        priors: &[Option<PriorMetrics>],
    ) -> Result<Vec<Option<ValMetrics>>, TrainerError> {
        let mut out = Vec::new();
        for (i, (family, dataset)) in self.splits.stress.clone().into_iter().enumerate() {
            let line = format!("`{family}` stress family");
            out.push(Some(self.validate_family(family.name(), &line, &dataset, priors[i].as_ref())?));
        }
        Ok(out)
    }

    /// One validation family: validated, logged as `line` next to its prior, and under `family/<name>/`.
    fn validate_family(
        &mut self,
        name: &str,
        line: &str,
        dataset: &Arc<MvsDataset>,
        prior: Option<&PriorMetrics>,
    ) -> Result<ValMetrics, TrainerError> {
        let (metrics, _) = validate(
            &self.model,
            dataset,
            self.main_device(),
            self.config.optim.batch_size,
            self.config.validation.samples,
            self.config.data.workers,
            &self.config.loss,
        )?;
        self.log(&versus_prior(line, self.state.step, &metrics, prior));
        self.family_scalars(name, &metrics, prior)?;
        Ok(metrics)
    }

    /// A family's report in TensorBoard: `family/<name>/` final abs-rel, each stage's, D_mono before and after
    /// MDR, the prior's and the share of pixels worse than the prior.
    fn family_scalars(&mut self, name: &str, m: &ValMetrics, prior: Option<&PriorMetrics>) -> Result<(), TrainerError> {
        self.scalar(&format!("family/{name}/absrel"), m.final_stage.absrel)?;
        for (l, s) in m.stages.iter().enumerate() {
            self.scalar(&format!("family/{name}/stage{}/absrel", l + 1), s.absrel)?;
        }
        for (key, mono) in [("mono_before_mdr", &m.mono_before_mdr), ("mono_after_mdr", &m.mono_after_mdr)] {
            if let Some(mono) = mono {
                self.scalar(&format!("family/{name}/{key}/absrel"), mono.absrel)?;
            }
        }
        if let Some(p) = prior {
            self.scalar(&format!("family/{name}/prior/absrel"), p.given.absrel)?;
        }
        if let Some(w) = m.worse_than_prior {
            self.scalar(&format!("family/{name}/worse_than_prior"), w)?;
        }
        Ok(())
    }
}
