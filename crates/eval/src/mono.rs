//! `m2depth mono`: relative inverse depth of one image with Depth Anything V2, through the official
//! `infer_image` path (spec §1), written as PFM and optionally as a colourised PNG.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, anyhow, bail};
use burn::config::Config;
use eval::backend::Backend;
use eval::colormap::colorize;
use model::dfm::preprocess::infer_image;
use model::dfm::{DepthAnythingConfig, load_weights};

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
    /// Compute backend: flex, ndarray, wgpu or cuda.
    #[arg(long, default_value = "flex")]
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
    let image = image::open(&args.image)
        .with_context(|| format!("cannot read image {}", args.image.display()))?
        .to_rgb8();
    let (width, height) = (image.width() as usize, image.height() as usize);
    let config = match &args.model_config {
        Some(path) => DepthAnythingConfig::load(path)
            .map_err(|e| anyhow!("model config {}: {e}", path.display()))?,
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
    write_pfm(&args.out, width, height, &values)?;
    if let Some(png) = &args.png {
        image::RgbImage::from_raw(width as u32, height as u32, colorize(&values))
            .expect("one RGB triple per pixel")
            .save(png)
            .with_context(|| format!("cannot write {}", png.display()))?;
    }
    let (lo, hi) = values.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
    println!(
        "{}: {width}×{height}, relative inverse depth in [{lo:.4}, {hi:.4}], {:.2} s on {} ({:?} weights) → {}",
        args.image.display(),
        elapsed.as_secs_f64(),
        args.backend,
        report.layout,
        args.out.display()
    );
    Ok(())
}

/// One-channel little-endian PFM (`Pf`, scale −1), rows bottom to top as the format stores them.
/// `values` are `height · width`, rows top to bottom.
pub fn write_pfm(path: &Path, width: usize, height: usize, values: &[f32]) -> Result<()> {
    if values.len() != width * height {
        bail!("PFM {}: {} values for {width}×{height}", path.display(), values.len());
    }
    let file = File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut out = BufWriter::new(file);
    write!(out, "Pf\n{width} {height}\n-1.0\n")?;
    for row in values.chunks_exact(width).rev() {
        for v in row {
            out.write_all(&v.to_le_bytes())?;
        }
    }
    out.flush().with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pfm_layout_is_bottom_up_little_endian() {
        let path = std::env::temp_dir().join(format!("m2depth-mono-{}.pfm", std::process::id()));
        write_pfm(&path, 2, 2, &[1.0, 2.0, 3.0, 4.0]).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let header = b"Pf\n2 2\n-1.0\n";
        assert_eq!(&bytes[..header.len()], header);
        let vals: Vec<f32> =
            bytes[header.len()..].chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect();
        assert_eq!(vals, vec![3.0, 4.0, 1.0, 2.0]);
        assert!(write_pfm(&path, 3, 2, &[0.0; 4]).is_err());
        std::fs::remove_file(&path).ok();
    }
}
