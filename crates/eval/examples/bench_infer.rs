//! Seconds and peak memory per reference view of the full M2Depth forward pass (DFM, cascade, Cost-Crafter,
//! MDR with K = [12, 8, 5, 3]) at one input size, through the same loop as `m2depth infer` (loading, forward,
//! read-back, writing). Weights are random unless `--checkpoint` is given: time and memory do not depend on them.
//! One size per run, because the peak memory (VmHWM) is the process's.
//!
//! ```text
//! cargo run --release -p trainer -- synth --layout dtu-test --out /tmp/bench --views 7 --size 832x1152
//! cargo run --release -p eval --example bench_infer -- --root /tmp/bench --size 512x640 --views 5 --refs 3
//! cargo run --release -p eval --example bench_infer -- --root /tmp/bench --size 832x1152 --views 5 --refs 3
//! ```

use std::path::PathBuf;

use anyhow::{Result, anyhow};
use clap::Parser;
use data::{DatasetConfig, DatasetKind, MonoPriorSource};
use eval::infer::network::Network;
use eval::infer::{InferOptions, run_dataset};
use model::M2DepthConfig;
use runtime::Backend;

#[derive(Parser, Debug)]
#[command(about = "Seconds and peak memory per view of M2Depth inference")]
struct Args {
    /// A scene-layout dataset (e.g. `trainer synth --layout dtu-test`).
    #[arg(long)]
    root: PathBuf,
    /// Input size HxW (multiples of 64).
    #[arg(long, default_value = "512x640")]
    size: String,
    /// V, counting the reference.
    #[arg(long, default_value_t = 5)]
    views: usize,
    /// Reference views to run (the first is a warm-up and not timed).
    #[arg(long, default_value_t = 3)]
    refs: usize,
    #[arg(long, default_value = "flex")]
    backend: Backend,
    /// Exported weights to time instead of random ones.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// DAv2-Small weights (random otherwise).
    #[arg(long)]
    dfm_weights: Option<PathBuf>,
    /// Run without the DFM, on the dataset's precomputed priors (side-view attention off).
    #[arg(long)]
    precomputed_prior: bool,
    /// Where the outputs go (default: a folder in the temp dir, removed afterwards).
    #[arg(long)]
    out: Option<PathBuf>,
}

fn main() -> Result<()> {
    ::common::allocator::keep_freed_memory();
    let args = Args::parse();
    let size = data::raster::parse_hw(&args.size)?;
    let device = args.backend.device(0).map_err(|e| anyhow!(e))?;
    let network = match &args.checkpoint {
        Some(path) => Network::load(path, None, args.dfm_weights.as_deref(), &device)?,
        None => {
            let mut config = M2DepthConfig::new();
            if args.precomputed_prior {
                config = config.with_side_view_attention(None).with_dfm(None);
            }
            let net = config.init(&device)?;
            let mut network = Network::from_parts(net, config);
            if let Some(path) = &args.dfm_weights {
                network.load_dfm_weights(path)?;
            }
            network
        }
    };
    let mut cfg = DatasetConfig::new(DatasetKind::DtuTest, &args.root);
    cfg.views = args.views;
    cfg.size = Some(size);
    if args.precomputed_prior {
        cfg.mono_prior = MonoPriorSource::Precomputed;
    }
    let out =
        args.out.clone().unwrap_or_else(|| std::env::temp_dir().join(format!("bench_infer-{}", std::process::id())));
    let opts = InferOptions { max_views: Some(args.refs), ..Default::default() };
    let summary = run_dataset(cfg, &opts, &out, &device, &mut |input| network.forward(input))?;
    if args.out.is_none() {
        let _ = std::fs::remove_dir_all(&out);
    }
    let threads = std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "default".into());
    let per_view: Vec<String> = summary.timings.iter().map(|t| format!("{:.2}", t.seconds)).collect();
    println!(
        "backend {} (RAYON_NUM_THREADS={threads}), {}x{}, V = {}: {:.2} s/view (views: {} s; first excluded), peak memory (VmHWM) {:.2} GiB",
        args.backend,
        size[0],
        size[1],
        args.views,
        summary.seconds_per_view,
        per_view.join(", "),
        summary.peak_memory_bytes.unwrap_or(0) as f64 / (1u64 << 30) as f64
    );
    Ok(())
}
