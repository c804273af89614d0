//! `trainer export --checkpoint RUN_DIR[/step] --out model.safetensors`.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

/// Export options.
#[derive(Args, Debug)]
pub struct ExportArgs {
    /// A run directory (its newest checkpoint), RUN_DIR/best, RUN_DIR/<step> or a checkpoint folder.
    #[arg(long, value_name = "RUN_DIR[/step]")]
    pub checkpoint: PathBuf,
    /// The SafeTensors file to write; the network configuration goes beside it as `<out>.json`.
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
}

/// Writes the weights and the network configuration.
pub fn run(args: ExportArgs) -> Result<()> {
    let e = trainer::export::export(&args.checkpoint, &args.out)?;
    for (dir, why) in &e.skipped {
        eprintln!("warning: skipped checkpoint {}: {why}", dir.display());
    }
    println!("exported {} ({} parameters) from {}", e.weights.display(), e.parameters, e.checkpoint.display());
    println!("network configuration: {}", e.config.display());
    Ok(())
}
