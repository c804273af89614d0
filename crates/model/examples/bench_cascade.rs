//! Times one configuration of the cascade per process and reports its peak memory (VmHWM).
//!
//! ```text
//! cargo run --release -p model --example bench_cascade -- <flex|ndarray> <H> <W> <V> \
//!     <forward|backward|backward-checkpointed> [full|baseline] [iters]
//! ```
//! `full` is the default `M2DepthConfig` (DAv2-Small DFM for the tokens and D_mono, FPN + FPE + side-view
//! attention, Cost-Crafter, MDR with the training K); `baseline` is ablation row A (the same without Cost-Crafter
//! and MDR). Both run `M2Depth::forward` (the DFM included; random weights: timing does not depend on them).
//! `forward` runs on the plain device (inference, `valid()` module, MDR at its test K); `backward` runs forward +
//! backward on the autodiff device with a cross-entropy-like loss on every stage; `backward-checkpointed` the same
//! with burn's balanced gradient checkpointing. Prints one line of
//! `key=value` pairs and the trainable parameter count of each module. Run each configuration in its own process
//! so VmHWM is its own peak.

use std::time::Instant;

use burn::module::Module;
use burn::tensor::activation::log_softmax;
use burn::tensor::{Device, Distribution, Tensor, TensorData};
use model::{CascadeInput, M2DepthConfig};

fn peak_rss_mib() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|kb| kb.parse::<f64>().ok())
        .map(|kb| kb / 1024.0)
        .unwrap_or(f64::NAN)
}

/// A reference at the origin and sources on a ring, all looking down +z (a plausible rig for timing).
fn input(b: usize, v: usize, h: usize, w: usize, device: &Device) -> CascadeInput {
    let f = 0.9 * w as f32;
    let k = [f, 0.0, w as f32 / 2.0, 0.0, f, h as f32 / 2.0, 0.0, 0.0, 1.0];
    let mut ks = Vec::new();
    let mut es = Vec::new();
    for _ in 0..b {
        for view in 0..v {
            ks.extend_from_slice(&k);
            let a = view as f32 * 1.3;
            let (tx, ty) = if view == 0 { (0.0, 0.0) } else { (0.3 * a.cos(), 0.3 * a.sin()) };
            es.extend_from_slice(&[1.0, 0.0, 0.0, tx, 0.0, 1.0, 0.0, ty, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
        }
    }
    CascadeInput {
        images: Tensor::random([b, v, 3, h, w], Distribution::Normal(0.0, 1.0), device),
        intrinsics: Tensor::from_data(TensorData::new(ks, [b, v, 3, 3]), device),
        extrinsics: Tensor::from_data(TensorData::new(es, [b, v, 4, 4]), device),
        depth_min: Tensor::full([b], 2.0, device),
        depth_max: Tensor::full([b], 8.0, device),
        mono_prior: None,
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 6 {
        eprintln!(
            "usage: bench_cascade <flex|ndarray> <H> <W> <V> <forward|backward|backward-checkpointed> \
             [full|baseline] [iters]"
        );
        std::process::exit(2);
    }
    let plain = match args[1].as_str() {
        "flex" => Device::flex(),
        #[allow(deprecated)] // the deprecated backend is still a supported CPU device here
        "ndarray" => Device::ndarray(),
        other => {
            eprintln!("unknown backend {other}");
            std::process::exit(2);
        }
    };
    let parse = |i: usize| args[i].parse::<usize>().expect("a number");
    let (h, w, v) = (parse(2), parse(3), parse(4));
    let backward = args[5].starts_with("backward");
    // `backward-checkpointed`: the same with burn's balanced gradient checkpointing (the trainer's
    // `run.gradient_checkpointing`).
    let checkpointed = args[5] == "backward-checkpointed";
    let variant = args.get(6).map(String::as_str).unwrap_or("full");
    let iters = args.get(7).map(|s| s.parse::<usize>().expect("a number")).unwrap_or(3);
    let device = match (backward, checkpointed) {
        (true, true) => plain.autodiff().gradient_checkpointing(),
        (true, false) => plain.autodiff(),
        _ => plain.clone(),
    };

    let config = match variant {
        "full" => M2DepthConfig::new(),
        "baseline" => M2DepthConfig::new().with_cost_crafter(None).with_mdr(None),
        other => {
            eprintln!("unknown variant {other}");
            std::process::exit(2);
        }
    };
    let model = config.init(&device).expect("default config");
    let model = if backward { model } else { model.valid() };
    let batch = input(1, v, h, w, &device);

    let run = || {
        let out = model.forward(batch.clone()).expect("valid input");
        if backward {
            let loss = out
                .stages
                .iter()
                .map(|s| -log_softmax(s.logits.clone(), 1).narrow(1, 0, 1).mean())
                .reduce(|a, b| a + b)
                .unwrap();
            let grads = loss.backward();
            drop(grads);
        } else {
            // Reading the result forces the lazy backends to finish.
            let _ = out.depth.sum().into_scalar::<f32>();
        }
    };
    let t0 = Instant::now();
    run();
    let warm = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    for _ in 0..iters {
        run();
    }
    let mean = t1.elapsed().as_secs_f64() / iters as f64;
    println!(
        "backend={} size={h}x{w} views={v} mode={} variant={variant} first_s={warm:.3} mean_s={mean:.3} iters={iters} \
         peak_rss_mib={:.0}",
        args[1],
        args[5],
        peak_rss_mib()
    );
    let counts = model.parameter_counts();
    let trainable: usize = counts.iter().filter(|(name, _)| !name.contains("frozen")).map(|(_, n)| n).sum();
    for (name, n) in &counts {
        println!("params {name}={n}");
    }
    println!("params trainable_total={trainable}");
}
