//! What the paper's two contributions cost: parameters, forward time and peak memory of Cost-Crafter and of
//! MDR (all stages, and each stage alone) against the MVS baseline (ablation row A), on one CPU backend.
//!
//! ```text
//! cargo run --release -p model --example bench_contributions -- [flex|ndarray] [H W]... [--views V] [--iters N]
//! ```
//! Defaults: flex, 128×192 and 512×640, V = 5, 2 timed forward passes after one warm-up. Each configuration runs
//! in its own child process, so its peak resident memory (VmHWM) is its own. Wall time and process CPU time
//! (all threads) are both reported: on a shared machine the CPU time is the steadier measure of the work. The forward pass is the cascade
//! (`forward_with_tokens`, inference mode) with a given prior and random DINO tokens: the DFM is not part of it
//! (it is the same in every row).

use std::process::Command;
use std::time::Instant;

use burn::module::Module;
use burn::tensor::{Device, Distribution, Tensor, TensorData};
use model::cost_crafter::CostCrafterConfig;
use model::dfm::DinoTokens;
use model::mdr::MdrConfig;
use model::{CascadeInput, M2DepthConfig};

mod common;

/// The configurations measured, by name.
const ROWS: [&str; 7] = ["A", "CC", "MDR", "MDR@1", "MDR@2", "MDR@3", "MDR@4"];

fn config(row: &str) -> M2DepthConfig {
    let base = M2DepthConfig::new().with_cost_crafter(None).with_mdr(None);
    let mdr_only_at = |l: usize| {
        let mut k = [0; 4];
        k[l] = MdrConfig::new().iterations[l];
        Some(MdrConfig::new().with_iterations(k))
    };
    match row {
        "A" => base,
        "CC" => base.with_cost_crafter(Some(CostCrafterConfig::new())),
        "MDR" => base.with_mdr(Some(MdrConfig::new())),
        "full" => M2DepthConfig::new(),
        stage => {
            let l: usize = stage.trim_start_matches("MDR@").parse().expect("MDR@<stage>");
            base.with_mdr(mdr_only_at(l - 1))
        }
    }
}

/// The timing rig with a prior tilted across the image, so all of Cost-Crafter's bins are used.
fn input(v: usize, h: usize, w: usize, device: &Device) -> CascadeInput {
    let (h8, w8) = (h / 8, w / 8);
    let prior: Vec<f32> = (0..h8 * w8).map(|i| 3.0 + 4.0 * ((i % w8) as f32 / w8 as f32)).collect();
    CascadeInput {
        mono_prior: Some(Tensor::from_data(TensorData::new(prior, [1, 1, h8, w8]), device)),
        ..common::ring_rig(v, h, w, device)
    }
}

fn tokens(h: usize, w: usize, device: &Device) -> DinoTokens {
    let grid = (h / 14, w / 14);
    let layers =
        (0..4).map(|_| Tensor::random([1, grid.0 * grid.1, 384], Distribution::Normal(0.0, 1.0), device)).collect();
    DinoTokens { layers, grid }
}

/// One configuration in this process: prints `params=… mean_s=… peak_mib=…`.
fn child(backend: &str, row: &str, h: usize, w: usize, v: usize, iters: usize) {
    let device = common::cpu_device(backend).unwrap_or_else(Device::flex);
    device.seed(0);
    let model = config(row).init(&device).expect("valid config").valid();
    let batch = input(v, h, w, &device);
    let tok = tokens(h, w, &device);
    let run = || {
        let out = model.forward_with_tokens(batch.clone(), Some(&tok)).expect("valid input");
        // Reading the result forces lazy backends to finish.
        let _ = out.depth.sum().into_scalar::<f32>();
    };
    run();
    let (t, cpu) = (Instant::now(), common::cpu_seconds());
    for _ in 0..iters {
        run();
    }
    let mean = t.elapsed().as_secs_f64() / iters as f64;
    let cpu = (common::cpu_seconds() - cpu) / iters as f64;
    // Trainable parameters: the frozen DFM (when the network holds one) is the same in every row and not trained.
    let counts = model.parameter_counts();
    let trainable: usize = counts.iter().filter(|(n, _)| !n.starts_with("dfm")).map(|(_, c)| c).sum();
    let parts: Vec<String> = counts.iter().map(|(n, c)| format!("{}:{c}", n.replace(' ', "_"))).collect();
    println!(
        "params={} mean_s={mean:.3} cpu_s={cpu:.3} peak_mib={:.0} parts={}",
        trainable,
        common::peak_rss_mib(),
        parts.join(",")
    );
}

