//! `m2depth mono`: relative inverse depth of one image with Depth Anything V2, through the official
//! `infer_image` path (paper §III), written as PFM and optionally as a colourised PNG.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, anyhow, bail};
use burn::config::Config;
use common::colormap::colorize;
use data::DepthMap;
use data::formats::pfm;
use model::dfm::preprocess::infer_image;
use model::dfm::{DepthAnythingConfig, load_weights};
use runtime::Backend;

/// Arguments of `m2depth mono`.
#[derive(clap::Args, Debug)]
pub struct MonoArgs {
    /// Depth Anything V2 weights: the official `.pth` or the Hugging Face `model.safetensors`.
    #[arg(long)]
    pub weights: PathBuf,
    /// Input image (PNG or JPEG).
    #[arg(long)]
    pub image: PathBuf,
    /// Output PFM: relative inverse depth at the image's size (larger = nearer).
    #[arg(long)]
    pub out: PathBuf,
    /// Also write a Turbo-coloured PNG of it.
    #[arg(long)]
    pub png: Option<PathBuf>,
    /// Compute backend: flex, ndarray, wgpu or cuda (cuda in a build with `--features cuda`).
    #[arg(long, value_name = "BACKEND", default_value = "flex")]
    pub backend: Backend,
    /// Short-side target of the official pre-processing.
    #[arg(long, default_value_t = 518)]
    pub input_size: usize,
    /// Architecture as a `DepthAnythingConfig` JSON file (default: V2-Small, `vits`).
    #[arg(long)]
    pub model_config: Option<PathBuf>,
}

/// Runs the command and prints one summary line.
pub fn run(args: &MonoArgs) -> Result<()> {
    let device = args.backend.device(0).map_err(|e| anyhow!(e))?;
    let image =
        image::open(&args.image).with_context(|| format!("cannot read image {}", args.image.display()))?.to_rgb8();
    let (width, height) = (image.width() as usize, image.height() as usize);
    let config = match &args.model_config {
        Some(path) => DepthAnythingConfig::load(path).map_err(|e| anyhow!("model config {}: {e}", path.display()))?,
        None => DepthAnythingConfig::vits(),
    };
    let (model, report) = load_weights(config.init(&device), &args.weights)?;
    report.require_complete(&args.weights)?;
    if !report.unused.is_empty() {
        eprintln!(
            "warning: {}: {} tensor(s) not used by the model: {}",
            args.weights.display(),
            report.unused.len(),
            report.unused.join(", ")
        );
    }
    let start = Instant::now();
    let depth = infer_image(&model, image.as_raw(), height, width, args.input_size)?;
    let values: Vec<f32> = depth.to_data().convert::<f32>().try_to_vec::<f32>().map_err(|e| anyhow!("{e:?}"))?;
    let elapsed = start.elapsed();
    if values.len() != width * height {
        bail!("the model returned {} values for the {width}×{height} image", values.len());
    }
    let (min, max) = values.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
    let depth = DepthMap { width, height, data: values };
    pfm::write_depth(&args.out, &depth)?;
    if let Some(png) = &args.png {
        image::RgbImage::from_raw(width as u32, height as u32, colorize(&depth.data))
            .expect("one RGB triple per pixel")
            .save(png)
            .with_context(|| format!("cannot write {}", png.display()))?;
    }
    println!(
        "{}: {width}×{height}, relative inverse depth in [{min:.4}, {max:.4}], {:.2} s on {} ({:?} weights) → {}",
        args.image.display(),
        elapsed.as_secs_f64(),
        args.backend,
        report.layout,
        args.out.display()
    );
    Ok(())
}
