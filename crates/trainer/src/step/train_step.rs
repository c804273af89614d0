//! One training step on one device: forward, losses, backward — as burn-train's `TrainStep`, so that the same
//! code runs directly (one device) and inside burn-train's `MultiDevicesTrainStep` workers (several devices).

use burn::module::Module;
use burn::optim::{GradientsAccumulator, GradientsParams};
use burn::tensor::{ExecutionError, Tensor};
use burn::train::{InferenceStep, ItemLazy, TrainOutput, TrainStep};
use data::MvsBatch;
use model::{CascadeOutput, M2Depth};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::config::LossConfig;
use crate::error::BatchError;
use crate::step::losses::{LossValues, cascade_loss};
use crate::step::nonfinite::losses_finite;

/// The network with the loss settings: what a training worker runs. M2Depth holds its frozen DAv2-Small
/// (`FrozenDepthAnything`: no gradient reaches it, so the optimizer keeps no state for it).
#[derive(Module, Debug)]
pub struct TrainingModel {
    /// M2Depth, its DFM included.
    pub net: M2Depth,
    /// Loss weights and forms (not parameters).
    #[module(skip)]
    pub loss: LossConfig,
    /// MDR recomputed in the backward pass (`run.mdr_recompute`).
    #[module(skip)]
    pub mdr_recompute: bool,
}

/// One batch for one device, with what the step needs besides tensors.
#[derive(Debug)]
pub struct TrainInput {
    /// The batch, on the worker's device.
    pub batch: MvsBatch,
    /// Seed of the L_ord pair draws of this batch (drawn from the trainer's RNG, so the run is reproducible).
    pub pair_seed: u64,
    /// Factor on the loss before backward: 1 / (batches per optimizer step), so accumulated and multi-device
    /// gradients are the mean over batches, as one large batch would give.
    pub loss_scale: f64,
}

/// What one step reports (host values).
#[derive(Debug)]
pub struct StepReport {
    /// Every loss term.
    pub losses: LossValues,
    /// Samples in the batch.
    pub samples: usize,
    /// Whether the loss was finite (a non-finite one produces no gradients).
    pub finite: bool,
    /// Why the batch could not be used at all (the network refused it, no ground truth): stops the run.
    pub error: Option<BatchError>,
}

impl ItemLazy for StepReport {
    fn sync(self) -> Result<Self, ExecutionError> {
        Ok(self)
    }
}

/// Runs the whole network (its DFM included); a batch that violates the network's input contract (shapes, depth
/// range, prior) gives the model's message.
pub fn forward(model: &TrainingModel, batch: &MvsBatch) -> Result<CascadeOutput, BatchError> {
    model
        .net
        .forward(runtime::cascade_input(batch))
        .map_err(|source| BatchError::Refused { batch: batch_names(batch), source })
}

/// The batch's samples as `scan/reference` names, for messages.
pub fn batch_names(batch: &MvsBatch) -> String {
    let names: Vec<String> = batch.meta.iter().map(|m| format!("{}/{}", m.scan, m.ref_view)).collect();
    names.join(", ")
}

/// Ground truth and masks of a training batch.
fn targets(batch: &MvsBatch) -> Result<(&[Tensor<3>], &[Tensor<3>]), BatchError> {
    match (&batch.depth_gt, &batch.mask) {
        (Some(d), Some(m)) if d.len() == 4 && m.len() == 4 => Ok((d, m)),
        _ => Err(BatchError::NoGroundTruth { batch: batch_names(batch) }),
    }
}

impl TrainingModel {
    fn try_step(&self, item: TrainInput) -> Result<TrainOutput<StepReport>, BatchError> {
        let samples = item.batch.meta.len();
        // Without MDR (Table V rows A–D) there is nothing to rebuild: one plain backward pass.
        let (output, tape) = if self.mdr_recompute && self.net.stages.iter().any(|s| s.mdr.is_some()) {
            let (output, tape) = self
                .net
                .forward_recomputing(runtime::cascade_input(&item.batch))
                .map_err(|source| BatchError::Refused { batch: batch_names(&item.batch), source })?;
            (output, Some(tape))
        } else {
            (forward(self, &item.batch)?, None)
        };
        let (gt, mask) = targets(&item.batch)?;
        let mut rng = ChaCha8Rng::seed_from_u64(item.pair_seed);
        let losses = cascade_loss(&output, gt, mask, &self.loss, &mut rng);
        let values = losses.values();
        let finite = losses_finite(&values);
        let report = StepReport { losses: values, samples, finite, error: None };
        if !finite {
            // Nothing of this batch may reach the parameters.
            return Ok(TrainOutput { grads: GradientsParams::new(), item: report });
        }
        let total = losses.total * item.loss_scale;
        match tape {
            None => Ok(TrainOutput::new(self, total.backward(), report)),
            Some(tape) => {
                // One backward pass per segment: their parameter gradients sum to the whole network's.
                drop(output);
                let mut sum = GradientsAccumulator::<TrainingModel>::new();
                tape.backward(total, &mut |grads| sum.accumulate(self, GradientsParams::from_grads(grads, self)));
                Ok(TrainOutput { grads: sum.grads(), item: report })
            }
        }
    }
}

impl TrainStep for TrainingModel {
    type Input = TrainInput;
    type Output = StepReport;

    fn step(&self, item: TrainInput) -> TrainOutput<StepReport> {
        let samples = item.batch.meta.len();
        self.try_step(item).unwrap_or_else(|e| TrainOutput {
            grads: GradientsParams::new(),
            item: StepReport { losses: LossValues::default(), samples, finite: false, error: Some(e) },
        })
    }
}

impl InferenceStep for TrainingModel {
    type Input = MvsBatch;
    type Output = InferenceReport;

    fn step(&self, batch: MvsBatch) -> InferenceReport {
        InferenceReport { output: forward(self, &batch), batch }
    }
}

/// A validation forward pass with its batch.
#[derive(Debug)]
pub struct InferenceReport {
    /// The network's outputs, or why it refused the batch.
    pub output: Result<CascadeOutput, BatchError>,
    /// The batch it ran on.
    pub batch: MvsBatch,
}

impl ItemLazy for InferenceReport {
    fn sync(self) -> Result<Self, ExecutionError> {
        Ok(self)
    }
}
