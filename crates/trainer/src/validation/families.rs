//! The generated validation families: the held-out transfer family (`data.synthetic.transfer_scenes`), synthetic
//! scenes whose settings no training scene has, generated on first use into `<root>/transfer`, and the stress
//! families (`data.synthetic.stress_families`, each in `<root>/stress/<name>`), all validated like the held-out
//! split; and the given monocular prior's own error on the pixels each validation scores, so a run shows whether
//! the network beats the prior it was handed.

use std::sync::Arc;

use common::depth_metrics::{DepthEvalOptions, DepthMetrics, DepthMetricsMean, depth_metrics};
use data::MvsDataset;
use data::formats::pfm;
use data::synth::StressFamily;

use crate::config::PriorSource;
use crate::config::TrainConfig;
use crate::data_pipeline::{Loader, chunks, generate_or_check};
use crate::error::TrainerError;
use crate::validation::held_out::ValMetrics;

/// Opens the transfer family, generating it first when its folder holds no scenes; `None` when the recipe has
/// none.
pub fn open_transfer(config: &TrainConfig, log: &dyn Fn(&str)) -> Result<Option<Arc<MvsDataset>>, TrainerError> {
    let d = &config.data;
    let Some(root) = d.transfer_root() else { return Ok(None) };
    let precomputed = config.model.mono_prior.source == PriorSource::Precomputed;
    let Some(dataset) = d.transfer_dataset(config.run.seed, precomputed) else { return Ok(None) };
    open_generated(&root, &d.transfer_synth_config(), dataset, "transfer-family", config, log).map(Some)
}

/// Opens every stress family of the recipe (`data.synthetic.stress_families`), generating each on first use.
pub fn open_stress(
    config: &TrainConfig,
    log: &dyn Fn(&str),
) -> Result<Vec<(StressFamily, Arc<MvsDataset>)>, TrainerError> {
    let d = &config.data;
    let precomputed = config.model.mono_prior.source == PriorSource::Precomputed;
    let mut families = Vec::new();
    for &family in d.stress_families() {
        let Some(dataset) = d.stress_dataset(family, config.run.seed, precomputed) else { continue };
        let synth = d.stress_synth_config(family);
        let what = format!("`{family}` stress-family");
        families.push((family, open_generated(&d.stress_root(family), &synth, dataset, &what, config, log)?));
    }
    Ok(families)
}

/// A generated validation family at `root`: its manifest checked against `synth`, or generated first when the
/// folder holds no scenes (and the recipe allows it).
fn open_generated(
    root: &std::path::Path,
    synth: &data::synth::SynthConfig,
    dataset: data::DatasetConfig,
    what: &str,
    config: &TrainConfig,
    log: &dyn Fn(&str),
) -> Result<Arc<MvsDataset>, TrainerError> {
    generate_or_check(root, synth, what, config, log)?;
    Ok(Arc::new(MvsDataset::open(dataset)?))
}

/// The given prior's error as it is and after a per-image median scale (its structure alone: what is left once
/// its unknown global scale is right, as for the network's `final_median_aligned`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PriorMetrics {
    /// The prior's error as it is.
    pub given: DepthMetrics,
    /// The prior's error after scaling each image by its median ratio to the ground truth.
    pub median_aligned: DepthMetrics,
}

/// The given prior's metrics on the first `limit` samples of `dataset` (0 = all), on the pixels the network's
/// final stage is scored on (full-resolution ground truth and mask, `DepthEvalOptions::default`, and again with
/// `median_align`): the prior file the loader samples at 1/8 for the network, read whole and sampled bilinearly at
/// every output pixel (the resize convention), times the sample's depth scale. `None` when the split has no prior
/// files.
pub fn prior_metrics(
    dataset: &Arc<MvsDataset>,
    limit: usize,
    workers: usize,
) -> Result<Option<PriorMetrics>, TrainerError> {
    let n = if limit == 0 { dataset.len() } else { limit.min(dataset.len()) };
    let order: Vec<usize> = (0..n).collect();
    let aligned_options = DepthEvalOptions { median_align: true, ..DepthEvalOptions::default() };
    let (mut mean, mut aligned) = (DepthMetricsMean::default(), DepthMetricsMean::default());
    for (index, samples) in order.iter().zip(Loader::start(dataset.clone(), chunks(&order, 1, true), workers)) {
        for s in samples? {
            let path = dataset.mono_prior_file(*index)?;
            let (Some(gt), Some(mask), true) = (&s.depth_gt, &s.mask, path.is_file()) else { return Ok(None) };
            let (gt, mask) = (&gt[3], &mask[3]);
            let file = pfm::read_depth(&path)?;
            let (sx, sy) = (file.width as f64 / gt.width as f64, file.height as f64 / gt.height as f64);
            let prior: Vec<f32> = (0..gt.height)
                .flat_map(|y| (0..gt.width).map(move |x| (x, y)))
                .map(|(x, y)| file.bilinear(x as f64 * sx, y as f64 * sy) * s.depth_scale)
                .collect();
            if let Some(m) = depth_metrics(&prior, &gt.data, Some(&mask.data), &DepthEvalOptions::default()) {
                mean.add(&m);
            }
            if let Some(m) = depth_metrics(&prior, &gt.data, Some(&mask.data), &aligned_options) {
                aligned.add(&m);
            }
        }
    }
    Ok(mean.mean().zip(aligned.mean()).map(|(given, median_aligned)| PriorMetrics { given, median_aligned }))
}

