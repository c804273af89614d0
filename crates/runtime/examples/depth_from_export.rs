//! Depth maps of a scene from an exported network, through the library alone (`runtime::Network`): every
//! reference view of the scene with its best sources, one line each, and optionally each depth map as a PFM.
//!
//! ```text
//! cargo run --release -p trainer -- export --run runs/quickstart --out /tmp/quickstart.safetensors
//! cargo run --release -p trainer -- synth --layout dtu-test --out /tmp/scene --scenes 1 --views 5 --size 256x320
//! cargo run --release -p runtime --example depth_from_export -- /tmp/quickstart.safetensors /tmp/scene \
//!     --prior precomputed --views 3 --size 256x320 --out /tmp/depths
//! ```
//!
//! Arguments: the exported weights (`.safetensors`, the `.json` beside it), a root in the scene layout
//! (`{scan}/images`, `{scan}/cams`, `{scan}/pair.txt`); `--views V` (default 3), `--size HxW` (multiples of 64;
//! default: the stored size), `--prior dfm|precomputed` (default dfm: the export's Depth Anything V2; precomputed:
//! `mono_priors/{scan}/{id:08}.pfm`), `--out DIR` (writes `DIR/{scan}/{id:08}.pfm`).

use std::error::Error;
use std::path::PathBuf;

use burn::tensor::Device;
use data::formats::pfm;
use data::{DatasetConfig, DatasetKind, MvsDataset};
use runtime::{Network, Prior};

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run() -> Result<(), Box<dyn Error>> {
    let mut args = std::env::args().skip(1);
    let mut positional = Vec::new();
    let (mut views, mut size, mut prior, mut out) = (3, None, Prior::Dfm, None::<PathBuf>);
    while let Some(arg) = args.next() {
        let mut value = || args.next().ok_or_else(|| format!("{arg} needs a value"));
        match arg.as_str() {
            "--views" => views = value()?.parse()?,
            "--size" => size = Some(data::raster::parse_hw(&value()?)?),
            "--prior" => {
                prior = match value()?.as_str() {
                    "dfm" => Prior::Dfm,
                    "precomputed" => Prior::Precomputed,
                    other => return Err(format!("--prior {other}: expected dfm or precomputed").into()),
                }
            }
            "--out" => out = Some(value()?.into()),
            _ if arg.starts_with("--") => return Err(format!("unknown option {arg}").into()),
            _ => positional.push(PathBuf::from(arg)),
        }
    }
    let [checkpoint, root] = <[PathBuf; 2]>::try_from(positional)
        .map_err(|_| "usage: depth_from_export CHECKPOINT.safetensors SCENE_ROOT [--views V] [--size HxW] [--prior dfm|precomputed] [--out DIR]")?;

    let device = Device::flex();
    let network = Network::load(&checkpoint, &device)?;
    let mut scene = DatasetConfig::new(DatasetKind::Scene, root);
    scene.views = views;
    scene.size = size;
    scene.mono_prior = network.prior_source(prior)?;
    let dataset = MvsDataset::open(scene)?;
    for i in 0..dataset.len() {
        let sample = dataset.load(i)?;
        // The sample's depths carry the loader's per-scan factor (BlendedMVS); the maps come back without it.
        let unscale = 1.0 / sample.depth_scale;
        let (scan, view) = (sample.scan.clone(), sample.ref_view);
        let range = (sample.depth_min * unscale, sample.depth_max * unscale);
        let maps = network.infer(sample, &device)?;
        let mut sorted = maps.depth.data.clone();
        sorted.sort_by(f32::total_cmp);
        let confidence = maps.confidence.data.iter().sum::<f32>() / maps.confidence.data.len() as f32;
        println!(
            "{scan} view {view}: {}x{} depth, median {:.3} (range {:.3} … {:.3}), mean confidence {confidence:.3}",
            maps.depth.height,
            maps.depth.width,
            sorted[sorted.len() / 2],
            range.0,
            range.1
        );
        if let Some(dir) = &out {
            std::fs::create_dir_all(dir.join(&scan))?;
            let depth =
                pfm::Pfm { width: maps.depth.width, height: maps.depth.height, channels: 1, data: maps.depth.data };
            pfm::write(&dir.join(&scan).join(format!("{view:08}.pfm")), &depth, pfm::Endian::Little)?;
        }
    }
    Ok(())
}
