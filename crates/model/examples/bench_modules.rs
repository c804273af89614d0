//! Where the time of one inference goes, module by module, next to the machine's GEMM rate: the efficiency table of
//! docs/BENCHMARKS.md.
//!
//! ```text
//! cargo run --release -p model --example bench_modules -- <flex|ndarray> [H W V]    # default 512 640 5
//! ```
//! Runs the full network (`M2DepthConfig::new()`, random weights, DFM on the reference, MDR at its test K) once as
//! a warm-up, then once under `kernels::profile`, and prints a Markdown table: each module's wall time (children
//! included, indented under their parent; a module that runs several times, as MDR's
//! iterations, is summed into one row), its share of the forward, the multiply–accumulates of its convolutions
//! (counted from the shapes; attention and other matmuls are not counted, so their rows show no rate) and the rate
//! those reach, next to a 1024³ matmul's rate measured in the same process.

use std::time::Instant;

use burn::module::Module;
use burn::tensor::{Distribution, Tensor};
use model::M2DepthConfig;

mod common;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let Some(device) = args.get(1).and_then(|n| common::cpu_device(n)) else {
        eprintln!("usage: bench_modules <flex|ndarray> [H W V]");
        std::process::exit(2);
    };
    let num = |i: usize, default: usize| args.get(i).and_then(|s| s.parse().ok()).unwrap_or(default);
    let (h, w, v) = (num(2, 512), num(3, 640), num(4, 5));

    let a = Tensor::<2>::random([1024, 1024], Distribution::Normal(0.0, 1.0), &device);
    let gemm_rate = {
        let _ = a.clone().matmul(a.clone()).slice([0..1, 0..1]).into_scalar::<f32>();
        let t = Instant::now();
        for _ in 0..3 {
            let _ = a.clone().matmul(a.clone()).slice([0..1, 0..1]).into_scalar::<f32>();
        }
        3.0 * 1024f64.powi(3) / 1e9 / t.elapsed().as_secs_f64()
    };

    let model = M2DepthConfig::new().init(&device).expect("default config").valid();
    let run = || {
        let out = model.forward(common::ring_rig(v, h, w, &device)).expect("forward");
        let _ = out.depth.slice([0..1, 0..1, 0..1]).into_scalar::<f32>();
    };
    run();
    kernels::profile::start();
    let t = Instant::now();
    run();
    let total = t.elapsed().as_secs_f64();
    let records = kernels::profile::finish();

    println!("{h}x{w}, V = {v}, {} threads; forward {total:.2} s; matmul 1024³ {gemm_rate:.1} GMAC/s", rayon_threads());
    println!();
    println!("| module | s | share | conv GMAC | conv GMAC/s |");
    println!("|---|---|---|---|---|");
    // Records come in the order sections finished (children first); print each parent above its children, and
    // sum the records of one path (MDR's K iterations) into one row.
    let mut rows: Vec<kernels::profile::Record> = Vec::new();
    for r in &records {
        match rows.iter_mut().find(|x| x.path == r.path) {
            Some(x) => (x.seconds, x.conv_macs) = (x.seconds + r.seconds, x.conv_macs + r.conv_macs),
            None => rows.push(r.clone()),
        }
    }
    rows.sort_by_cached_key(|r| order_key(&records, r));
    for r in rows {
        let name = r.path.rsplit('/').next().unwrap_or(&r.path);
        let gmac = r.conv_macs as f64 / 1e9;
        let rate = if r.conv_macs > 0 { format!("{:.1}", gmac / r.seconds) } else { "–".into() };
        println!(
            "| {}{name} | {:.3} | {:.1} % | {gmac:.2} | {rate} |",
            "&nbsp;&nbsp;".repeat(r.depth),
            r.seconds,
            100.0 * r.seconds / total,
        );
    }
    println!();
    println!("peak_rss_mib={:.0}", common::peak_rss_mib());
}

/// Sort key: for each prefix of the record's path, the index of the first record in that subtree to finish. A
/// subtree finishes all its records before its next sibling starts, so siblings sort in the order they ran, and a
/// parent's key is a prefix of its children's, so it sorts above them.
fn order_key(records: &[kernels::profile::Record], r: &kernels::profile::Record) -> Vec<usize> {
    let parts: Vec<&str> = r.path.split('/').collect();
    (1..=parts.len())
        .map(|n| {
            let prefix = parts[..n].join("/");
            records
                .iter()
                .position(|x| x.path == prefix || x.path.starts_with(&format!("{prefix}/")))
                .unwrap_or(usize::MAX)
        })
        .collect()
}

fn rayon_threads() -> String {
    std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "all".into())
}
