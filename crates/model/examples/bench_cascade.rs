//! Times one configuration of the cascade per process and reports its peak memory (VmHWM).
//!
//! ```text
//! cargo run --release -p model --example bench_cascade -- <flex|ndarray|wgpu> <H> <W> <V> \
//!     <forward|backward|backward-checkpointed|backward-recomputed> [full|baseline|cost_crafter|mdr] [iters]
//! ```
//! `full` is the default `M2DepthConfig` (DAv2-Small DFM for the tokens and D_mono, FPN + FPE + side-view
//! attention, Cost-Crafter, MDR with the training K); `baseline` is ablation row A (the same without Cost-Crafter
//! and MDR); `cost_crafter` and `mdr` are row A with that contribution alone. All run `M2Depth::forward` (the DFM
//! included; random weights: timing does not depend on them).
//! `forward` runs on the plain device (inference, `valid()` module, MDR at its test K); `backward` runs forward +
//! backward on the autodiff device with `common::every_stage_loss` (cross-entropy-like on every stage's logits
//! and an L1 on every MDR iterate, so the backward pass runs through MDR as the trainer's does; `forward_s` is the
//! share of a step until the loss is computed, flex and ndarray being eager); `backward-checkpointed` the same
//! with burn's balanced gradient checkpointing; `backward-recomputed` the same with MDR recomputed in the backward
//! pass (`M2Depth::forward_recomputing`, the trainer's `run.mdr_recompute`). Prints one line of
//! `key=value` pairs and the trainable parameter count of each module. Run each configuration in its own process
//! so VmHWM is its own peak.

use burn::module::Module;
use model::M2DepthConfig;

mod common;

fn main() {
    // As the trainer and `m2depth` run (common::allocator).
    ::common::allocator::keep_freed_memory();
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 6 {
        eprintln!(
            "usage: bench_cascade <flex|ndarray|wgpu> <H> <W> <V> \
             <forward|backward|backward-checkpointed|backward-recomputed> [full|baseline|cost_crafter|mdr] [iters]"
        );
        std::process::exit(2);
    }
    // wgpu: burn's ops on the default adapter (lavapipe here), for launch counts with CUBECL_DEBUG_OPTION=profile.
    let wgpu = (args[1] == "wgpu").then(|| burn::tensor::Device::wgpu(burn::tensor::DeviceKind::DefaultDevice));
    let Some(plain) = wgpu.or_else(|| common::cpu_device(&args[1])) else {
        eprintln!("unknown backend {}", args[1]);
        std::process::exit(2);
    };
    let parse = |i: usize| args[i].parse::<usize>().expect("a number");
    let (h, w, v) = (parse(2), parse(3), parse(4));
    let backward = args[5].starts_with("backward");
    // `backward-checkpointed`: the same with burn's balanced gradient checkpointing (the trainer's
    // `run.gradient_checkpointing`).
    let checkpointed = args[5] == "backward-checkpointed";
    let recomputed = args[5] == "backward-recomputed";
    let variant = args.get(6).map(String::as_str).unwrap_or("full");
    let iters = args.get(7).map(|s| s.parse::<usize>().expect("a number")).unwrap_or(3);
    let device = match (backward, checkpointed) {
        (true, true) => plain.clone().autodiff().gradient_checkpointing(),
        (true, false) => plain.clone().autodiff(),
        _ => plain.clone(),
    };

    let config = match variant {
        "full" => M2DepthConfig::new(),
        "baseline" => M2DepthConfig::new().with_cost_crafter(None).with_mdr(None),
        // Each contribution alone on row A, to split the full network's extra cost between them.
        "cost_crafter" => M2DepthConfig::new().with_mdr(None),
        "mdr" => M2DepthConfig::new().with_cost_crafter(None),
        other => {
            eprintln!("unknown variant {other}");
            std::process::exit(2);
        }
    };
    let model = config.init(&device).expect("default config");
    let model = if backward { model } else { model.valid() };
    let batch = common::ring_rig(v, h, w, &device);

    // Each step's forward share, until its loss is computed.
    let forward_seconds = std::cell::RefCell::new(Vec::new());
    let run = || {
        let start = std::time::Instant::now();
        if recomputed {
            let (out, tape) = model.forward_recomputing(batch.clone()).expect("valid input");
            let loss = common::every_stage_loss(&out);
            forward_seconds.borrow_mut().push(start.elapsed().as_secs_f64());
            drop(out);
            tape.backward(loss, &mut drop);
            return;
        }
        let out = model.forward(batch.clone()).expect("valid input");
        if backward {
            let loss = common::every_stage_loss(&out);
            forward_seconds.borrow_mut().push(start.elapsed().as_secs_f64());
            drop(loss.backward());
        } else {
            // Reading the result forces the lazy backends to finish.
            let _ = out.depth.sum().into_scalar::<f32>();
        }
    };
    let (warm, mean) = common::time_runs(iters, run);
    // The timed steps' forward share (the warm-up's left out, as in `mean_s`).
    let timed = forward_seconds.borrow().iter().skip(1).copied().collect::<Vec<_>>();
    let forward =
        (!timed.is_empty()).then(|| format!(" forward_s={:.3}", timed.iter().sum::<f64>() / timed.len() as f64));
    println!(
        "backend={} size={h}x{w} views={v} mode={} variant={variant} first_s={warm:.3} mean_s={mean:.3}{} iters={iters} \
         peak_rss_mib={:.0}",
        args[1],
        args[5],
        forward.unwrap_or_default(),
        common::peak_rss_mib()
    );
    // What the device's allocator holds after the runs (wgpu; the CPU backends report none): the pool's reserved
    // bytes are its high-water mark, since nothing was cleaned up in between.
    if let Some(usage) = plain.memory_pool_usage() {
        println!(
            "device_reserved_mib={:.1} device_in_use_mib={:.1} device_allocations={}",
            usage.bytes_reserved as f64 / 1048576.0,
            usage.bytes_in_use as f64 / 1048576.0,
            usage.number_allocs
        );
    }
    let counts = model.parameter_counts();
    let trainable: usize = counts.iter().filter(|(name, _)| !name.contains("frozen")).map(|(_, n)| n).sum();
    for (name, n) in &counts {
        println!("params {name}={n}");
    }
    println!("params trainable_total={trainable}");
}
