//! The argument groups several subcommands share, each one `#[command(flatten)]` struct, so that a flag reads
//! and means the same in every command that takes it.

use std::path::PathBuf;

use clap::Args;
use data::DatasetKind;
use serde::Serialize;

/// `--dataset KIND --root DIR`: the dataset a command reads.
#[derive(Args, Clone, Debug, Serialize)]
pub struct DatasetArgs {
    /// The dataset's layout: dtu-test, tnt, scene or blendedmvs (or dtu, the training layout); `eval-depth` needs
    /// one with ground-truth depth.
    #[arg(long)]
    pub dataset: DatasetKind,
    /// The dataset's root folder.
    #[arg(long)]
    pub root: PathBuf,
}

/// `--depths DIR`: predictions `m2depth infer` wrote.
#[derive(Args, Clone, Debug, Serialize)]
pub struct DepthsArgs {
    /// `m2depth infer`'s predictions: one scan's folder (`{infer --out}/{scan}`, with its `scan.json`), or for
    /// `eval-depth` also the whole `--out` folder.
    #[arg(long)]
    pub depths: PathBuf,
}
