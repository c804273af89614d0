//! Data loading at the DTU recipe's settings, one loader thread: samples per second of `MvsDataset::load` (read
//! the 1200×1600 `Depths_raw` PFMs and 512×640 PNGs of V views, the cams and the pair file, crop and scale,
//! augment, build the per-stage ground truth), as `configs/dtu.toml`'s training split asks for it.
//!
//! ```sh
//! trainer synth --layout dtu --out /tmp/dtu --scenes 1 --views 7 --lights 2 --supersampling 1   # the real sizes
//! RAYON_NUM_THREADS=1 cargo run --release -p data --example bench_loader -- /tmp/dtu [samples] [views]
//! ```
//!
//! Prints one line per configuration (`augment`, the precomputed prior): `samples=… s=… samples_per_s=…`, after one
//! warm-up sample, on the calling thread (RAYON_NUM_THREADS=1 keeps any data-parallel loop inside a sample on it too).

use std::path::PathBuf;
use std::time::Instant;

use data::augment::AugmentConfig;
use data::datasets::{DatasetConfig, DatasetKind, MonoPriorSource, MvsDataset, SourceChoice};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(root) = args.first().map(PathBuf::from) else {
        return Err("usage: bench_loader ROOT [samples (default 20)] [views (default 5)]".into());
    };
    let samples: usize = args.get(1).map_or(Ok(20), |s| s.parse())?;
    let views: usize = args.get(2).map_or(Ok(5), |s| s.parse())?;
    for (augment, prior) in [(true, false), (true, true), (false, false)] {
        let config = DatasetConfig {
            views,
            size: Some([512, 640]),
            lights: vec![0, 1],
            sources: if augment { SourceChoice::Random } else { SourceChoice::Best },
            augment: augment.then(AugmentConfig::default),
            mono_prior: if prior { MonoPriorSource::Precomputed } else { MonoPriorSource::None },
            require_depth: true,
            ..DatasetConfig::new(DatasetKind::Dtu, &root)
        };
        let dataset = MvsDataset::open(config)?;
        if dataset.is_empty() {
            return Err(format!("{}: no samples", root.display()).into());
        }
        dataset.load(0)?;
        let t0 = Instant::now();
        for i in 0..samples {
            dataset.load((i + 1) % dataset.len())?;
        }
        let s = t0.elapsed().as_secs_f64();
        println!(
            "augment={augment} precomputed_prior={prior} views={views} size=512x640 samples={samples} s={s:.3} \
             samples_per_s={:.2}",
            samples as f64 / s
        );
    }
    Ok(())
}
