//! Achieved GMAC/s of the convolution shapes the network runs, next to burn's matmul: where the time goes and how
//! far each kind of layer is from the machine's GEMM rate.
//!
//! ```text
//! cargo run --release -p model --example bench_ops -- <flex|ndarray> [H W]    # the full-resolution input, default 512 640
//! ```
//! Each convolution is timed twice: `conv2d:`/`conv3d:` is burn's kernel, `lowered:` the same weights through
//! `kernels::conv::Convolve`, the pixel-major GEMM lowering that inference uses on the CPU backends. Each line: `op=… shape=… macs=… s=… cpu_s=… gmacs=…` (median wall and mean CPU time of 5 runs after a warm-up, forward only, batch as in
//! the network at V = 5). The shapes are those of the network at the given input size: FPN convolutions on the
//! five views, the regulariser's 3-D convolutions at stage 1 (D = 8, 1/8) and stage 4 (D = 4, full size), MDR's
//! depth encoders, GRU gates and heads at stage 1 (hidden 64, 1/8) and stage 4 (hidden 16, full size).
//! The regulariser's strided (1,3,3) convolutions and its transposed ones (stride (1,2,2)) are timed forward and,
//! on the autodiff device, forward + backward: `burn:` with the host kernels off (burn_flex's kernels and
//! backward), `host:` through `Convolve` (the ops of `kernels::flex_autodiff` on flex).

use std::time::Instant;

use burn::module::Param;
use burn::nn::conv::{Conv2d, Conv2dConfig, Conv3d, Conv3dConfig, ConvTranspose3d, ConvTranspose3dConfig};
use burn::nn::{PaddingConfig2d, PaddingConfig3d};
use burn::tensor::module::{conv2d, conv3d};
use burn::tensor::ops::ConvOptions;
use burn::tensor::{Device, Distribution, Tensor};
use kernels::conv::Convolve;

mod common;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// (median wall seconds, mean CPU seconds of all threads) of 5 runs after a warm-up. The CPU time is the figure to
/// compare when other processes share the machine.
fn time(f: impl Fn()) -> (f64, f64) {
    f();
    let cpu = common::cpu_seconds();
    let runs = 5;
    let wall = median(
        (0..runs)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64()
            })
            .collect(),
    );
    (wall, (common::cpu_seconds() - cpu) / runs as f64)
}

fn report(op: &str, shape: String, macs: f64, (s, cpu): (f64, f64)) {
    println!("op={op} shape={shape} macs={:.3}G s={s:.4} cpu_s={cpu:.4} gmacs={:.2}", macs / 1e9, macs / 1e9 / s);
}

/// 2-D convolution, same padding, stride 1.
fn conv2(name: &str, device: &Device, [b, ci, co, h, w, k]: [usize; 6]) {
    let x = Tensor::<4>::random([b, ci, h, w], Distribution::Normal(0.0, 1.0), device);
    let wt = Tensor::<4>::random([co, ci, k, k], Distribution::Normal(0.0, 0.1), device);
    let opts = ConvOptions::new([1, 1], [k / 2, k / 2], [1, 1], 1);
    let s = time(|| {
        let y = conv2d(x.clone(), wt.clone(), None, opts.clone());
        let _ = y.slice([0..1, 0..1, 0..1, 0..1]).into_scalar::<f32>();
    });
    let macs = (b * co * h * w * ci * k * k) as f64;
    report(&format!("conv2d:{name}"), format!("{b}x{ci}->{co}x{h}x{w}k{k}"), macs, s);
    let conv = Conv2dConfig::new([ci, co], [k, k])
        .with_padding(PaddingConfig2d::Explicit(k / 2, k / 2, k / 2, k / 2))
        .with_bias(false)
        .init(device);
    let conv = Conv2d { weight: Param::from_tensor(wt), ..conv };
    let s = time(|| {
        let y = conv.convolve(x.clone());
        let _ = y.slice([0..1, 0..1, 0..1, 0..1]).into_scalar::<f32>();
    });
    report(&format!("lowered:{name}"), format!("{b}x{ci}->{co}x{h}x{w}k{k}"), macs, s);
}

