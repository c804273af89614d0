//! One training step on one device: forward, losses, backward — as burn-train's `TrainStep`, so that the same
//! code runs directly (one device) and inside burn-train's `MultiDevicesTrainStep` workers (several devices).

use burn::module::Module;
use burn::optim::{GradientsAccumulator, GradientsParams};
use burn::tensor::{ExecutionError, Tensor};
use burn::train::{InferenceStep, ItemLazy, TrainOutput, TrainStep};
use data::MvsBatch;
use model::{CascadeInput, CascadeOutput, M2Depth};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::losses::{LossConfig, LossValues, cascade_loss};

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
#[derive(Clone, Debug)]
pub struct StepReport {
    /// Every loss term.
    pub losses: LossValues,
    /// Samples in the batch.
    pub samples: usize,
    /// Whether the loss was finite (a non-finite one produces no gradients).
    pub finite: bool,
    /// Why the batch could not be used at all (the network refused it, no ground truth): stops the run.
    pub error: Option<String>,
}

impl ItemLazy for StepReport {
    fn sync(self) -> Result<Self, ExecutionError> {
        Ok(self)
    }
}

/// The network's inputs from a batch.
pub fn cascade_input(batch: &MvsBatch) -> CascadeInput {
    CascadeInput {
        images: batch.images.clone(),
        intrinsics: batch.intrinsics.clone(),
        extrinsics: batch.extrinsics.clone(),
        depth_min: batch.depth_min.clone(),
        depth_max: batch.depth_max.clone(),
        mono_prior: batch.mono_prior.clone(),
    }
}

/// Runs the whole network (its DFM included); a batch that violates the network's input contract (shapes, depth
/// range, prior) gives the model's message.
pub fn forward(model: &TrainingModel, batch: &MvsBatch) -> Result<CascadeOutput, String> {
    model.net.forward(cascade_input(batch)).map_err(|e| format!("the network refused batch {}: {e}", scans(batch)))
}

fn scans(batch: &MvsBatch) -> String {
    let names: Vec<String> = batch.meta.iter().map(|m| format!("{}/{}", m.scan, m.ref_view)).collect();
    names.join(", ")
}

/// Ground truth and masks of a training batch.
fn targets(batch: &MvsBatch) -> Result<(&[Tensor<3>], &[Tensor<3>]), String> {
    match (&batch.depth_gt, &batch.mask) {
        (Some(d), Some(m)) if d.len() == 4 && m.len() == 4 => Ok((d, m)),
        _ => Err(format!("training batch {} has no ground-truth depth", scans(batch))),
    }
}

impl TrainingModel {
    fn try_step(&self, item: TrainInput) -> Result<TrainOutput<StepReport>, String> {
        let samples = item.batch.meta.len();
        let (output, tape) = if self.mdr_recompute {
            let (output, tape) = self
                .net
                .forward_recomputing(cascade_input(&item.batch))
                .map_err(|e| format!("the network refused batch {}: {e}", scans(&item.batch)))?;
            (output, Some(tape))
        } else {
            (forward(self, &item.batch)?, None)
        };
        let (gt, mask) = targets(&item.batch)?;
        let mut rng = ChaCha8Rng::seed_from_u64(item.pair_seed);
        let losses = cascade_loss(&output, gt, mask, &self.loss, &mut rng);
        let values = losses.values();
        let finite = values.total.is_finite() && values.stages.iter().flatten().all(|v| v.is_finite());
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
    pub output: Result<CascadeOutput, String>,
    /// The batch it ran on.
    pub batch: MvsBatch,
}

impl ItemLazy for InferenceReport {
    fn sync(self) -> Result<Self, ExecutionError> {
        Ok(self)
    }
}
