//! `m2depth infer`: an exported checkpoint on every reference view of a test set (paper §IV-A, "Testing").

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use serde::Serialize;

use super::args::DatasetArgs;
use data::{DatasetConfig, DatasetKind, MvsDataset};
use eval::EvalError;
use eval::infer::writer::WriteOptions;
use eval::infer::{InferOptions, InferSummary, run_dataset};
use runtime::{Backend, LoadOptions, Network, Prior};

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum PriorArg {
    /// The checkpoint's frozen Depth Anything V2-Small on the reference image (or --dfm-weights).
    Dfm,
    /// The dataset's `mono_priors/{scan}/{id:08}.pfm`.
    Precomputed,
}

/// Depth maps of a test set from an exported checkpoint.
#[derive(Args, Debug, Serialize)]
pub struct InferArgs {
    /// The exported weights (`trainer export --run RUN_DIR --out FILE`, a SafeTensors file); the network
    /// configuration is read from the `.json` beside it. Not a training run or checkpoint folder: export those
    /// first.
    #[arg(long, value_name = "FILE")]
    pub checkpoint: PathBuf,
    #[command(flatten)]
    #[serde(flatten)]
    pub data: DatasetArgs,
    /// Output folder: one prediction folder per scan, and infer.json.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// V, counting the reference.
    #[arg(long, default_value_t = 5)]
    pub views: usize,
    /// Input size HxW, multiples of 64. Default: the protocol's size for images stored at the protocol's size
    /// (DTU 1200x1600 -> 832x1152, Tanks and Temples 1080x1920 -> 1088x1920, BlendedMVS 576x768), otherwise the
    /// stored size rounded down to multiples of 64 (never upscaled). Images are resized to cover it and
    /// centre-cropped, K updated alike (the sizes are the paper's, §IV-A; the crop is ours, DESIGN.md "Choices");
    /// the first line printed says which size and scale.
    #[arg(long)]
    pub size: Option<String>,
    /// Sparse-view protocol: exactly these views, each the reference in turn with the others as sources
    /// (V = their number), e.g. 22,25,28.
    #[arg(long, value_delimiter = ',')]
    pub view_ids: Vec<usize>,
    /// Test-time MDR iterations K per stage, e.g. 12,8,5,3 (default: the checkpoint's).
    #[arg(long, value_delimiter = ',')]
    pub iters: Vec<usize>,
    /// Compute backend: flex, ndarray, wgpu or cuda (cuda in a build with `--features cuda`).
    #[arg(long, value_name = "BACKEND", default_value = "flex")]
    #[serde(serialize_with = "as_display")]
    pub backend: Backend,
    /// GPU ordinal for wgpu / cuda.
    #[arg(long, default_value_t = 0)]
    pub device: usize,
    /// Where D_mono comes from.
    #[arg(long, value_enum, default_value = "dfm")]
    pub mono_prior: PriorArg,
    /// Depth Anything V2-Small weights (`depth_anything_v2_vits.pth` or the Hugging Face safetensors) to use
    /// instead of the DFM weights exported with the checkpoint.
    #[arg(long)]
    pub dfm_weights: Option<PathBuf>,
    /// Only these scans (comma-separated).
    #[arg(long, value_delimiter = ',')]
    pub scans: Vec<String>,
    /// A scan list file (e.g. datasets/dtu/lists/test.txt).
    #[arg(long)]
    pub list: Option<PathBuf>,
    /// At most this many reference views per scan (quick runs, timing).
    #[arg(long)]
    pub max_views: Option<usize>,
    /// Also write each stage's depth and confidence (for per-stage `eval-depth`).
    #[arg(long)]
    pub save_stages: bool,
    /// Skip the colourised PNGs.
    #[arg(long)]
    pub no_png: bool,
}

fn as_display<S: serde::Serializer, T: std::fmt::Display>(v: &T, s: S) -> std::result::Result<S::Ok, S::Error> {
    s.collect_str(v)
}

#[derive(Serialize)]
struct RunRecord<'a> {
    args: &'a InferArgs,
    size: [usize; 2],
    device: String,
    #[serde(flatten)]
    summary: &'a InferSummary,
}

fn parse_size(s: &str) -> Result<[usize; 2]> {
    let [h, w] = data::raster::parse_hw(s).context("--size")?;
    if h % 64 != 0 || w % 64 != 0 {
        bail!("--size {h}x{w}: H and W must be multiples of 64");
    }
    Ok([h, w])
}

/// The input size without `--size`, from the stored image size `[H, W]`: a benchmark's evaluation size where the
/// images are stored at that benchmark's size, else the stored size rounded down to multiples of 64 (at least 64).
pub fn default_size(kind: DatasetKind, [h, w]: [usize; 2]) -> [usize; 2] {
    match (kind, [h, w]) {
        (DatasetKind::DtuTest | DatasetKind::Dtu, [1200, 1600]) => [832, 1152],
        (DatasetKind::Tnt, [1080, 1920]) => [1088, 1920],
        _ => [h, w].map(|x| (x / 64 * 64).max(64)),
    }
}

