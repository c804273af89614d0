//! What the benchmark examples share: the CPU device by name, the camera rig they time, and peak memory.
//! (Each example includes this module and uses a part of it.)
#![allow(dead_code)]

use std::time::Instant;

use burn::tensor::activation::log_softmax;
use burn::tensor::{Device, Distribution, Tensor, TensorData};
use model::{CascadeInput, CascadeOutput};

/// `flex` or `ndarray`; `None` for any other name.
pub fn cpu_device(name: &str) -> Option<Device> {
    match name {
        "flex" => Some(Device::flex()),
        #[allow(deprecated)] // the deprecated backend is still a supported CPU device here
        "ndarray" => Some(Device::ndarray()),
        _ => None,
    }
}

/// One sample: a reference at the origin and V − 1 sources on a ring, all looking down +z, random images
/// `[1, V, 3, H, W]`, depth range [2, 8], no prior (a plausible rig for timing).
pub fn ring_rig(v: usize, h: usize, w: usize, device: &Device) -> CascadeInput {
    let f = 0.9 * w as f32;
    let k = [f, 0.0, w as f32 / 2.0, 0.0, f, h as f32 / 2.0, 0.0, 0.0, 1.0];
    let (mut ks, mut es) = (Vec::new(), Vec::new());
    for view in 0..v {
        ks.extend_from_slice(&k);
        let a = view as f32 * 1.3;
        let (tx, ty) = if view == 0 { (0.0, 0.0) } else { (0.3 * a.cos(), 0.3 * a.sin()) };
        es.extend_from_slice(&[1.0, 0.0, 0.0, tx, 0.0, 1.0, 0.0, ty, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
    }
    CascadeInput {
        images: Tensor::random([1, v, 3, h, w], Distribution::Normal(0.0, 1.0), device),
        intrinsics: Tensor::from_data(TensorData::new(ks, [1, v, 3, 3]), device),
        extrinsics: Tensor::from_data(TensorData::new(es, [1, v, 4, 4]), device),
        depth_min: Tensor::full([1], 2.0, device),
        depth_max: Tensor::full([1], 8.0, device),
        mono_prior: None,
    }
}

/// CPU time of this process so far (user + system, all threads, 10 ms ticks), from /proc/self/stat; NaN off Linux.
pub fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let fields: Vec<&str> = stat.rsplit(')').next().unwrap_or("").split_whitespace().collect();
    let ticks = |i: usize| fields.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(f64::NAN);
    (ticks(11) + ticks(12)) / 100.0
}

/// Peak resident memory of this process so far (VmHWM), MiB; NaN off Linux.
pub fn peak_rss_mib() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|kb| kb.parse::<f64>().ok())
        .map(|kb| kb / 1024.0)
        .unwrap_or(f64::NAN)
}

/// A loss with the paper's terms' reach (§III-C): cross-entropy-like on every stage's logits, plus 0.02 × an L1
/// on every MDR iterate D_k^mvs (L_mut's form), so the backward pass runs through MDR as the trainer's does. The
/// timing does not depend on the targets.
pub fn every_stage_loss(out: &CascadeOutput) -> Tensor<1> {
    out.stages
        .iter()
        .map(|s| {
            let ce = -log_softmax(s.logits.clone(), 1).narrow(1, 0, 1).mean();
            // The target stays on the device: a read here would be the benchmark's, not the network's.
            let target = s.depth_readout.clone().detach().mean().reshape([1, 1, 1]);
            let iterates = s.mdr.iter().flat_map(|trace| &trace.mvs);
            iterates.fold(ce, |loss, d| loss + (d.clone() - target.clone()).abs().mean().mul_scalar(0.02))
        })
        .reduce(|a, b| a + b)
        .expect("four stages")
}

/// One warm-up run, then `iters` timed runs: (seconds of the warm-up, mean seconds of the timed runs).
pub fn time_runs(iters: usize, run: impl Fn()) -> (f64, f64) {
    let t0 = Instant::now();
    run();
    let warm = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    for _ in 0..iters {
        run();
    }
    (warm, t1.elapsed().as_secs_f64() / iters.max(1) as f64)
}