/// 3-D convolution with kernel `[kd, 3, 3]`, same padding, stride 1.
fn conv3(name: &str, device: &Device, [b, ci, co, d, h, w, kd]: [usize; 7]) {
    let x = Tensor::<5>::random([b, ci, d, h, w], Distribution::Normal(0.0, 1.0), device);
    let wt = Tensor::<5>::random([co, ci, kd, 3, 3], Distribution::Normal(0.0, 0.1), device);
    let opts = ConvOptions::new([1, 1, 1], [kd / 2, 1, 1], [1, 1, 1], 1);
    let s = time(|| {
        let y = conv3d(x.clone(), wt.clone(), None, opts.clone());
        let _ = y.slice([0..1, 0..1, 0..1, 0..1, 0..1]).into_scalar::<f32>();
    });
    let (shape, macs) = (format!("{b}x{ci}->{co}x{d}x{h}x{w}k{kd}x3x3"), (b * co * d * h * w * ci * kd * 9) as f64);
    report(&format!("conv3d:{name}"), shape.clone(), macs, s);
    let conv = Conv3dConfig::new([ci, co], [kd, 3, 3])
        .with_padding(PaddingConfig3d::Explicit(kd / 2, 1, 1))
        .with_bias(false)
        .init(device);
    let conv = Conv3d { weight: Param::from_tensor(wt), ..conv };
    let s = time(|| {
        let y = conv.convolve(x.clone());
        let _ = y.slice([0..1, 0..1, 0..1, 0..1, 0..1]).into_scalar::<f32>();
    });
    report(&format!("lowered:{name}"), shape, macs, s);
}

/// The regulariser's (1,3,3) stride-(1,2,2) convolution `ci → co` on `[b, ci, d, h, w]` (`transposed`: the
/// transposed one from `[b, ci, d, h/2, w/2]` up to `h × w`), burn's kernels against `Convolve`, forward and
/// forward + backward.
fn strided3(name: &str, device: &Device, [b, ci, co, d, h, w]: [usize; 6], transposed: bool) {
    enum Layer {
        Down(Conv3d),
        Up(ConvTranspose3d),
    }
    let init = |device: &Device| {
        if transposed {
            let conv = ConvTranspose3dConfig::new([ci, co], [1, 3, 3])
                .with_stride([1, 2, 2])
                .with_padding([0, 1, 1])
                .with_padding_out([0, 1, 1])
                .with_bias(false);
            Layer::Up(conv.init(device))
        } else {
            let conv = Conv3dConfig::new([ci, co], [1, 3, 3])
                .with_stride([1, 2, 2])
                .with_padding(PaddingConfig3d::Explicit(0, 1, 1))
                .with_bias(false);
            Layer::Down(conv.init(device))
        }
    };
    let input = if transposed { [b, ci, d, h / 2, w / 2] } else { [b, ci, d, h, w] };
    let macs = (b * ci * co * d * 9 * (h / 2) * (w / 2)) as f64;
    let shape = format!("{b}x{ci}->{co}x{d}x{h}x{w}");
    let kind = if transposed { "deconv3d" } else { "conv3d_s2" };
    for train in [false, true] {
        let device = if train { device.clone().autodiff() } else { device.clone() };
        let layer = init(&device);
        let x = Tensor::<5>::random(input, Distribution::Normal(0.0, 1.0), &device);
        let x = if train { x.require_grad() } else { x };
        let run = |host: bool| {
            let forward = |x: Tensor<5>| match (&layer, host) {
                (Layer::Down(c), true) => c.convolve(x),
                (Layer::Down(c), false) => c.forward(x),
                (Layer::Up(c), true) => c.convolve(x),
                (Layer::Up(c), false) => c.forward(x),
            };
            let step = || {
                let y = forward(x.clone());
                if train {
                    let _ = y.sum().backward();
                } else {
                    let _ = y.slice([0..1, 0..1, 0..1, 0..1, 0..1]).into_scalar::<f32>();
                }
            };
            if host { time(step) } else { kernels::without_host_kernels(|| time(step)) }
        };
        let pass = if train { "train" } else { "infer" };
        for host in [false, true] {
            let who = if host { "host" } else { "burn" };
            report(&format!("{who}:{kind}:{name}:{pass}"), shape.clone(), macs, run(host));
        }
    }
}

