//! `m2depth`: the inference-side commands (training stays in `trainer`). Each subcommand lives in its own
//! module next to this file; the library (`eval`) holds what they share.

use anyhow::Result;
use clap::{Parser, Subcommand};

mod mono;

/// M2Depth inference-side tools.
#[derive(Parser, Debug)]
#[command(name = "m2depth", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Relative inverse depth of one image with Depth Anything V2 (the official `infer_image` path).
    Mono(mono::MonoArgs),
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Command::Mono(args) => mono::run(&args),
    }
}
