//! The held-out transfer family (`data.synthetic.transfer_scenes`): synthetic scenes whose settings no training
//! scene has, generated on first use into `<root>/transfer` and validated like the held-out split; and the given
//! monocular prior's own error on the pixels each validation scores, so a run shows whether the network beats the
//! prior it was handed.

use std::sync::Arc;

use data::MvsDataset;
use data::datasets::mono_prior_path;
use data::formats::pfm;
use eval::metrics::depth::{DepthEvalOptions, DepthMetrics, DepthMetricsMean, depth_metrics};

use crate::config::TrainConfig;
use crate::data_config::has_scenes;
use crate::data_pipeline::{Loader, check_manifest, chunks};
use crate::error::TrainerError;
use crate::model_config::PriorSource;
use crate::run::Run;
use crate::validation::{ValMetrics, validate};

/// Opens the transfer family, generating it first when its folder holds no scenes; `None` when the recipe has
/// none.
pub fn open_transfer(config: &TrainConfig, log: &dyn Fn(&str)) -> Result<Option<Arc<MvsDataset>>, TrainerError> {
    let d = &config.data;
    let Some(root) = d.transfer_root() else { return Ok(None) };
    let synth = d.transfer_synth_config();
    if has_scenes(&root) {
        check_manifest(&root, &synth)?;
    } else if d.synthetic.generate_if_missing {
        log(&format!("generating {} transfer-family scenes into {} (first run)", synth.scenes, root.display()));
        data::synth::generate(&synth, &root).map_err(|e| TrainerError::Data(e.to_string()))?;
    } else {
        return Err(TrainerError::Data(format!("{} holds no synthetic scenes", root.display())));
    }
    let precomputed = config.model.mono_prior == PriorSource::Precomputed;
    let Some(dataset) = d.transfer_dataset(config.run.seed, precomputed) else { return Ok(None) };
    Ok(Some(Arc::new(MvsDataset::open(dataset).map_err(|e| TrainerError::Data(e.to_string()))?)))
}

/// The given prior's metrics on the first `limit` samples of `dataset` (0 = all), on the pixels the network's
/// final stage is scored on (full-resolution ground truth and mask, `DepthEvalOptions::default`): the prior file
/// the loader samples at 1/8 for the network, read whole and sampled bilinearly at every output pixel (the
/// resize convention), times the sample's depth scale. `None` when the split has no prior files.
pub fn prior_metrics(
    dataset: &Arc<MvsDataset>,
    limit: usize,
    workers: usize,
) -> Result<Option<DepthMetrics>, TrainerError> {
    let n = if limit == 0 { dataset.len() } else { limit.min(dataset.len()) };
    let order: Vec<usize> = (0..n).collect();
    let mut mean = DepthMetricsMean::default();
    for samples in Loader::start(dataset.clone(), chunks(&order, 1, true), workers) {
        for s in samples? {
            let path = mono_prior_path(&dataset.config().root, &s.scan, s.ref_view);
            let (Some(gt), Some(mask), true) = (&s.depth_gt, &s.mask, path.is_file()) else { return Ok(None) };
            let (gt, mask) = (&gt[3], &mask[3]);
            let file = pfm::read_depth(&path).map_err(|e| TrainerError::Data(e.to_string()))?;
            let (sx, sy) = (file.width as f64 / gt.width as f64, file.height as f64 / gt.height as f64);
            let prior: Vec<f32> = (0..gt.height)
                .flat_map(|y| (0..gt.width).map(move |x| (x, y)))
                .map(|(x, y)| file.bilinear(x as f64 * sx, y as f64 * sy) * s.depth_scale)
                .collect();
            if let Some(m) = depth_metrics(&prior, &gt.data, Some(&mask.data), &DepthEvalOptions::default()) {
                mean.add(&m);
            }
        }
    }
    Ok(mean.mean())
}

/// A validation next to the given prior's error on the same pixels (and, as the network gets it, at 1/8).
pub fn versus_prior(name: &str, step: u64, network: &ValMetrics, prior: Option<&DepthMetrics>) -> String {
    let at_eighth = network.mono_before_mdr.map_or_else(String::new, |p| format!(", at 1/8 {:.3}%", p.absrel));
    let prior = prior.map_or_else(String::new, |p| {
        let verdict = if network.final_stage.absrel < p.absrel { "beats" } else { "does not beat" };
        format!("  (given prior {:.3}%{at_eighth}: the network {verdict} it)", p.absrel)
    });
    format!(
        "{name} at step {step}: absrel {:.3}%  inlier_1.03 {:.2}%  ({} images){prior}",
        network.final_stage.absrel, network.final_stage.inlier_1_03, network.samples
    )
}

impl Run {
    /// Validates on the transfer family (logged, and under `transfer/` in TensorBoard); `None` without one.
    pub(crate) fn validate_transfer(
        &mut self,
        prior: Option<&DepthMetrics>,
    ) -> Result<Option<ValMetrics>, TrainerError> {
        let Some(dataset) = self.splits.transfer.clone() else { return Ok(None) };
        let (metrics, _) = validate(
            &self.model,
            &dataset,
            self.main_device(),
            self.config.optim.batch_size,
            self.config.validation.samples,
            self.config.data.workers,
            &self.config.loss,
        )?;
        self.log(&versus_prior("transfer-family validation", self.state.step, &metrics, prior));
        self.scalar("transfer/absrel", metrics.final_stage.absrel)?;
        self.scalar("transfer/inlier_1.03", metrics.final_stage.inlier_1_03)?;
        Ok(Some(metrics))
    }
}
