//! Held-out evaluation during training: RobustMVD depth metrics (paper §IV-B, `common::depth_metrics`) of every
//! stage, of D_mono as it enters the cascade and after the last MDR, and the validation loss.

use std::sync::Arc;

use burn::tensor::{Device, Tensor};
use common::depth_metrics::{
    DepthEvalOptions, DepthMetrics, DepthMetricsMean, WORSE_MARGIN, depth_metrics, worse_than_reference,
};
use data::{MvsBatcher, MvsDataset};
use model::CascadeOutput;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::config::LossConfig;
use crate::data_pipeline::{Loader, chunks};
use crate::error::{BatchError, DataMismatch, TrainerError};
use crate::step::losses::cascade_loss;
use crate::step::train_step::{TrainingModel, batch_names, forward};
use crate::validation::visuals::{Picture, depth_picture, rgb_picture, unit_picture, upsample_nearest, valid_range};

/// The metrics of one validation pass. Serialised flat with the final stage's metrics at the top level
/// (`absrel`, `inlier_1.03`, `mae`, `e2`, `e4`), as `summary.json` holds them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ValMetrics {
    /// Stage 4 (the network's output).
    #[serde(flatten)]
    pub final_stage: DepthMetrics,
    /// Stages 1..4.
    pub stages: Vec<DepthMetrics>,
    /// D_mono as it enters stage 1 (before any MDR), against the stage-1 ground truth.
    pub mono_before_mdr: Option<DepthMetrics>,
    /// D_K^mono after the last stage's MDR, against the full-resolution ground truth.
    pub mono_after_mdr: Option<DepthMetrics>,
    /// Stage 4 after a per-image median scale (`DepthEvalOptions::median_align`): its error once the global scale
    /// is right, the structure alone (absent from summaries written before it existed).
    #[serde(default)]
    pub final_median_aligned: Option<DepthMetrics>,
    /// Where the batches carry a precomputed prior: the percentage of stage 4's pixels where it is worse than that
    /// given prior by more than 1 % of the depth (`common::depth_metrics::worse_than_reference`), mean over images
    /// (absent from summaries written before it existed).
    #[serde(default)]
    pub worse_than_prior: Option<f64>,
    /// Mean L_total over the validation batches.
    pub loss: f64,
    /// Images evaluated.
    pub samples: usize,
}

/// The validation pictures of one sample.
pub struct ValPictures {
    /// `(tag suffix, picture)`: `reference`, `depth_gt`, `depth_pred`, `confidence`, `mono_before_mdr`,
    /// `mono_after_mdr`.
    pub pictures: Vec<(&'static str, Picture)>,
}

fn host(t: Tensor<3>) -> Vec<f32> {
    t.to_data().try_to_vec_as::<f32>().unwrap_or_default()
}

/// Accumulates metrics batch by batch.
#[derive(Default)]
struct Accumulator {
    stages: [DepthMetricsMean; 4],
    final_aligned: DepthMetricsMean,
    mono_before: DepthMetricsMean,
    mono_after: DepthMetricsMean,
    worse_sum: f64,
    worse_images: usize,
    loss_sum: f64,
    batches: usize,
}

fn add_images(acc: &mut DepthMetricsMean, pred: &[f32], gt: &[f32], mask: &[f32], b: usize) {
    add_images_with(acc, pred, gt, mask, b, &DepthEvalOptions::default());
}

fn add_images_with(
    acc: &mut DepthMetricsMean,
    pred: &[f32],
    gt: &[f32],
    mask: &[f32],
    b: usize,
    opts: &DepthEvalOptions,
) {
    let per = gt.len() / b;
    for i in 0..b {
        let r = i * per..(i + 1) * per;
        let valid: Vec<bool> = mask[r.clone()].iter().map(|m| *m > 0.5).collect();
        if let Some(m) = depth_metrics(&pred[r.clone()], &gt[r], Some(&valid), opts) {
            acc.add(&m);
        }
    }
}

impl Accumulator {
    /// `prior_at_input`: the batch's given prior `[B, 1, H, W]` (stage 4's pixels), when it has one.
    fn add(&mut self, out: &CascadeOutput, gt: &[Tensor<3>], mask: &[Tensor<3>], prior_at_input: Option<&Tensor<4>>) {
        let b = out.depth.dims()[0];
        let gts: Vec<Vec<f32>> = gt.iter().map(|t| host(t.clone())).collect();
        let masks: Vec<Vec<f32>> = mask.iter().map(|t| host(t.clone())).collect();
        let depths: Vec<Vec<f32>> = out.stages.iter().take(4).map(|s| host(s.depth.clone())).collect();
        for (l, depth) in depths.iter().enumerate() {
            add_images(&mut self.stages[l], depth, &gts[l], &masks[l], b);
        }
        // Stage 4's depth is the network's output (`out.depth`): the host copy above, scored again after the scale.
        let aligned = DepthEvalOptions { median_align: true, ..DepthEvalOptions::default() };
        add_images_with(&mut self.final_aligned, &depths[3], &gts[3], &masks[3], b, &aligned);
        if let Some(prior) = &out.mono_prior {
            add_images(&mut self.mono_before, &host(prior.clone()), &gts[0], &masks[0], b);
        }
        if let Some(mono) = out.stages.last().and_then(|s| s.mono.clone()) {
            add_images(&mut self.mono_after, &host(mono), &gts[3], &masks[3], b);
        }
        if let Some(prior) = prior_at_input {
            let [_, _, h, w] = prior.dims();
            let prior = host(prior.clone().reshape([b, h, w]));
            let per = gts[3].len() / b;
            if prior.len() == gts[3].len() {
                for i in 0..b {
                    let r = i * per..(i + 1) * per;
                    let valid: Vec<bool> = masks[3][r.clone()].iter().map(|m| *m > 0.5).collect();
                    let opts = DepthEvalOptions::default();
                    let (pred, gt) = (&depths[3][r.clone()], &gts[3][r.clone()]);
                    if let Some(w) = worse_than_reference(pred, &prior[r], gt, Some(&valid), WORSE_MARGIN, &opts) {
                        self.worse_sum += w;
                        self.worse_images += 1;
                    }
                }
            }
        }
    }

