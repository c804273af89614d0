//! One ConvGRU step of MDR's finest stage (hidden 16, input 49: MVS-GA's x_mvs at 512×640): forward alone on the
//! plain device (inference), then forward alone and forward + backward on the autodiff device, where the cell runs
//! `kernels::flex_autodiff`'s op on flex:
//!
//! ```text
//! cargo run --release -p model --example bench_gru -- <flex|ndarray> [H W]
//! ```
use burn::tensor::{Device, Distribution, Tensor};
use model::mdr::conv_gru::ConvGruConfig;

mod common;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let plain = common::cpu_device(args.get(1).map_or("flex", String::as_str)).expect("flex or ndarray");
    let h: usize = args.get(2).map_or(512, |v| v.parse().expect("H"));
    let w: usize = args.get(3).map_or(640, |v| v.parse().expect("W"));
    let autodiff = plain.clone().autodiff();
    // (device, whether its inputs are tracked, whether the step runs its backward pass).
    for (device, tracked, backward) in [(&plain, false, false), (&autodiff, true, false), (&autodiff, true, true)] {
        let input = |channels: usize, device: &Device| {
            let t = Tensor::<4>::random([1, channels, h, w], Distribution::Normal(0.0, 1.0), device);
            if tracked { t.require_grad() } else { t }
        };
        let (gru, hidden, x) = (ConvGruConfig::new(16, 49).init(device), input(16, device), input(49, device));
        let c0 = common::cpu_seconds();
        let (_, s) = common::time_runs(3, || {
            let y = gru.forward(hidden.clone(), x.clone());
            if backward {
                drop(y.sum().backward());
            } else {
                let _ = y.slice([0..1, 0..1, 0..1, 0..1]).into_scalar::<f32>();
            }
        });
        if !tracked {
            println!("size={h}x{w} plain s={s:.3}");
            continue;
        }
        let cpu = (common::cpu_seconds() - c0) / 4.0;
        println!("size={h}x{w} backward={backward} s={s:.3} cpu_s={cpu:.3} peak_mib={:.0}", common::peak_rss_mib());
    }
}
