//! `m2depth`: the inference-side commands (training stays in `trainer`), and `import-colmap`, which prepares a
//! user's scene for them. Each subcommand lives in its own module under `commands/`; the library (`eval`) holds
//! what they share.

use anyhow::Result;
use clap::{Parser, Subcommand};

mod commands;

/// M2Depth inference-side tools.
#[derive(Parser, Debug)]
#[command(name = "m2depth", version, about)]
struct Cli {
    /// List every name in error messages about mismatched weight files (the first few by default).
    #[arg(long, global = true)]
    verbose: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Relative inverse depth of one image with Depth Anything V2 (the official `infer_image` path).
    Mono(commands::mono::MonoArgs),
    /// Depth, confidence and D_mono maps of every reference view of a test set, from an exported checkpoint.
    Infer(commands::infer::InferArgs),
    /// Fuse one scan's depth maps into a coloured point cloud (dynamic or geometric consistency).
    Fuse(commands::fuse::FuseArgs),
    /// Point-cloud metrics: DTU accuracy/completeness/overall or Tanks and Temples precision/recall/F-score.
    EvalCloud(commands::eval_cloud::EvalCloudArgs),
    /// Import a COLMAP sparse model and its undistorted images as a scene (`--dataset scene`) for infer and fuse.
    ImportColmap(commands::import_colmap::ImportColmapArgs),
    /// Depth metrics (abs-rel, τ < 1.03, MAE, e2/e4) per stage and for D_mono before/after MDR.
    EvalDepth(commands::eval_depth::EvalDepthArgs),
}

fn main() -> Result<()> {
    common::allocator::keep_freed_memory();
    let cli = Cli::parse();
    model::names::set_verbose(cli.verbose);
    match cli.command {
        Command::Mono(args) => commands::mono::run(&args),
        Command::Infer(args) => commands::infer::run(&args),
        Command::Fuse(args) => commands::fuse::run(&args),
        Command::EvalCloud(args) => commands::eval_cloud::run(&args),
        Command::EvalDepth(args) => commands::eval_depth::run(&args),
        Command::ImportColmap(args) => commands::import_colmap::run(&args),
    }
}
