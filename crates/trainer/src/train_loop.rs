//! The training run: run directory, resume, the epoch/step loop, the summary.

use std::sync::atomic::Ordering;
use std::time::Instant;

use burn::tensor::Device;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::checkpoint::{self, BEST, BadSample, CheckpointDir, RngState, TrainState};
use crate::config::TrainConfig;
use crate::data_config::BadSamplePolicy;
use crate::data_pipeline::{LoadFailure, Loader, chunks, epoch_order, open_splits, preflight};
use crate::error::TrainerError;
use crate::executor::Executor;
use crate::lock::{RunLock, check_free};
use crate::model_build::build_training_model;
use crate::optimizer::build_optimizer;
use crate::progress::{Progress, StepReport};
use crate::run::{RUN_CONFIG, Run, RunOptions, SUMMARY, Summary, unique_run_dir};
use crate::schedule::{build_schedule, total_steps};
use crate::tensorboard::EventWriter;
use crate::train_step::TrainingModel;
use crate::transfer::prior_metrics;

/// Trains `config` (or resumes `options.resume`), returning what `summary.json` holds.
pub fn train(config: TrainConfig, options: &RunOptions) -> Result<Summary, TrainerError> {
    let started = Instant::now();
    let (mut config, run_dir, resuming) = match &options.resume {
        Some(dir) => {
            let path = dir.join(RUN_CONFIG);
            (TrainConfig::load(&path)?, dir.clone(), true)
        }
        None => {
            // A trainer still running under this `run.name` is named rather than joined by a `-1` directory.
            check_free(&config.run_dir())?;
            let dir = unique_run_dir(&config.run_dir());
            (config, dir, false)
        }
    };
    if let Some(b) = options.backend {
        if !b.is_compiled() {
            return Err(TrainerError::Invalid(format!(
                "--backend {b}: not compiled into this build (rebuild with --features cuda)"
            )));
        }
        config.run.backend = b;
    }
    std::fs::create_dir_all(&run_dir).map_err(|e| TrainerError::io(&run_dir, e))?;
    let _lock = RunLock::acquire(&run_dir, &|line| eprintln!("{line}"))?;
    for line in CheckpointDir::new(&run_dir).clean_leftovers() {
        eprintln!("{line} (left by a trainer that was killed)");
    }
    if !resuming {
        let path = run_dir.join(RUN_CONFIG);
        eval::atomic::write_file(&path, config.to_toml().as_bytes()).map_err(|e| TrainerError::io(&path, e))?;
    }
    eprintln!("run directory: {}", run_dir.display());

    let devices: Vec<Device> = config
        .run
        .devices
        .iter()
        .map(|&i| -> Result<Device, String> {
            let device = config.run.backend.device(i)?.autodiff();
            Ok(if config.run.gradient_checkpointing { device.gradient_checkpointing() } else { device })
        })
        .collect::<Result<_, _>>()
        .map_err(|e| TrainerError::InvalidField { file: RUN_CONFIG.into(), field: "run.backend".into(), message: e })?;

    let splits = open_splits(&config, &|line| eprintln!("{line}"))?;
    let found_bad =
        if options.no_preflight { Vec::new() } else { preflight(&config, &splits, &|line| eprintln!("{line}"))? };
    let per_step = config.optim.batch_size * devices.len() * config.optim.grad_accumulation;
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
    let total = total_steps(&config.optim, steps_per_epoch);
    let mut model = build_training_model(&config, &devices[0])?;
    if let Some(init) = &config.run.init_from
        && !resuming
    {
        let source = if init.is_dir() { checkpoint::resolve(init)? } else { init.clone() };
        model.net = crate::export::load_weights(&source, model.net)?;
        eprintln!("initial weights from {}", source.display());
    }
    let optimizer = build_optimizer(&config.optim);
    let scheduler = build_schedule(&config.optim, steps_per_epoch).map_err(|e| e.in_file(RUN_CONFIG))?;
    let ckpt = CheckpointDir::new(&run_dir);
    let (model, optimizer, scheduler, state, rng) = match resuming {
        true if ckpt.steps().is_empty() => {
            return Err(TrainerError::checkpoint(&run_dir, "has no checkpoint to resume from"));
        }
        true => {
            // The newest checkpoint that passes its checksums; newer ones that fail are set aside, named.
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
            let rng = state.rng.restore().map_err(|e| TrainerError::checkpoint(&latest, e))?;
            eprintln!("resuming from {} (step {}, epoch {})", latest.display(), state.step, state.epoch + 1);
            (model, optimizer, scheduler, state, rng)
        }
        false => {
            let rng = ChaCha8Rng::seed_from_u64(config.run.seed);
            let state = TrainState {
                step: 0,
                epoch: 0,
                batches_in_epoch: 0,
                samples_seen: 0,
                rng: RngState::capture(&rng),
                consecutive_nonfinite: 0,
                skipped_total: 0,
                best: None,
                initial_val: None,
                last_val: None,
                bad_samples: Vec::new(),
                files: Default::default(),
            };
            (model, optimizer, scheduler, state, rng)
        }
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
        run.bad_samples(found_bad, "pre-flight")?;
    }
    run.log(&format!(
        "{} training samples, {} steps per epoch, {} steps in all, on {} × {}",
        run.splits.train.len(),
        steps_per_epoch,
        total,
        run.executor.devices().len(),
        run.config.run.backend
    ));
    let (samples, workers) = (run.config.validation.samples, run.config.data.workers);
    let transfer_prior = match &run.splits.transfer {
        Some(t) => prior_metrics(t, samples, workers)?,
        None => None,
    };
    let mut initial_transfer_val = None;
    if run.config.validation.at_start
        && run.state.step == 0
        && run.state.initial_val.is_none()
        && let Some(m) = run.validate()?
    {
        run.state.initial_val = serde_json::to_value(&m).ok();
        initial_transfer_val = run.validate_transfer(transfer_prior.as_ref())?;
    }
    let (interrupted, train_seconds, steps_done, samples_done) = run.train_steps(options)?;
    let (mut final_val, mut final_val_prior, mut transfer_val) = (None, None, None);
    if !interrupted && let Some(val) = run.splits.val.clone() {
        final_val = run.validate()?;
        final_val_prior = prior_metrics(&val, samples, workers)?;
        transfer_val = run.validate_transfer(transfer_prior.as_ref())?;
    }
    let last = match (interrupted, run.ckpt.latest()) {
        (true, Some(latest)) => latest,
        _ => run.save_step()?,
    };
    run.progress.finish();
    if let Some(tb) = &mut run.tb {
        tb.flush()?;
    }
    let best = run.run_dir.join("checkpoints").join(BEST);
    let summary = Summary {
        initial_val: run.state.initial_val.clone().and_then(|v| serde_json::from_value(v).ok()),
        final_val,
        final_val_prior,
        initial_transfer_val,
        transfer_val,
        transfer_val_prior: transfer_prior,
        checkpoint: last,
        best_checkpoint: best.is_dir().then_some(best),
        run_dir: run.run_dir.clone(),
        steps: run.state.step,
        interrupted,
        skipped_batches: run.state.skipped_total,
        bad_samples: run.state.bad_samples.len() as u64,
        bad_files: bad_files(&run.state.bad_samples),
        train_seconds,
        steps_per_sec: steps_done as f64 / train_seconds.max(1e-9),
        samples_per_sec: samples_done as f64 / train_seconds.max(1e-9),
        wall_seconds: started.elapsed().as_secs_f64(),
    };
    let path = run.run_dir.join(SUMMARY);
    let json = serde_json::to_string_pretty(&summary).map_err(|e| TrainerError::Invalid(e.to_string()))?;
    // Atomic: a kill while it is written leaves the previous summary, never half of one.
    eval::atomic::write_file(&path, json.as_bytes()).map_err(|e| TrainerError::io(&path, e))?;
    Ok(summary)
}

