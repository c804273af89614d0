//! One optimizer step's forward/backward work on one or several devices: the batches' gradients accumulated
//! on the first device, or none when a batch's loss was not finite (the rules: `nonfinite.rs`; clipping and the
//! update: `optimizer.rs`, `run/training_loop.rs`).
//!
//! Several devices use burn-train's own multi-device machinery, `MultiDevicesTrainStep` (one worker thread per
//! device; each forks the model onto its device, runs [`TrainStep::step`] and hands back the gradients), the
//! engine of burn's `ExecutionStrategy::MultiDevice`; gradients are then moved to the first device and summed
//! there, as that strategy's `OptimMainDevice` mode does. burn's `Learner` itself is not used: its checkpoints
//! and resume work per epoch, and this trainer needs step-level resume, NaN guards and its own logging.

use burn::data::dataloader::{DataLoaderIterator, Progress};
use burn::data::dataset::DatasetError;
use burn::optim::{GradientsAccumulator, GradientsParams};
use burn::tensor::Device;
use burn::train::train::MultiDevicesTrainStep;
use burn::train::{TrainOutput, TrainStep};
use data::{MvsBatcher, MvsSample};

use crate::error::TrainerError;
use crate::step::losses::LossValues;
use crate::step::train_step::{StepReport, TrainInput, TrainingModel};

/// A data-loader iterator over exactly one prepared item: how one round of batches is handed to burn-train's
/// multi-device step (which pulls one item per device).
struct OneItem(Option<TrainInput>);

impl Iterator for OneItem {
    type Item = Result<TrainInput, DatasetError>;
    fn next(&mut self) -> Option<Self::Item> {
        self.0.take().map(Ok)
    }
}

impl DataLoaderIterator<TrainInput> for OneItem {
    fn progress(&self) -> Progress {
        Progress::new(usize::from(self.0.is_none()), 1, None)
    }
}

/// Runs forward/backward passes on the configured devices.
pub struct Executor {
    devices: Vec<Device>,
    multi: Option<MultiDevicesTrainStep<TrainingModel>>,
}

/// The gradients of one optimizer step and what the batches reported.
pub struct StepGradients {
    /// Summed (already loss-scaled) gradients on the first device; `None` when a batch was non-finite.
    pub grads: Option<GradientsParams>,
    /// Reports of the batches, in order.
    pub reports: Vec<StepReport>,
}

impl StepGradients {
    /// Mean of the batches' loss terms.
    pub fn mean_losses(&self) -> LossValues {
        let n = self.reports.len().max(1) as f32;
        let mut mean = LossValues::default();
        for r in &self.reports {
            mean.total += r.losses.total / n;
            if mean.stages.len() < r.losses.stages.len() {
                mean.stages.resize(r.losses.stages.len(), [0.0; 4]);
            }
            for (m, s) in mean.stages.iter_mut().zip(&r.losses.stages) {
                for k in 0..4 {
                    m[k] += s[k] / n;
                }
            }
        }
        mean
    }

    /// Samples in all batches.
    pub fn samples(&self) -> usize {
        self.reports.iter().map(|r| r.samples).sum()
    }
}

impl Executor {
    /// `devices`: autodiff devices, the first is where the parameters and the optimizer live.
    pub fn new(devices: Vec<Device>) -> Self {
        let multi = (devices.len() > 1).then(|| MultiDevicesTrainStep::new(&devices));
        Self { devices, multi }
    }

    /// The devices, main first.
    pub fn devices(&self) -> &[Device] {
        &self.devices
    }

    /// Runs `batches` (each a batch's samples, `devices × accumulation` of them, ordered round by round with one
    /// batch per device in a round) with one L_ord seed each, and sums their gradients on the main device.
    pub fn run(
        &self,
        model: &TrainingModel,
        batches: Vec<Vec<MvsSample>>,
        seeds: &[u64],
    ) -> Result<StepGradients, TrainerError> {
        let n = self.devices.len();
        let loss_scale = 1.0 / batches.len() as f64;
        let mut accumulator = GradientsAccumulator::<TrainingModel>::new();
        let mut reports = Vec::with_capacity(batches.len());
        let mut finite = true;
        let mut rounds = batches.into_iter().zip(seeds.iter().copied()).enumerate().peekable();
        while rounds.peek().is_some() {
            let mut inputs = Vec::with_capacity(n);
            for k in 0..n {
                let Some((_, (samples, seed))) = rounds.next() else { break };
                let batch = MvsBatcher.try_batch(samples, &self.devices[k])?;
                inputs.push(TrainInput { batch, pair_seed: seed, loss_scale });
            }
            let outputs: Vec<TrainOutput<StepReport>> = match &self.multi {
                None => inputs.into_iter().map(|item| TrainStep::step(model, item)).collect(),
                Some(multi) => {
                    let mut iters: Vec<Box<dyn DataLoaderIterator<TrainInput>>> = inputs
                        .into_iter()
                        .map(|i| Box::new(OneItem(Some(i))) as Box<dyn DataLoaderIterator<TrainInput>>)
                        .collect();
                    let (items, _) = multi.step(&mut iters, model)?;
                    items.into_iter().map(|o| o.output).collect()
                }
            };
            for mut out in outputs {
                if let Some(e) = out.item.error.take() {
                    return Err(e.into());
                }
                finite &= out.item.finite;
                if finite {
                    accumulator.accumulate(model, out.grads.to_device(&self.devices[0], model));
                }
                reports.push(out.item);
            }
        }
        Ok(StepGradients { grads: finite.then(|| accumulator.grads()), reports })
    }
}