/// A validation next to the given prior's error on the same pixels (and, as the network gets it, at 1/8); then
/// both after a per-image median scale, which tells a wrong global scale from wrong structure.
pub fn versus_prior(name: &str, step: u64, network: &ValMetrics, prior: Option<&PriorMetrics>) -> String {
    let at_eighth = network.mono_before_mdr.map_or_else(String::new, |p| format!(", at 1/8 {:.3}%", p.absrel));
    let versus = prior.map_or_else(String::new, |p| {
        let verdict = if network.final_stage.absrel < p.given.absrel { "beats" } else { "does not beat" };
        format!("  (given prior {:.3}%{at_eighth}: the network {verdict} it)", p.given.absrel)
    });
    let structure = match (network.final_median_aligned, prior) {
        (Some(n), Some(p)) => format!(
            "; after a per-image median scale (structure alone): network {:.3}%, prior {:.3}%",
            n.absrel, p.median_aligned.absrel
        ),
        _ => String::new(),
    };
    let worse = (network.worse_than_prior)
        .filter(|_| prior.is_some())
        .map_or_else(String::new, |w| format!("; worse than the prior by > 1 % of depth on {w:.1}% of pixels"));
    let mdr = match (network.mono_before_mdr, network.mono_after_mdr) {
        (Some(b), Some(a)) => format!("; D_mono {:.3}% before MDR, {:.3}% after", b.absrel, a.absrel),
        _ => String::new(),
    };
    format!(
        "{name} at step {step}: absrel {:.3}%  inlier_1.03 {:.2}%  ({} images){versus}{structure}{worse}{mdr}",
        network.final_stage.absrel, network.final_stage.inlier_1_03, network.samples
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::DataMismatch;
    use data::synth::PriorErrors;

    fn recipe(root: &std::path::Path, transfer_scenes: usize) -> TrainConfig {
        let mut c = TrainConfig::quickstart();
        c.data.root = root.to_path_buf();
        c.data.synthetic.train_scenes = 1;
        c.data.synthetic.views_per_scene = 3;
        c.data.synthetic.supersampling = 1;
        c.data.synthetic.transfer_scenes = transfer_scenes;
        c
    }

    #[test]
    fn the_transfer_family_is_generated_once_with_its_own_settings() {
        let root = std::env::temp_dir().join(format!("m2depth-transfer-open-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        assert!(open_transfer(&recipe(&root, 0), &|_| {}).unwrap().is_none(), "no transfer scenes: none");
        let config = recipe(&root, 1);
        let logged = std::cell::RefCell::new(Vec::new());
        let log = |l: &str| logged.borrow_mut().push(l.to_string());
        let first = open_transfer(&config, &log).unwrap().unwrap();
        assert_eq!(first.len(), 3, "one scene, every view a reference");
        let again = open_transfer(&config, &log).unwrap().unwrap();
        assert_eq!(again.len(), 3);
        assert_eq!(logged.borrow().len(), 1, "generated on first use only: {:?}", logged.borrow());
        let manifest = std::fs::read_to_string(root.join("transfer").join(data::synth::SYNTH_MANIFEST)).unwrap();
        let found: data::synth::SynthConfig = serde_json::from_str(&manifest).unwrap();
        assert_eq!(found.variety, Some(data::synth::SynthVariety::transfer()));
        assert_eq!(found.seed, config.data.synthetic.seed + 2);
        // Another recipe's scenes in the folder are refused, not validated on silently.
        let mut other = recipe(&root, 2);
        other.data.synthetic.seed = 7;
        let refused = open_transfer(&other, &|_| {}).unwrap_err();
        match &refused {
            TrainerError::DataMismatch(DataMismatch::OtherScenes { found, expected, .. }) => {
                assert_eq!((found.seed, expected.seed), (config.data.synthetic.seed + 2, 7 + 2), "{refused:?}");
            }
            other => panic!("not a scene mismatch: {other:?}"),
        }
        let refused = refused.to_string();
        assert!(refused.contains("other settings") && refused.contains("varied (fx/W 2.5 … 3)"), "{refused}");
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn stress_families_are_generated_once_and_reopened_as_they_were_written() {
        // A second run reads the manifests the first wrote: every family's settings must compare equal after the
        // JSON round trip (local_field's ln 1.1 did not, before check_manifest compared read-back values).
        let root = std::env::temp_dir().join(format!("m2depth-stress-open-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let mut config = recipe(&root, 0);
        config.data.synthetic.stress_families = StressFamily::ALL.to_vec();
        let logged = std::cell::RefCell::new(Vec::new());
        let log = |l: &str| logged.borrow_mut().push(l.to_string());
        let first = open_stress(&config, &log).unwrap();
        assert_eq!(first.len(), StressFamily::ALL.len());
        assert!(first.iter().all(|(_, d)| d.len() == 3), "one scene of 3 views each");
        let again = open_stress(&config, &log).unwrap();
        assert_eq!(again.iter().map(|(f, _)| *f).collect::<Vec<_>>(), StressFamily::ALL);
        assert_eq!(logged.borrow().len(), StressFamily::ALL.len(), "generated on first use only");
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn the_prior_is_scored_on_the_final_stage_pixels() {
        let root = std::env::temp_dir().join(format!("m2depth-transfer-prior-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let config = recipe(&root, 1);
        let score = |errors: PriorErrors| {
            let synth = data::synth::SynthConfig { prior_errors: errors, ..config.data.transfer_synth_config() };
            data::synth::generate(&synth, &root.join("transfer")).unwrap();
            let dataset = MvsDataset::open(config.data.transfer_dataset(0, true).unwrap()).unwrap();
            prior_metrics(&Arc::new(dataset), 0, 1).unwrap().unwrap()
        };
        let exact = score(PriorErrors::exact());
        assert!(exact.given.absrel < 0.01, "an exact prior scores (almost) no error: {exact:?}");
        assert!(exact.median_aligned.absrel < 0.01, "{exact:?}");
        let noisy = score(PriorErrors::default());
        assert!(noisy.given.absrel > 1.0 && noisy.given.absrel < 30.0, "{noisy:?}");
        assert_eq!(noisy, score(PriorErrors::default()), "reproducible");
        // A prior wrong only by its global scale (a₀ ∈ [0.8, 1.2] per view): off as given, exact after the median
        // scale; the realistic one keeps some error after it (its smooth fields, blobs and noise).
        let scaled = score(PriorErrors { global_scale: 0.2, ..PriorErrors::exact() });
        assert!(scaled.given.absrel > 1.0 && scaled.median_aligned.absrel < 0.01, "{scaled:?}");
        assert!(noisy.median_aligned.absrel > 0.1 && noisy.median_aligned.absrel < noisy.given.absrel, "{noisy:?}");
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn a_validation_line_says_whether_the_network_beats_the_prior() {
        let m = |absrel: f64| DepthMetrics { absrel, inlier_1_03: 50.0, mae: 1.0, e2: 0.0, e4: 0.0 };
        let network = ValMetrics {
            final_stage: m(3.0),
            stages: vec![m(3.0); 4],
            mono_before_mdr: Some(m(4.5)),
            mono_after_mdr: None,
            final_median_aligned: Some(m(2.0)),
            worse_than_prior: Some(7.5),
            loss: 1.0,
            samples: 8,
        };
        let prior = |given, aligned| PriorMetrics { given: m(given), median_aligned: m(aligned) };
        let line = versus_prior("transfer family", 128, &network, Some(&prior(4.0, 1.5)));
        assert!(line.contains("absrel 3.000%") && line.contains("given prior 4.000%, at 1/8 4.500%"), "{line}");
        assert!(line.contains("the network beats it"), "{line}");
        assert!(line.contains("median scale (structure alone): network 2.000%, prior 1.500%"), "{line}");
        assert!(line.contains("worse than the prior by > 1 % of depth on 7.5% of pixels"), "{line}");
        assert!(versus_prior("x", 1, &network, Some(&prior(2.5, 1.0))).contains("does not beat"));
        assert!(!versus_prior("x", 1, &network, None).contains("prior"));
    }
}