/// The distinct files of the bad samples, in the order found.
fn bad_files(bad: &[BadSample]) -> Vec<std::path::PathBuf> {
    let mut files: Vec<std::path::PathBuf> = Vec::new();
    for f in bad.iter().filter_map(|b| b.file.clone()) {
        if !files.contains(&f) {
            files.push(f);
        }
    }
    files
}

impl Run {
    /// Training samples that failed to load (found by the pre-flight or while `loading`): with
    /// `data.on_bad_sample = "stop"` a checkpoint is saved and the run ends naming the file; with `"skip"` each
    /// new file is logged once and counted, and the run ends (after a checkpoint) past `data.max_bad_fraction`.
    fn bad_samples(&mut self, bad: Vec<BadSample>, when: &str) -> Result<(), TrainerError> {
        let describe = |b: &BadSample| b.error.clone();
        if self.config.data.on_bad_sample == BadSamplePolicy::Stop {
            let first = &bad[0];
            let saved = if when == "pre-flight" { None } else { Some(self.save_step()?) };
            let more = if bad.len() > 1 { format!(" ({} bad samples in all)", bad.len()) } else { String::new() };
            return Err(TrainerError::BadSample(format!(
                "training sample {} failed to load ({when}): {}{more}; {}fix or remove the file and resume \
                 (`--resume {}`), or set `data.on_bad_sample = \"skip\"`",
                first.index,
                describe(first),
                saved.map(|p| format!("checkpoint {} saved; ", p.display())).unwrap_or_default(),
                self.run_dir.display()
            )));
        }
        for b in bad {
            if self.state.bad_samples.iter().any(|k| k.index == b.index) {
                continue;
            }
            if b.file.is_none() || !self.state.bad_samples.iter().any(|k| k.file == b.file) {
                self.log(&format!("warning: skipping training sample {} ({when}): {}", b.index, describe(&b)));
            }
            self.state.bad_samples.push(b);
        }
        let count = self.state.bad_samples.len();
        self.scalar("data/bad_samples", count as f64)?;
        let total = self.splits.train.len();
        let max = self.config.data.max_bad_fraction;
        if count as f64 > max * total as f64 {
            let saved = self.save_step()?;
            return Err(TrainerError::BadSample(format!(
                "{count} of {total} training samples failed to load ({:.2} %), more than `data.max_bad_fraction` = \
                 {max}; the first: {}; checkpoint {} saved",
                100.0 * count as f64 / total as f64,
                describe(&self.state.bad_samples[0]),
                saved.display()
            )));
        }
        Ok(())
    }

    /// The epoch/step loop; returns (interrupted, seconds in steps, steps done, samples done).
    fn train_steps(&mut self, options: &RunOptions) -> Result<(bool, f64, u64, u64), TrainerError> {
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
                    return Ok((true, seconds, self.state.step - start_step, self.state.samples_seen - start_samples));
                }
                let mut batches = Vec::with_capacity(per_step);
                let mut bad = Vec::new();
                for _ in 0..per_step {
                    match loader.next().ok_or_else(|| TrainerError::Data("the loader ended early".into()))? {
                        Ok(next) => batches.push(next),
                        Err(LoadFailure::Bad(samples)) => bad.extend(samples),
                        Err(LoadFailure::Fatal(e)) => return Err(e),
                    }
                }
                if !bad.is_empty() {
                    // `stop` returns here with a checkpoint of the state before this step (a resume retries
                    // it); `skip` drops the step's batches.
                    self.bad_samples(bad, "loading")?;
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
                self.progress.step(&StepReport {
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
        Ok((false, seconds, self.state.step - start_step, self.state.samples_seen - start_samples))
    }
}
