//! The GPU check's steps, one per process (`tools/gpu_check.sh` runs them and gathers their JSON lines).
//!
//! ```text
//! gpu_check adapters [--allow-software]      # list wgpu's Vulkan adapters; fails unless one is a real GPU
//! gpu_check parity <H> <W> <V>               # the full network on wgpu against flex, same weights and input
//! gpu_check infer <H> <W> <V> <iters>        # inference (valid(), test K) on wgpu: seconds per sample
//! gpu_check train <H> <W> <V> <iters>        # forward + backward (training K) on wgpu: seconds per step
//! gpu_check train-recomputed <H> <W> <V> <iters>  # the same with MDR recomputed (the trainer's run.mdr_recompute)
//! ```
//! Each step prints one JSON object on the last line of stdout. The network is the default `M2DepthConfig` (the
//! full M2Depth: DAv2-Small DFM, FPN, FPE, side-view attention, Cost-Crafter, MDR) with random weights: time and
//! memory do not depend on them. GPU memory is not read here (wgpu has no portable query): the script samples
//! `nvidia-smi` while each step runs.

use std::time::Instant;

use burn::module::Module;
use burn::tensor::{Device, DeviceKind, Tensor};
use model::M2DepthConfig;
use model::cost_volume::DepthReadout;

mod common;

fn usage() -> ! {
    eprintln!(
        "usage: gpu_check adapters [--allow-software] | parity <H> <W> <V> | infer <H> <W> <V> <iters> | \
         train <H> <W> <V> <iters> | train-recomputed <H> <W> <V> <iters>"
    );
    std::process::exit(2)
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let number = |i: usize| -> usize { args.get(i).and_then(|s| s.parse().ok()).unwrap_or_else(|| usage()) };
    match args.first().map(String::as_str) {
        Some("adapters") => adapters(args.iter().any(|a| a == "--allow-software")),
        Some("parity") => parity(number(1), number(2), number(3)),
        Some("infer") => timed(Step::Infer, number(1), number(2), number(3), number(4)),
        Some("train") => timed(Step::Train, number(1), number(2), number(3), number(4)),
        Some("train-recomputed") => timed(Step::TrainRecomputed, number(1), number(2), number(3), number(4)),
        _ => usage(),
    }
}

/// Polls a future that wgpu resolves at once on native platforms (adapter enumeration) to completion.
fn block_on<F: Future>(future: F) -> F::Output {
    let mut future = std::pin::pin!(future);
    let mut context = std::task::Context::from_waker(std::task::Waker::noop());
    loop {
        if let std::task::Poll::Ready(value) = future.as_mut().poll(&mut context) {
            return value;
        }
        std::thread::yield_now();
    }
}

/// Lists the Vulkan adapters the way burn's wgpu runtime finds them and exits non-zero, with the reason, unless
/// one of them is a GPU (a software adapter such as lavapipe is accepted only with `--allow-software`).
fn adapters(allow_software: bool) {
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
        backends: wgpu::Backends::VULKAN,
        ..wgpu::InstanceDescriptor::new_without_display_handle()
    });
    let infos: Vec<wgpu::AdapterInfo> =
        block_on(instance.enumerate_adapters(wgpu::Backends::VULKAN)).iter().map(wgpu::Adapter::get_info).collect();
    let listed: Vec<String> = infos
        .iter()
        .map(|i| {
            format!(
                "{{\"name\":{:?},\"device_type\":\"{:?}\",\"vendor\":{},\"driver\":{:?},\"driver_info\":{:?}}}",
                i.name, i.device_type, i.vendor, i.driver, i.driver_info
            )
        })
        .collect();
    for line in &listed {
        println!("adapter {line}");
    }
    let gpu = infos.iter().find(|i| i.device_type != wgpu::DeviceType::Cpu);
    let chosen = gpu.or(if allow_software { infos.first() } else { None });
    match chosen {
        Some(info) => println!(
            "{{\"step\":\"adapters\",\"ok\":true,\"adapter\":{:?},\"device_type\":\"{:?}\",\"all\":[{}]}}",
            info.name,
            info.device_type,
            listed.join(",")
        ),
        None => {
            let why = if infos.is_empty() {
                "no Vulkan adapter found (is libvulkan.so.1 on the library path and a GPU driver's ICD installed?)"
                    .to_string()
            } else {
                format!("only software adapters found ({}): not a GPU", listed.join(", "))
            };
            println!("{{\"step\":\"adapters\",\"ok\":false,\"error\":{why:?}}}");
            eprintln!("gpu_check: {why}");
            std::process::exit(1);
        }
    }
}

