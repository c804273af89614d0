//! `m2depth import-colmap`: a COLMAP sparse model and its (undistorted) images → one scene of our scene layout,
//! which `infer` and `fuse` read with `--dataset scene` (rules: `data::formats::colmap::import`).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;

use data::formats::colmap::import::{DepthRangeChoice, ImportOptions, import};

/// Import a COLMAP reconstruction (PINHOLE / SIMPLE_PINHOLE cameras: run `colmap image_undistorter` first).
#[derive(Args, Debug)]
pub struct ImportColmapArgs {
    /// The COLMAP model folder: cameras, images and points3D as .bin or .txt (image_undistorter's DENSE/sparse).
    #[arg(long)]
    pub sparse: PathBuf,
    /// The folder the model's image names are relative to (image_undistorter's DENSE/images).
    #[arg(long)]
    pub images: PathBuf,
    /// The scene to write, ROOT/SCENE; `infer`/`fuse` then take `--dataset scene --root ROOT`. An earlier import
    /// there is replaced; any other existing folder is refused.
    #[arg(long)]
    pub out: PathBuf,
    /// At most this many views, evenly spaced in image-name order (default: every registered image).
    #[arg(long)]
    pub max_views: Option<usize>,
    /// `auto` (per view from its sparse points: 0.75 × 1st percentile … 1.25 × 99th percentile of their depths)
    /// or MIN,MAX for every view, in the model's units.
    #[arg(long, default_value = "auto")]
    pub depth_range: DepthRangeChoice,
    /// Hypothesis count written on each cam's depth line (the network takes its own from the checkpoint).
    #[arg(long, default_value_t = 192)]
    pub num_depths: usize,
    /// Interval scale of the depth line: interval = (max − min) / (num_depths − 1) / interval_scale.
    #[arg(long, default_value_t = 1.0)]
    pub interval_scale: f64,
}

pub fn run(args: &ImportColmapArgs) -> Result<()> {
    let opts = ImportOptions {
        max_views: args.max_views,
        depth_range: args.depth_range,
        num_depths: args.num_depths,
        interval_scale: args.interval_scale,
    };
    let s = import(&args.sparse, &args.images, &args.out, &opts)
        .with_context(|| format!("importing the COLMAP model {}", args.sparse.display()))?;
    let (lo, hi) =
        s.views.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), v| (lo.min(v.depth_min), hi.max(v.depth_max)));
    let w = s.views.iter().map(|v| v.points).collect::<Vec<_>>();
    println!(
        "imported {} of {} registered images ({} model, {} 3-D points, {} … {} per view) into {}; depth range {:.4} … \
         {:.4} (model units); image names in {}",
        s.views.len(),
        s.registered,
        s.format,
        s.points,
        w.iter().min().unwrap_or(&0),
        w.iter().max().unwrap_or(&0),
        s.scene_dir.display(),
        lo,
        hi,
        s.scene_dir.join(data::formats::colmap::import::NAMES_FILE).display()
    );
    if !s.without_points.is_empty() {
        eprintln!(
            "note: views {:?} observe no sparse point in front of them and got the depth range of the whole scene",
            s.without_points
        );
    }
    if !s.without_sources.is_empty() {
        eprintln!(
            "note: views {:?} share no sparse point with any other view: they have no sources in pair.txt and are \
             skipped as references",
            s.without_sources
        );
    }
    let root =
        args.out.parent().filter(|p| !p.as_os_str().is_empty()).map_or_else(|| PathBuf::from("."), PathBuf::from);
    println!(
        "next: m2depth infer --checkpoint MODEL.safetensors --dataset scene --root {} --scans {} --out PRED",
        root.display(),
        args.out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
    );
    Ok(())
}