/// The scale of the cover-resize to `size` from `stored` (both `[H, W]`), as the loaders apply it.
fn cover_scale(size: [usize; 2], stored: [usize; 2]) -> f64 {
    (size[0] as f64 / stored[0] as f64).max(size[1] as f64 / stored[1] as f64)
}

pub fn run(args: &InferArgs) -> Result<()> {
    if args.checkpoint.is_dir() {
        bail!(
            "--checkpoint {0} is a folder: `m2depth infer` reads the SafeTensors file that `trainer export` writes \
             (`trainer export --run {0} --out FILE`, then `--checkpoint FILE`)",
            args.checkpoint.display()
        );
    }
    let kind = args.data.dataset;
    let mut probe = DatasetConfig::new(kind, &args.data.root);
    probe.views = args.views;
    probe.list = args.list.clone();
    probe.lights = vec![3];
    let first = MvsDataset::open(probe).and_then(|d| d.describe(0)).context("reading the first sample's image size")?;
    let stored = [first.image_size[1], first.image_size[0]];
    let size = match &args.size {
        Some(s) => parse_size(s)?,
        None => default_size(kind, stored),
    };
    println!(
        "input {}x{} (stored {}x{}, scale {:.3}{})",
        size[0],
        size[1],
        stored[0],
        stored[1],
        cover_scale(size, stored),
        if args.size.is_some() { "" } else { "; --size to change" }
    );
    let size = Some(size);
    let iters = match args.iters.as_slice() {
        [] => None,
        [a, b, c, d] => Some([*a, *b, *c, *d]),
        other => bail!("--iters needs four values (one K per stage), got {other:?}"),
    };
    if !(args.backend.is_compiled()) {
        bail!("backend {} is not compiled into this build (rebuild with --features cuda)", args.backend);
    }
    let device = args.backend.device(args.device).map_err(anyhow::Error::msg)?;
    let options = LoadOptions { test_iterations: iters, dfm_weights: args.dfm_weights.clone() };
    let network = Network::load_with(&args.checkpoint, &options, &device)
        .map_err(EvalError::from)
        .with_context(|| format!("loading {}", args.checkpoint.display()))?;
    let prior = match args.mono_prior {
        PriorArg::Dfm => Prior::Dfm,
        PriorArg::Precomputed => Prior::Precomputed,
    };
    let Ok(mono_prior) = network.prior_source(prior) else {
        bail!(
            "{} has no DFM (trained on precomputed priors without side-view attention): use --mono-prior precomputed, \
             or --dfm-weights with the official Depth Anything V2-Small checkpoint",
            args.checkpoint.display()
        );
    };

    let mut cfg = DatasetConfig::new(kind, &args.data.root);
    cfg.views = args.views;
    cfg.size = size;
    cfg.list = args.list.clone();
    cfg.lights = vec![3];
    cfg.mono_prior = mono_prior;
    let opts = InferOptions {
        scans: args.scans.clone(),
        view_ids: (!args.view_ids.is_empty()).then(|| args.view_ids.clone()),
        max_views: args.max_views,
        write: WriteOptions { stages: args.save_stages, pngs: !args.no_png },
        progress: true,
    };
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let summary = run_dataset(cfg, &opts, &args.out, &device, &mut |input| Ok(network.forward(input)?))?;
    let first = summary.timings.first().map(|t| t.scan.clone()).unwrap_or_default();
    let used_size = eval::predictions::PredictionDir::new(args.out.join(&first)).record()?.map_or([0, 0], |r| r.size);
    let record = RunRecord { args, size: used_size, device: format!("{:?}", device), summary: &summary };
    let path = args.out.join("infer.json");
    common::atomic::write_file(&path, (serde_json::to_string_pretty(&record)? + "\n").as_bytes())
        .with_context(|| format!("writing {}", path.display()))?;
    let gib = summary
        .peak_memory_bytes
        .map_or_else(|| "n/a".into(), |b| format!("{:.2} GiB", b as f64 / (1u64 << 30) as f64));
    println!(
        "{} views at {}x{} on {}: {:.2} s/view (first view excluded), {:.1} s total, peak memory (VmHWM) {gib}; wrote {}",
        summary.views,
        used_size[0],
        used_size[1],
        args.backend,
        summary.seconds_per_view,
        summary.seconds_total,
        args.out.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_size_keeps_the_protocols_and_never_upscales() {
        assert_eq!(default_size(DatasetKind::DtuTest, [1200, 1600]), [832, 1152]);
        assert_eq!(default_size(DatasetKind::Tnt, [1080, 1920]), [1088, 1920]);
        assert_eq!(default_size(DatasetKind::BlendedMvs, [576, 768]), [576, 768]);
        // Any other stored size: rounded down to multiples of 64, not the protocol's size.
        assert_eq!(default_size(DatasetKind::DtuTest, [128, 192]), [128, 192]);
        assert_eq!(default_size(DatasetKind::DtuTest, [96, 160]), [64, 128]);
        assert_eq!(default_size(DatasetKind::Tnt, [720, 1280]), [704, 1280]);
        assert_eq!(default_size(DatasetKind::Scene, [40, 700]), [64, 640]);
        assert!((cover_scale([64, 128], [96, 160]) - 0.8).abs() < 1e-12);
    }
}
