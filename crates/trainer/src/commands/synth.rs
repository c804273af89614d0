//! `trainer synth`: writes synthetic scenes with exact ground truth in a real dataset layout (`data::synth`).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;
use data::synth::{PriorErrors, SynthConfig, SynthLayout, generate_with_progress};

use crate::commands::names::UnknownName;

#[derive(Args, Debug)]
pub struct SynthArgs {
    /// Layout to write: `dtu` (training layout with Depths_raw), `dtu-test` (scene layout), `blendedmvs`.
    #[arg(long, value_parser = parse_layout)]
    pub layout: SynthLayout,
    /// Output folder (created; existing files are overwritten).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of scenes.
    #[arg(long, default_value_t = 1)]
    pub scenes: usize,
    /// Cameras per scene (DTU has 49).
    #[arg(long, default_value_t = 49)]
    pub views: usize,
    /// Stored image size HxW, multiples of 8 (default: the real data's, dtu 512x640, dtu-test 1200x1600,
    /// blendedmvs 576x768; for `dtu` this is the cropped `Rectified` size).
    #[arg(long, value_parser = data::raster::parse_hw)]
    pub size: Option<[usize; 2]>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Lighting conditions per view in the `dtu` layout (1 … 7).
    #[arg(long, default_value_t = 7)]
    pub lights: usize,
    /// Samples per pixel along each axis (anti-aliasing, 1 … 4).
    #[arg(long, default_value_t = 2)]
    pub supersampling: usize,
    /// Write error-free monocular priors (the priors equal the ground truth).
    #[arg(long)]
    pub exact_priors: bool,
}

fn parse_layout(s: &str) -> Result<SynthLayout, UnknownName> {
    SynthLayout::from_name(s).ok_or_else(|| UnknownName {
        what: "layout",
        got: s.into(),
        expected: "dtu, dtu-test or blendedmvs",
    })
}

pub fn run(args: SynthArgs) -> Result<()> {
    let size = args.size.unwrap_or(args.layout.default_size());
    let mut cfg = SynthConfig::new(args.layout, args.scenes, args.views, size, args.seed);
    cfg.lights = args.lights;
    cfg.supersampling = args.supersampling;
    if args.exact_priors {
        cfg.prior_errors = PriorErrors::exact();
    }
    let start = Instant::now();
    let bar = common::progress::views_bar(args.scenes * args.views, "rendering");
    let summary = generate_with_progress(&cfg, &args.out, &|| bar.inc(1))
        .with_context(|| format!("synth: writing into {}", args.out.display()))?;
    bar.finish_and_clear();
    println!(
        "wrote {} scene(s) × {} views at {}x{} in {:.1} s to {} (list {}, depth range {:.4} … {:.4})",
        summary.scans.len(),
        cfg.views,
        size[0],
        size[1],
        start.elapsed().as_secs_f64(),
        summary.root.display(),
        summary.list.display(),
        summary.depth_min,
        summary.depth_max
    );
    Ok(())
}
