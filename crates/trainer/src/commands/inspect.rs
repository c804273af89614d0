//! `trainer inspect`: lists a dataset's samples from its files, checking every file each sample names (cams
//! parsed, images and PFMs decoded in full, sizes compared; `data::MvsDataset::verify`), and exits non-zero
//! naming the first unreadable or malformed file. `--json`: one JSON object per line.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use data::formats::cam::DepthLine;
use data::{DatasetConfig, DatasetKind, MvsDataset};

use crate::commands::names::UnknownName;

#[derive(Args, Debug)]
pub struct InspectArgs {
    /// Layout: `dtu` (training), `dtu-test`, `tnt`, `scene` (all three the scene layout) or `blendedmvs`.
    #[arg(long)]
    pub dataset: DatasetKind,
    /// The dataset's root folder.
    #[arg(long)]
    pub root: PathBuf,
    /// Scan / scene list (default: every scan under the root).
    #[arg(long)]
    pub list: Option<PathBuf>,
    /// Print one JSON object per sample.
    #[arg(long)]
    pub json: bool,
    /// Views per sample, counting the reference (references with fewer sources are left out).
    #[arg(long, default_value_t = 5)]
    pub views: usize,
    /// Reading of two-value depth lines: `auto` (second > first: a maximum, else an interval), `min-interval`,
    /// `min-max`.
    #[arg(long, value_parser = parse_depth_line, default_value = "auto")]
    pub depth_line: DepthLine,
    /// DTU lighting indices, comma-separated (default: all seven).
    #[arg(long, value_delimiter = ',')]
    pub lights: Option<Vec<usize>>,
}

fn parse_depth_line(s: &str) -> Result<DepthLine, UnknownName> {
    match s {
        "auto" => Ok(DepthLine::Auto),
        "min-interval" => Ok(DepthLine::MinInterval),
        "min-max" => Ok(DepthLine::MinMax),
        _ => Err(UnknownName { what: "depth-line rule", got: s.into(), expected: "auto, min-interval or min-max" }),
    }
}

pub fn run(args: InspectArgs) -> Result<()> {
    let mut cfg = DatasetConfig::new(args.dataset, &args.root);
    cfg.list = args.list.clone();
    cfg.views = args.views;
    cfg.depth_range.line = args.depth_line;
    if let Some(lights) = args.lights {
        cfg.lights = lights;
    }
    let ds = MvsDataset::open(cfg).with_context(|| format!("inspect: cannot open {}", args.root.display()))?;
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let mut checked = std::collections::HashSet::new();
    for i in 0..ds.len() {
        let d = ds.verify(i, &mut checked).context("inspect")?;
        let line = if args.json {
            serde_json::to_string(&d)?
        } else {
            format!(
                "{} ref {:>4} src {:?}{} depth {:.4} … {:.4}  {}",
                d.scan,
                d.ref_view,
                d.src_views,
                d.light.map(|l| format!(" light {l}")).unwrap_or_default(),
                d.depth_min,
                d.depth_max,
                d.image_paths[0].display()
            )
        };
        if let Err(e) = writeln!(out, "{line}") {
            // A closed pipe (`| head`) ends the listing quietly.
            if e.kind() == std::io::ErrorKind::BrokenPipe {
                return Ok(());
            }
            return Err(e.into());
        }
    }
    out.flush().ok();
    eprintln!(
        "{} samples in {} scan(s); {} reference view(s) left out for having fewer than {} sources",
        ds.len(),
        ds.scans().len(),
        ds.skipped(),
        args.views - 1
    );
    Ok(())
}
