//! `trainer`: trains M2Depth (the default mode), and `trainer export`, `trainer synth`, `trainer inspect`.

mod commands;

use anyhow::Result;
use clap::{Parser, Subcommand};

#[derive(Parser, Debug)]
#[command(
    name = "trainer",
    version,
    about = "Train M2Depth (default: the embedded quickstart recipe on synthetic scenes); export, synthesise and inspect"
)]
struct Cli {
    /// List every name in error messages about mismatched weight files (the first few by default).
    #[arg(long, global = true)]
    verbose: bool,
    #[command(flatten)]
    train: commands::train::TrainArgs,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Write synthetic scenes with exact ground truth in a real dataset layout (dtu, dtu-test, blendedmvs).
    Synth(commands::synth::SynthArgs),
    /// List a dataset's samples from its files (`--json`: one object per line), checking every file.
    Inspect(commands::inspect::InspectArgs),
    /// Write a checkpoint's network as SafeTensors (+ its configuration as JSON beside it) for inference.
    Export(commands::export::ExportArgs),
}

fn main() -> Result<()> {
    common::allocator::keep_freed_memory();
    let cli = Cli::parse();
    model::names::set_verbose(cli.verbose);
    match cli.command {
        None => commands::train::run(cli.train),
        Some(Command::Synth(args)) => commands::synth::run(args),
        Some(Command::Inspect(args)) => commands::inspect::run(args),
        Some(Command::Export(args)) => commands::export::run(args),
    }
}