fn matmul(device: &Device, [m, k, n]: [usize; 3]) {
    let a = Tensor::<2>::random([m, k], Distribution::Normal(0.0, 1.0), device);
    let bm = Tensor::<2>::random([k, n], Distribution::Normal(0.0, 1.0), device);
    let s = time(|| {
        let _ = a.clone().matmul(bm.clone()).slice([0..1, 0..1]).into_scalar::<f32>();
    });
    report("matmul", format!("{m}x{k}x{n}"), (m * k * n) as f64, s);
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let Some(device) = args.get(1).and_then(|n| common::cpu_device(n)) else {
        eprintln!("usage: bench_ops <flex|ndarray> [H W]");
        std::process::exit(2);
    };
    let h: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(512);
    let w: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(640);
    let (h8, w8) = (h / 8, w / 8);

    // The machine's GEMM rate, square and in the conv-like shapes (few rows, many columns).
    matmul(&device, [1024, 1024, 1024]);
    matmul(&device, [64, 576, h8 * w8 * 5]);
    matmul(&device, [16, 144, h * w]);
    // The same two products with the pixels as the rows (im2col^T x W^T): what a lowering with the large dimension
    // first would get.
    matmul(&device, [h8 * w8 * 5, 576, 64]);
    matmul(&device, [h * w, 144, 16]);

    // FPN on five views: 3x3 convs at full resolution (8 channels) and at 1/8 (64 channels).
    conv2("fpn_full", &device, [5, 8, 8, h, w, 3]);
    conv2("fpn_decoder_out", &device, [1, 64, 8, h, w, 3]);
    conv2("fpn_eighth", &device, [5, 64, 64, h8, w8, 3]);
    // Regulariser: (1,3,3) and 3x3x3 convs, stage 1 (G = 8, D = 32, 1/8) and stage 4 (G = 4, D = 8, full size).
    conv3("reg_s1_plane", &device, [1, 8, 8, 8, h8, w8, 1]);
    conv3("reg_s1_mix", &device, [1, 16, 16, 8, h8 / 2, w8 / 2, 3]);
    conv3("reg_s4_in", &device, [1, 4, 8, 4, h, w, 1]);
    conv3("reg_s4_mix", &device, [1, 16, 16, 4, h / 2, w / 2, 3]);
    // MDR stage 1 (hidden 64, C_l = 64 at 1/8) and stage 4 (hidden 16, C_l = 8, full size).
    for (tag, hd, c, hh, ww) in [("s1", 64, 64, h8, w8), ("s4", 16, 8, h, w)] {
        let geometry = if tag == "s1" { 80 } else { 24 };
        conv2(&format!("mdr_{tag}_geometry_enc1"), &device, [1, geometry, hd, hh, ww, 1]);
        conv2(&format!("mdr_{tag}_depth_enc7"), &device, [1, 1, hd, hh, ww, 7]);
        conv2(&format!("mdr_{tag}_cross_enc7"), &device, [1, 4, hd, hh, ww, 7]);
        conv2(&format!("mdr_{tag}_enc3"), &device, [1, hd, hd, hh, ww, 3]);
        conv2(&format!("mdr_{tag}_gru_input"), &device, [1, 3 * hd + c, 3 * hd, hh, ww, 3]);
        conv2(&format!("mdr_{tag}_gru_hidden"), &device, [1, hd, 2 * hd, hh, ww, 3]);
        conv2(&format!("mdr_{tag}_head_out"), &device, [1, hd, 1, hh, ww, 3]);
    }
    // The regulariser's strided and transposed layers at stage 4 (D = 4, full size) and stage 1 (D = 8, 1/8).
    for (tag, d, hh, ww) in [("s4", 4, h, w), ("s1", 8, h8, w8)] {
        strided3(&format!("reg_{tag}_down1"), &device, [1, 8, 16, d, hh, ww], false);
        strided3(&format!("reg_{tag}_down2"), &device, [1, 16, 32, d, hh / 2, ww / 2], false);
        strided3(&format!("reg_{tag}_up2"), &device, [1, 32, 16, d, hh / 2, ww / 2], true);
        strided3(&format!("reg_{tag}_up1"), &device, [1, 16, 8, d, hh, ww], true);
    }
    println!("peak_rss_mib={:.0}", common::peak_rss_mib());
}