/// The full network with the expectation read-out, so that two hypotheses of an untrained network tying to within
/// rounding do not flip an argmax between the backends.
fn parity_config() -> M2DepthConfig {
    let mut config = M2DepthConfig::new();
    config.cascade.readout = DepthReadout::Expectation;
    config
}

fn max_abs_diff<const D: usize>(a: &Tensor<D>, b: &Tensor<D>) -> f32 {
    let a: Vec<f32> = a.to_data().convert::<f32>().try_to_vec().expect("float data");
    let b: Vec<f32> = b.to_data().convert::<f32>().try_to_vec().expect("float data");
    a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

/// Same weights, same input (made on flex and moved), every stage's depth compared; the depth range is [2, 8].
fn parity(h: usize, w: usize, v: usize) {
    let flex = Device::flex();
    let gpu = Device::wgpu(DeviceKind::DefaultDevice);
    let model = parity_config().init(&flex).expect("default config").valid();
    let input = common::ring_rig(v, h, w, &flex);
    let start = Instant::now();
    let on_flex = model.forward(input.clone()).expect("valid input");
    let flex_s = start.elapsed().as_secs_f64();
    let moved = model.to_device(&gpu);
    let on_gpu = moved.forward(input.to_device(&gpu)).expect("valid input");
    let stage_diffs: Vec<f32> = on_flex
        .stages
        .iter()
        .zip(&on_gpu.stages)
        .map(|(a, b)| max_abs_diff(&a.depth, &b.depth.clone().to_device(&flex)))
        .collect();
    let depth = max_abs_diff(&on_flex.depth, &on_gpu.depth.to_device(&flex));
    // 1e-3 of the depth range [2, 8]: float32 rounding through four stages and up to 12 MDR iterations.
    let tolerance = 6e-3;
    let ok = depth <= tolerance && stage_diffs.iter().all(|d| *d <= tolerance);
    println!(
        "{{\"step\":\"parity\",\"ok\":{ok},\"size\":\"{h}x{w}\",\"views\":{v},\"max_abs_depth_diff\":{depth},\
         \"stage_max_abs_depth_diff\":{stage_diffs:?},\"tolerance\":{tolerance},\"flex_forward_s\":{flex_s:.3}}}"
    );
    if !ok {
        eprintln!("gpu_check: wgpu and flex disagree beyond {tolerance}: final {depth}, stages {stage_diffs:?}");
        std::process::exit(1);
    }
}

/// What [`timed`] runs.
#[derive(Clone, Copy, PartialEq)]
enum Step {
    Infer,
    Train,
    TrainRecomputed,
}

/// Inference or a training step on wgpu: one warm-up (shader compilation and autotuning), then `iters` timed runs,
/// each ended by reading a value back so the queue has drained.
fn timed(step: Step, h: usize, w: usize, v: usize, iters: usize) {
    let gpu = Device::wgpu(DeviceKind::DefaultDevice);
    let train = step != Step::Infer;
    let device = if train { gpu.autodiff() } else { gpu };
    let model = M2DepthConfig::new().init(&device).expect("default config");
    let model = if train { model } else { model.valid() };
    let batch = common::ring_rig(v, h, w, &device);
    let run = || match step {
        Step::TrainRecomputed => {
            let (out, tape) = model.forward_recomputing(batch.clone()).expect("valid input");
            let depth = out.depth.clone().detach();
            let loss = common::every_stage_loss(&out);
            drop(out);
            tape.backward(loss, &mut drop);
            let _ = depth.sum().into_scalar::<f32>();
        }
        Step::Infer | Step::Train => {
            let out = model.forward(batch.clone()).expect("valid input");
            let grads = train.then(|| common::every_stage_loss(&out).backward());
            // One read-back (after the backward pass): the device's queue runs in order, so it has drained.
            let _ = out.depth.sum().into_scalar::<f32>();
            drop(grads);
        }
    };
    let (warm, mean) = common::time_runs(iters, run);
    let step = match step {
        Step::Infer => "infer",
        Step::Train => "train",
        Step::TrainRecomputed => "train-recomputed",
    };
    println!(
        "{{\"step\":\"{step}\",\"ok\":true,\"size\":\"{h}x{w}\",\"views\":{v},\"iters\":{iters},\
         \"first_s\":{warm:.3},\"mean_s\":{mean:.4},\"host_peak_rss_mib\":{:.0}}}",
        common::peak_rss_mib()
    );
}
