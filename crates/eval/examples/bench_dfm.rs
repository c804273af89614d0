//! Forward-time benchmark of Depth Anything V2-Small (`vits`) on one backend: the model forward (tokens and
//! depth) on a fixed ImageNet-normalised input, per size, after warm-up. Threads: the CPU backends use rayon,
//! so `RAYON_NUM_THREADS=N` fixes the count (compare with `torch.set_num_threads(N)`, `tools/bench_dav2_torch.py`).
//!
//! `cargo run --release -p eval --example bench_dfm -- --backend flex --sizes 518x518,392x518`

use std::time::Instant;

use anyhow::{Result, anyhow, bail};
use clap::Parser;
use model::dfm::{DepthAnythingConfig, load_weights};
use runtime::Backend;

#[derive(Parser, Debug)]
#[command(about = "Forward time of Depth Anything V2-Small")]
struct Args {
    /// Compute backend.
    #[arg(long, default_value = "flex")]
    backend: Backend,
    /// Input sizes HxW (multiples of 14), comma-separated.
    #[arg(long, default_value = "518x518,392x518")]
    sizes: String,
    /// Untimed runs per size.
    #[arg(long, default_value_t = 1)]
    warmup: usize,
    /// Timed runs per size.
    #[arg(long, default_value_t = 5)]
    iters: usize,
    /// Optional weights (timing does not depend on them; random weights otherwise).
    #[arg(long)]
    weights: Option<std::path::PathBuf>,
}

fn parse_size(s: &str) -> Result<(usize, usize)> {
    let [h, w] = data::raster::parse_hw(s)?;
    if h % 14 != 0 || w % 14 != 0 {
        bail!("size {h}x{w}: both sides must be positive multiples of 14");
    }
    Ok((h, w))
}

fn main() -> Result<()> {
    ::common::allocator::keep_freed_memory();
    let args = Args::parse();
    if args.iters == 0 {
        bail!("--iters must be at least 1");
    }
    let device = args.backend.device(0).map_err(|e| anyhow!(e))?;
    let mut model = DepthAnythingConfig::vits().init(&device);
    if let Some(path) = &args.weights {
        let (loaded, report) = load_weights(model, path)?;
        report.require_complete(path)?;
        model = loaded;
    }
    let threads = std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "default".into());
    println!(
        "backend {}, RAYON_NUM_THREADS={threads}, {} warm-up + {} timed runs",
        args.backend, args.warmup, args.iters
    );
    for size in args.sizes.split(',') {
        let (h, w) = parse_size(size)?;
        // A deterministic, image-like input (smooth ramps per channel, roughly ImageNet-normalised).
        let vals: Vec<f32> = (0..3 * h * w)
            .map(|i| {
                let (c, y, x) = (i / (h * w), (i / w) % h, i % w);
                ((x as f32 * 0.05 + y as f32 * 0.03 + c as f32).sin()) * 1.5
            })
            .collect();
        let input = burn::tensor::Tensor::<4>::from_data(burn::tensor::TensorData::new(vals, [1, 3, h, w]), &device);
        // (total, encoder) seconds per timed run.
        let mut times = Vec::with_capacity(args.iters);
        for run in 0..args.warmup + args.iters {
            let start = Instant::now();
            let tokens = model.forward_tokens(input.clone());
            // Reading back forces the computation on lazy backends.
            let _ = tokens.layers[3].clone().into_data();
            let encoder = start.elapsed().as_secs_f64();
            let _ = model.depth_from_tokens(&tokens).into_data();
            if run >= args.warmup {
                times.push((start.elapsed().as_secs_f64(), encoder));
            }
        }
        times.sort_by(|a, b| a.0.total_cmp(&b.0));
        let (median, encoder) = times[times.len() / 2];
        println!(
            "{h}x{w}: median {:.1} ms (encoder {:.1} ms, DPT head {:.1} ms), min {:.1} ms, max {:.1} ms",
            median * 1e3,
            encoder * 1e3,
            (median - encoder) * 1e3,
            times[0].0 * 1e3,
            times[times.len() - 1].0 * 1e3
        );
    }
    Ok(())
}
