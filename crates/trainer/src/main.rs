//! `trainer`: trains M2Depth (the default mode), and `trainer synth`, `trainer inspect`.

mod commands;

use anyhow::Result;
use clap::{CommandFactory, Parser, Subcommand};

#[derive(Parser, Debug)]
#[command(name = "trainer", version, about = "Train M2Depth; synthesise and inspect datasets")]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Write synthetic scenes with exact ground truth in a real dataset layout (dtu, dtu-test, blendedmvs).
    Synth(commands::synth::SynthArgs),
    /// List a dataset's samples from its files (`--json`: one object per line), checking every file.
    Inspect(commands::inspect::InspectArgs),
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Some(Command::Synth(args)) => commands::synth::run(args),
        Some(Command::Inspect(args)) => commands::inspect::run(args),
        None => {
            Cli::command().print_help()?;
            Ok(())
        }
    }
}
