//! Inference on test scenes (paper §IV-A, "Testing"): samples from the loaders at the evaluation size (DTU: the
//! paper's 832×1152, reached by resizing 1200×1600 by 0.72 and centre-cropping, K adjusted by the same map: our
//! choice, DESIGN.md "Choices"), the network, and the per-view outputs in the layout of [`crate::predictions`].
//!
//! The loop is independent of how the network is built: it calls a forward function on one-sample batches, so the
//! `infer` command plugs in the exported checkpoint and tests plug in a known function.

pub mod network;
pub mod writer;

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use burn::tensor::Device;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde::{Deserialize, Serialize};

use data::{DatasetConfig, MvsDataset, MvsSample};
use model::outputs::{CascadeInput, CascadeOutput};

use crate::error::EvalError;
use crate::predictions::{PredictionDir, ScanRecord};
use writer::{ViewMaps, WriteOptions, peak_memory_bytes, write_view};

/// Which references to run.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct InferOptions {
    /// Only these scans (all when empty).
    pub scans: Vec<String>,
    /// The sparse-view protocol's explicit view set: each of these views is the reference in turn, the others
    /// its sources (V = their number). `None`: every reference of the pair file with its V − 1 best sources.
    pub view_ids: Option<Vec<usize>>,
    /// At most this many references per scan (quick runs); `None` = all.
    pub max_views: Option<usize>,
    /// What to write besides the final depth, confidence and camera.
    pub write: WriteOptions,
    /// Draw a progress bar on stderr (hidden when stderr is not a terminal).
    pub progress: bool,
}

/// Time of one reference view.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ViewTiming {
    /// The scan.
    pub scan: String,
    /// The reference view id.
    pub view: usize,
    /// Forward pass and read-back of the outputs (not the loading and writing).
    pub seconds: f64,
}

/// What a run did (`infer.json` holds it with the run's settings).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InferSummary {
    /// Reference views run.
    pub views: usize,
    /// Mean forward seconds per view, the first view (warm-up: kernel selection, allocations) excluded when
    /// there are more.
    pub seconds_per_view: f64,
    /// Wall time of the whole run, loading and writing included, seconds.
    pub seconds_total: f64,
    /// Peak resident memory of the process (VmHWM), bytes.
    pub peak_memory_bytes: Option<u64>,
    /// Each view's time, in run order.
    pub timings: Vec<ViewTiming>,
}

/// One sample to run: the scan, the reference, and how to load it.
enum Job {
    /// A dataset entry (the pair file's best V − 1 sources).
    Entry(usize),
    /// An explicit reference and its sources.
    Explicit { scan: String, reference: usize, sources: Vec<usize> },
}

/// The network's input for a one-sample batch ([`runtime::sample_input`]).
pub fn cascade_input(sample: MvsSample, device: &Device) -> Result<CascadeInput, EvalError> {
    Ok(runtime::sample_input(sample, device)?)
}

/// Runs `forward` on every selected reference of the dataset `cfg` and writes the outputs under `out`.
pub fn run_dataset(
    cfg: DatasetConfig,
    opts: &InferOptions,
    out: &Path,
    device: &Device,
    forward: &mut dyn FnMut(CascadeInput) -> Result<CascadeOutput, EvalError>,
) -> Result<InferSummary, EvalError> {
    let views = match &opts.view_ids {
        Some(ids) if ids.len() >= 2 => ids.len(),
        Some(ids) => return Err(EvalError::invalid("view ids", format!("{ids:?}: need at least two views"))),
        None => cfg.views,
    };
    let ds = MvsDataset::open(DatasetConfig { views: if opts.view_ids.is_some() { 2 } else { views }, ..cfg.clone() })?;
    let wanted = |name: &str| opts.scans.is_empty() || opts.scans.iter().any(|s| s == name);
    for s in &opts.scans {
        if !ds.scans().iter().any(|x| &x.name == s) {
            return Err(EvalError::invalid("scans", format!("`{s}` is not in {}", cfg.root.display())));
        }
    }
    let mut jobs: Vec<Job> = Vec::new();
    for (si, scan) in ds.scans().iter().enumerate().filter(|(_, s)| wanted(&s.name)) {
        let mut scan_jobs: Vec<Job> = match &opts.view_ids {
            Some(ids) => ids
                .iter()
                .map(|&r| Job::Explicit {
                    scan: scan.name.clone(),
                    reference: r,
                    sources: ids.iter().copied().filter(|&s| s != r).collect(),
                })
                .collect(),
            None => ds.entries().iter().enumerate().filter(|(_, e)| e.scan == si).map(|(i, _)| Job::Entry(i)).collect(),
        };
        if let Some(n) = opts.max_views {
            scan_jobs.truncate(n);
        }
        jobs.extend(scan_jobs);
    }
    if jobs.is_empty() {
        return Err(EvalError::invalid(cfg.root.display().to_string(), "no reference view to run"));
    }

    let bar = ProgressBar::new(jobs.len() as u64);
    bar.set_draw_target(if opts.progress { ProgressDrawTarget::stderr() } else { ProgressDrawTarget::hidden() });
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} views  {elapsed_precise} (eta {eta})  {msg}")
            .map_err(|e| EvalError::invalid("progress bar", e.to_string()))?,
    );
    let started = Instant::now();
    let mut timings = Vec::with_capacity(jobs.len());
    let mut records: BTreeMap<String, ScanRecord> = BTreeMap::new();
    for job in &jobs {
        let sample = match job {
            Job::Entry(i) => ds.load(*i)?,
            Job::Explicit { scan, reference, sources } => ds.load_views(scan, *reference, sources)?,
        };
        bar.set_message(format!("{} view {}", sample.scan, sample.ref_view));
        let (scan, reference, sources, scale) =
            (sample.scan.clone(), sample.ref_view, sample.src_views.clone(), sample.depth_scale);
        let camera = sample.cameras[0].with_scene_scale(1.0 / scale as f64);
        let range = (sample.depth_min as f64 / scale as f64, sample.depth_max as f64 / scale as f64);
        let (h, w) = sample.size();
        let input = cascade_input(sample, device)?;
        let t0 = Instant::now();
        let output = forward(input)?;
        let maps = ViewMaps::from_output(&output, 0, scale)?;
        let seconds = t0.elapsed().as_secs_f64();
        drop(output);
        let pred = PredictionDir::new(out.join(&scan));
        write_view(&pred, reference, &maps, &camera, range, opts.write)?;
        let record = records.entry(scan.clone()).or_insert_with(|| ScanRecord {
            scan: scan.clone(),
            size: [h, w],
            views,
            view_ids: opts.view_ids.clone(),
            sources: BTreeMap::new(),
        });
        record.sources.insert(reference, sources);
        pred.write_record(record)?;
        timings.push(ViewTiming { scan, view: reference, seconds });
        bar.inc(1);
    }
    bar.finish_and_clear();
    let steady: Vec<f64> = timings.iter().skip(usize::from(timings.len() > 1)).map(|t| t.seconds).collect();
    Ok(InferSummary {
        views: timings.len(),
        seconds_per_view: steady.iter().sum::<f64>() / steady.len() as f64,
        seconds_total: started.elapsed().as_secs_f64(),
        peak_memory_bytes: peak_memory_bytes(),
        timings,
    })
}

#[cfg(test)]
mod tests;
