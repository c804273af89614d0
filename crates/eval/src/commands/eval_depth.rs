//! `m2depth eval-depth`: depth metrics of `infer`'s maps against the dataset's ground truth (paper §IV-B, the
//! RobustMVD protocol: known poses and depth range, no alignment for MVS outputs), per stage and for D_mono
//! before/after MDR, as JSON and a Markdown table (Tables III, V, VI).
//!
//! The ground truth is the loader's: resized and cropped exactly like the input images (nearest), then
//! nearest-down-sampled to each stage, so prediction and GT pixels correspond one to one.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use serde::Serialize;

use common::depth_metrics::{
    DepthEvalOptions, DepthMetrics, DepthMetricsMean, WORSE_MARGIN, depth_metrics, worse_than_reference,
};
use data::datasets::mono_prior_path;
use data::formats::pfm;
use data::{DatasetConfig, DepthMap, MonoPriorSource, MvsDataset};
use eval::predictions::{MapKind, PredictionDir};
use eval::report::{Table, write_results};

use super::args::{DatasetArgs, DepthsArgs};

/// Score predicted depth maps against ground truth.
#[derive(Args, Debug)]
pub struct EvalDepthArgs {
    #[command(flatten)]
    pub predictions: DepthsArgs,
    #[command(flatten)]
    pub data: DatasetArgs,
    /// Scale each prediction by median(GT) / median(prediction) first (RobustMVD's alignment of DFM baselines).
    #[arg(long)]
    pub median_align: bool,
    /// Ignore ground truth outside MIN,MAX (dataset units).
    #[arg(long, value_delimiter = ',', num_args = 2)]
    pub gt_range: Vec<f64>,
    /// Where the JSON goes (the Markdown table goes beside it as `.md`); the table is printed too.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// The rows, in table order: the final depth, the four stages, D_mono before and after MDR.
const ROWS: [&str; 7] = ["final", "stage1", "stage2", "stage3", "stage4", "mono_before", "mono_after"];
/// The row of the dataset's own precomputed prior (`mono_priors/`), at the final resolution, when it has one.
const PRIOR_ROW: &str = "prior";

#[derive(Serialize)]
struct Report {
    median_align: bool,
    /// Mean over views of each output's metrics (absent rows had no maps on disk).
    metrics: BTreeMap<String, DepthMetrics>,
    /// Views scored per output.
    views: BTreeMap<String, usize>,
    /// Views whose reference had no ground truth.
    views_without_gt: usize,
    /// Where the dataset has precomputed priors: the percentage of pixels where the final depth is worse than the
    /// prior by more than 1 % of the depth (`common::depth_metrics::worse_than_reference`), mean over views.
    #[serde(skip_serializing_if = "Option::is_none")]
    worse_than_prior: Option<f64>,
}

pub fn run(args: &EvalDepthArgs) -> Result<()> {
    let scans = scan_dirs(args)?;
    if scans.is_empty() {
        bail!("{}: no scan folder with a scan.json (run `m2depth infer` first)", args.predictions.depths.display());
    }
    let opts = DepthEvalOptions {
        median_align: args.median_align,
        gt_range: (args.gt_range.len() == 2).then(|| (args.gt_range[0], args.gt_range[1])),
        ..Default::default()
    };
    let mut scores = Scores::default();
    for pred in &scans {
        scores.add_scan(pred, args, &opts)?;
    }
    if scores.means.is_empty() {
        bail!("no predicted view had ground truth to compare with ({} views without)", scores.without_gt);
    }
    let (report, table) = scores.report(args.median_align);
    print!("{}", table.to_markdown());
    if let Some(w) = report.worse_than_prior {
        println!("final worse than the prior by > 1 % of depth on {w:.2} % of pixels");
    }
    if let Some(out) = &args.out {
        let md = write_results(out, &report, &table)?;
        eprintln!("wrote {} and {}", out.display(), md.display());
    }
    Ok(())
}

/// The scan folders to score: `--depths` itself when it is one (it holds a `scan.json`), else its sub-folders
/// that are, sorted.
fn scan_dirs(args: &EvalDepthArgs) -> Result<Vec<PredictionDir>> {
    Ok(if PredictionDir::new(&args.predictions.depths).record()?.is_some() {
        vec![PredictionDir::new(&args.predictions.depths)]
    } else {
        let mut dirs: Vec<PathBuf> = std::fs::read_dir(&args.predictions.depths)
            .with_context(|| format!("reading {}", args.predictions.depths.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.join("scan.json").is_file())
            .collect();
        dirs.sort();
        dirs.into_iter().map(PredictionDir::new).collect()
    })
}

/// The metrics gathered so far, per row.
#[derive(Default)]
struct Scores {
    means: BTreeMap<&'static str, DepthMetricsMean>,
    worse_sum: f64,
    worse_views: usize,
    without_gt: usize,
}

impl Scores {
    /// Every view of one scan folder, against the ground truth the loader gives at the inference size.
    fn add_scan(&mut self, pred: &PredictionDir, args: &EvalDepthArgs, opts: &DepthEvalOptions) -> Result<()> {
        let record = pred.record()?.context("scan.json vanished")?;
        // The loader at the inference size gives the GT exactly as the network saw the images.
        let mut cfg = DatasetConfig::new(args.data.dataset, &args.data.root);
        cfg.views = 2;
        cfg.size = Some(record.size);
        cfg.lights = vec![3];
        let views = pred.views()?;
        // The dataset's own prior, read by the loader as training reads it, where the scene has prior files.
        let has_prior =
            !views.is_empty() && views.iter().all(|&v| mono_prior_path(&args.data.root, &record.scan, v).is_file());
        if has_prior {
            cfg.mono_prior = MonoPriorSource::Precomputed;
        }
        let ds = MvsDataset::open(cfg)?;
        let scan_index = ds
            .scans()
            .iter()
            .position(|s| s.name == record.scan)
            .with_context(|| format!("scan `{}` is not in {}", record.scan, args.data.root.display()))?;
        for view in views {
            let Some(index) = ds.entries().iter().position(|e| e.scan == scan_index && e.ref_view == view) else {
                bail!("{}: view {view} is no reference of the dataset", record.scan);
            };
            let sample = ds.load(index)?;
            let Some(gt) = sample.depth_gt.as_ref() else {
                self.without_gt += 1;
                continue;
            };
            // Predictions are in file units; the loader's GT carries the per-scan factor.
            let unscale = 1.0 / sample.depth_scale;
            let gt: Vec<DepthMap> = gt.iter().map(|m| m.map(|d| d * unscale)).collect();
            let prior = sample.mono_prior.as_ref().map(|p| p.map(|d| d * unscale));
            if let Some(prior) = &prior
                && let Some(m) = depth_metrics(&prior.data, &gt[3].data, None, opts)
            {
                self.means.entry(PRIOR_ROW).or_default().add(&m);
            }
            for row in ROWS {
                self.add_row(pred, view, row, &gt, prior.as_ref(), opts)?;
            }
        }
        Ok(())
    }

    /// One row's map of one view (skipped when it is not on disk) against its stage's ground truth; the final map
    /// also against the prior.
    fn add_row(
        &mut self,
        pred: &PredictionDir,
        view: usize,
        row: &'static str,
        gt: &[DepthMap],
        prior: Option<&DepthMap>,
        opts: &DepthEvalOptions,
    ) -> Result<()> {
        let (kind, stage, gt_level) = match row {
            "final" => (MapKind::Depth, None, 3),
            "mono_before" => (MapKind::MonoBefore, None, 0),
            "mono_after" => (MapKind::MonoAfter, None, 3),
            s => (
                MapKind::Depth,
                Some(s[5..].parse::<usize>().expect("stage row")),
                s[5..].parse::<usize>().expect("stage row") - 1,
            ),
        };
        let path = pred.map(kind, stage, view);
        if !path.is_file() {
            return Ok(());
        }
        let map = pfm::read_depth(&path)?;
        let g = &gt[gt_level];
        if (map.width, map.height) != (g.width, g.height) {
            bail!("{}: {}×{}, its ground truth is {}×{}", path.display(), map.width, map.height, g.width, g.height);
        }
        if let Some(m) = depth_metrics(&map.data, &g.data, None, opts) {
            self.means.entry(row).or_default().add(&m);
        }
        // The final map, read once for its row, also against the prior on the same pixels.
        if row == "final"
            && let Some(prior) = prior
            && let Some(w) = worse_than_reference(&map.data, &prior.data, &g.data, None, WORSE_MARGIN, opts)
        {
            self.worse_sum += w;
            self.worse_views += 1;
        }
        Ok(())
    }

    /// The means as the JSON report and the Markdown table, rows in table order.
    fn report(&self, median_align: bool) -> (Report, Table) {
        let mut table = Table::new(["output", "abs-rel (%)", "τ<1.03 (%)", "MAE", "e2 (%)", "e4 (%)", "views"]);
        let mut report = Report {
            median_align,
            metrics: BTreeMap::new(),
            views: BTreeMap::new(),
            views_without_gt: self.without_gt,
            worse_than_prior: (self.worse_views > 0).then(|| self.worse_sum / self.worse_views as f64),
        };
        for row in ROWS.into_iter().chain([PRIOR_ROW]) {
            let Some(mean) = self.means.get(row) else { continue };
            let m = mean.mean().expect("non-empty");
            table.push([
                row.to_string(),
                format!("{:.2}", m.absrel),
                format!("{:.2}", m.inlier_1_03),
                format!("{:.3}", m.mae),
                format!("{:.2}", m.e2),
                format!("{:.2}", m.e4),
                mean.count().to_string(),
            ]);
            report.metrics.insert(row.to_string(), m);
            report.views.insert(row.to_string(), mean.count());
        }
        (report, table)
    }
}
