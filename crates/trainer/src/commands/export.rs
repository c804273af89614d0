//! `trainer export --run RUN_DIR[/STEP] --out model.safetensors` (`--checkpoint`, the flag's earlier name, takes
//! the same).

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

/// Export options.
#[derive(Args, Debug)]
pub struct ExportArgs {
    /// The training run to export: a run directory (its newest good checkpoint), RUN_DIR/best, RUN_DIR/<step>
    /// or a checkpoint folder (RUN_DIR/checkpoints/step-…).
    #[arg(long, value_name = "RUN_DIR[/STEP]", required_unless_present = "checkpoint", conflicts_with = "checkpoint")]
    pub run: Option<PathBuf>,
    /// The same as --run (its earlier name, kept for existing scripts): a training run or checkpoint folder, not
    /// the exported SafeTensors file that `m2depth infer --checkpoint` takes.
    #[arg(long, value_name = "RUN_DIR[/STEP]")]
    pub checkpoint: Option<PathBuf>,
    /// The SafeTensors file to write (what `m2depth infer --checkpoint` reads); the network configuration goes
    /// beside it as `<out>.json`.
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
}

/// Writes the weights and the network configuration.
pub fn run(args: ExportArgs) -> Result<()> {
    let Some(source) = args.run.as_ref().or(args.checkpoint.as_ref()) else {
        anyhow::bail!("`trainer export` needs --run RUN_DIR[/STEP]");
    };
    let e = trainer::run_dir::export::export(source, &args.out)?;
    for (dir, why) in &e.skipped {
        eprintln!("warning: skipped checkpoint {}: {why}", dir.display());
    }
    println!("exported {} ({} parameters) from {}", e.weights.display(), e.parameters, e.checkpoint.display());
    println!("network configuration: {}", e.config.display());
    Ok(())
}