fn field(line: &str, key: &str) -> f64 {
    line.split_whitespace()
        .find_map(|kv| kv.strip_prefix(key).and_then(|v| v.strip_prefix('=')))
        .and_then(|v| v.parse().ok())
        .unwrap_or(f64::NAN)
}

/// The parameter count of one named part in a child's `parts=name:count,…` field.
fn part(line: &str, name: &str) -> f64 {
    line.split_whitespace()
        .find_map(|kv| kv.strip_prefix("parts="))
        .and_then(|parts| parts.split(',').find_map(|p| p.strip_prefix(name)?.strip_prefix(':')?.parse().ok()))
        .unwrap_or(f64::NAN)
}

fn main() {
    ::common::allocator::keep_freed_memory();
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.first().map(String::as_str) == Some("child") {
        let n = |i: usize| args[i].parse::<usize>().expect("a number");
        child(&args[1], &args[2], n(3), n(4), n(5), n(6));
        return;
    }
    let mut backend = "flex".to_string();
    let (mut views, mut iters, mut sizes, mut numbers) = (5usize, 2usize, Vec::new(), Vec::new());
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "flex" | "ndarray" => backend = a.clone(),
            "--views" => views = it.next().and_then(|s| s.parse().ok()).expect("--views V"),
            "--iters" => iters = it.next().and_then(|s| s.parse().ok()).expect("--iters N"),
            n => numbers.push(n.parse::<usize>().expect("H W pairs")),
        }
    }
    for pair in numbers.chunks(2) {
        sizes.push((pair[0], *pair.get(1).expect("H W pairs")));
    }
    if sizes.is_empty() {
        sizes = vec![(128, 192), (512, 640)];
    }
    let exe = std::env::current_exe().expect("own path");
    for (h, w) in sizes {
        println!("== {backend}, {h}×{w}, V = {views}, mean of {iters} forward passes (after one warm-up)");
        println!(
            "{:<6} {:>10} {:>10} {:>8} {:>6} {:>8} {:>6} {:>9} {:>6}",
            "row", "params", "+params", "wall_s", "×A", "cpu_s", "×A", "peak_MiB", "×A"
        );
        let mut base: Option<(f64, f64, f64, f64)> = None;
        for row in ROWS.iter().chain(["full"].iter()) {
            let out = Command::new(&exe)
                .args(["child", &backend, row, &h.to_string(), &w.to_string(), &views.to_string(), &iters.to_string()])
                .output()
                .expect("child runs");
            let text = String::from_utf8_lossy(&out.stdout);
            let line = text.lines().find(|l| l.starts_with("params=")).unwrap_or("");
            if line.is_empty() {
                println!("{row:<6} failed: {}", String::from_utf8_lossy(&out.stderr).lines().last().unwrap_or(""));
                continue;
            }
            let (p, t, m) = (field(line, "params"), field(line, "mean_s"), field(line, "peak_mib"));
            let c = field(line, "cpu_s");
            let (bp, bt, bc, bm) = *base.get_or_insert((p, t, c, m));
            // MDR@l builds every stage's MDR but runs only stage l's: its added parameters are that stage's.
            let added = match row.strip_prefix("MDR@") {
                Some(l) => part(line, &format!("stage{l}.mdr")),
                None => p - bp,
            };
            println!(
                "{row:<6} {p:>10} {added:>10} {t:>8.2} {:>6.2} {c:>8.2} {:>6.2} {m:>9.0} {:>6.2}",
                t / bt,
                c / bc,
                m / bm
            );
        }
    }
}