    fn finish(self) -> Option<ValMetrics> {
        let stages: Vec<DepthMetrics> = self.stages.iter().map(DepthMetricsMean::mean).collect::<Option<_>>()?;
        Some(ValMetrics {
            final_stage: stages[3],
            samples: self.stages[3].count(),
            stages,
            mono_before_mdr: self.mono_before.mean(),
            mono_after_mdr: self.mono_after.mean(),
            final_median_aligned: self.final_aligned.mean(),
            worse_than_prior: (self.worse_images > 0).then(|| self.worse_sum / self.worse_images as f64),
            loss: self.loss_sum / self.batches.max(1) as f64,
        })
    }
}

/// Evaluates `model` (in validation mode, on `device` without autodiff) on the first `limit` samples of
/// `dataset` (0 = all) in batches of `batch`; also returns the pictures of the first sample.
pub fn validate(
    model: &TrainingModel,
    dataset: &Arc<MvsDataset>,
    device: &Device,
    batch: usize,
    limit: usize,
    workers: usize,
    loss: &LossConfig,
) -> Result<(ValMetrics, Option<ValPictures>), TrainerError> {
    let model = burn::module::Module::valid(model);
    let device = device.clone().without_autodiff();
    let n = if limit == 0 { dataset.len() } else { limit.min(dataset.len()) };
    let order: Vec<usize> = (0..n).collect();
    let mut acc = Accumulator::default();
    let mut pictures = None;
    // Fixed L_ord pairs: the validation loss is comparable between evaluations.
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    for samples in Loader::start(dataset.clone(), chunks(&order, batch, true), workers) {
        let batch = MvsBatcher.try_batch(samples?, &device)?;
        let out = forward(&model, &batch)?;
        let (Some(gt), Some(mask)) = (&batch.depth_gt, &batch.mask) else {
            return Err(BatchError::NoGroundTruth { batch: batch_names(&batch) }.into());
        };
        let l = cascade_loss(&out, gt, mask, loss, &mut rng).values().total;
        acc.loss_sum += l as f64;
        acc.batches += 1;
        acc.add(&out, gt, mask, batch.mono_prior.as_ref());
        if pictures.is_none() {
            pictures = Some(sample_pictures(&out, &batch));
        }
    }
    let metrics = acc.finish().ok_or(DataMismatch::NoValidGroundTruth { checked: n })?;
    Ok((metrics, pictures))
}

/// Pictures of the batch's first sample.
pub fn sample_pictures(out: &CascadeOutput, batch: &data::MvsBatch) -> ValPictures {
    let [_, _, h, w] = batch.ref_rgb.dims();
    let first3 = |t: &Tensor<3>| -> Vec<f32> {
        let [_, th, tw] = t.dims();
        host(t.clone().narrow(0, 0, 1)).into_iter().take(th * tw).collect()
    };
    let rgb: Vec<f32> = batch.ref_rgb.clone().narrow(0, 0, 1).to_data().try_to_vec_as::<f32>().unwrap_or_default();
    let mut pictures = vec![("reference", rgb_picture(&rgb, h, w))];
    let gt = batch.depth_gt.as_ref().map(|g| first3(&g[3]));
    let pred = first3(&out.depth);
    let range = gt.as_deref().and_then(valid_range).or_else(|| valid_range(&pred)).unwrap_or((0.0, 1.0));
    if let Some(gt) = &gt {
        pictures.push(("depth_gt", depth_picture(gt, h, w, range)));
    }
    pictures.push(("depth_pred", depth_picture(&pred, h, w, range)));
    pictures.push(("confidence", unit_picture(&first3(&out.confidence), h, w)));
    if let Some(prior) = &out.mono_prior {
        let [_, ph, pw] = prior.dims();
        let up = upsample_nearest(&first3(prior), ph, pw, h / ph.max(1));
        pictures.push(("mono_before_mdr", depth_picture(&up, h, w, range)));
    }
    if let Some(mono) = out.stages.last().and_then(|s| s.mono.as_ref()) {
        pictures.push(("mono_after_mdr", depth_picture(&first3(mono), h, w, range)));
    }
    ValPictures { pictures }
}
